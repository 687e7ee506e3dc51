"""Tests of the batched morphology edits in equievo.envs.morphology.design_ops."""

from __future__ import annotations

import math

import pytest
import torch

from equievo.envs.morphology import design_ops as D
from equievo.envs.morphology.tree import (
    BONE_KEY,
    DEPTH_KEY,
    GEAR_KEY,
    JOINT_AXIS_KEY,
    JOINT_MASK_KEY,
    JOINT_RANGE_KEY,
    NODE_MASK_KEY,
    PARENT_KEY,
    RADIUS_KEY,
    Hinge,
    Morphology,
    Node,
    depth_from_parent,
    stack_morphologies,
)


def _hinge(gear: float = 100.0) -> Hinge:
    return Hinge((0.0, 1.0, 0.0), (-0.5, 0.5), gear)


def _atomic() -> Morphology:
    return Morphology([Node(-1, (0.0, 0.0, 0.0), 0.25)])


def _tree() -> Morphology:
    """root -> 1, 2; 1 -> 3; 2 -> 4 (two legs of two limbs)."""
    return Morphology(
        [
            Node(-1, (0.0, 0.0, 0.0), 0.25),
            Node(0, (0.2, 0.0, 0.0), 0.05, [_hinge(50.0)]),
            Node(0, (-0.2, 0.0, 0.0), 0.06, [_hinge(20.0)]),
            Node(1, (0.0, 0.0, -0.3), 0.07, [_hinge(30.0), Hinge((1.0, 0.0, 0.0), (-0.2, 0.4), 31.0)]),
            Node(2, (0.0, 0.1, -0.3), 0.08, [_hinge(40.0)]),
        ]
    )


def _chain(n: int) -> Morphology:
    nodes = [Node(-1, (0.0, 0.0, 0.0), 0.25)]
    nodes += [Node(i - 1, (0.1, 0.0, -0.1), 0.05, [_hinge()]) for i in range(1, n)]
    return Morphology(nodes)


def _one(action: dict[int, int], n: int = 8) -> torch.Tensor:
    out = torch.zeros(1, n, dtype=torch.int64)
    for row, choice in action.items():
        out[0, row] = choice
    return out


def test_mask_of_atomic_allows_only_root_add():
    td = stack_morphologies([_atomic()], max_nodes=8)
    mask = D.structure_mask(td)
    assert mask.shape == (1, 8, 3)
    assert mask[0, :, 0].all()
    assert mask[0, 0].tolist() == [True, True, False]
    assert not mask[0, 1:, 1:].any()


def test_mask_respects_depth_children_and_leaves():
    limits = D.StructureLimits(max_depth=4, max_children=2, root_max_children=2)
    td = stack_morphologies([_tree(), _chain(4)], max_nodes=8)
    mask = D.structure_mask(td, limits)
    # tree: root has 2 children (limit 2), 1 and 2 have 1 child, 3 and 4 are leaves at depth 2
    assert mask[0, :5, 1].tolist() == [False, True, True, True, True]
    assert mask[0, :5, 2].tolist() == [False, False, False, True, True]
    # chain of 4 bodies: depth 3 may not add (3 + 1 == max_depth), only the tip is removable
    assert mask[1, :4, 1].tolist() == [True, True, True, False]
    assert mask[1, :4, 2].tolist() == [False, False, False, True]


def test_mask_full_table_forbids_add():
    td = stack_morphologies([_chain(4)], max_nodes=4)
    assert not D.structure_mask(td, D.StructureLimits(max_depth=8))[..., 1].any()


def test_add_copies_parent_and_continues_bone():
    td = stack_morphologies([_tree()], max_nodes=8)
    out, invalid = D.apply_structure(td, _one({3: D.ADD}))
    assert invalid.tolist() == [0]
    assert out[NODE_MASK_KEY][0].sum() == 6
    assert out[PARENT_KEY][0, 5] == 3 and out[DEPTH_KEY][0, 5] == 3
    for key in (BONE_KEY, RADIUS_KEY, JOINT_MASK_KEY, GEAR_KEY, JOINT_RANGE_KEY):
        torch.testing.assert_close(out[key][0, 5], td[key][0, 3])
    torch.testing.assert_close(out[BONE_KEY][0, :5], td[BONE_KEY][0, :5])
    assert out[PARENT_KEY][0, 6:].eq(-1).all()


def test_root_children_spread_into_free_hip_slots():
    td = stack_morphologies([_atomic()], max_nodes=8)
    angles = []
    for _ in range(4):
        td, invalid = D.apply_structure(td, _one({0: D.ADD}))
        assert invalid.tolist() == [0]
        bone = td[BONE_KEY][0, int(td[NODE_MASK_KEY][0].sum()) - 1]
        assert abs(float(bone[2])) < 1e-6
        assert math.isclose(float(bone.norm()), 0.4 * math.sqrt(2), rel_tol=1e-5)
        angles.append(round(math.degrees(math.atan2(float(bone[1]), float(bone[0]))) % 360))
    assert angles == [45, 135, 225, 315]
    # one hinge per joint by default: the pitch hinge, horizontal and perpendicular to the bone
    assert td[JOINT_MASK_KEY][0, 1:5].sum(-1).tolist() == [1, 1, 1, 1]
    axis, bones = td[JOINT_AXIS_KEY][0, 1:5, 0], td[BONE_KEY][0, 1:5]
    torch.testing.assert_close(axis[:, 2], torch.zeros(4))
    torch.testing.assert_close((axis * bones).sum(-1), torch.zeros(4), atol=1e-6, rtol=0)
    # a fifth add exceeds root_max_children=4
    _, invalid = D.apply_structure(td, _one({0: D.ADD}))
    assert invalid.tolist() == [1]
    # remove the 135-degree hip, the next add refills that slot
    td, _ = D.apply_structure(td, _one({2: D.REMOVE}))
    td, _ = D.apply_structure(td, _one({0: D.ADD}))
    bone = td[BONE_KEY][0, 4]
    assert round(math.degrees(math.atan2(float(bone[1]), float(bone[0])))) == 135


def test_remove_compacts_and_remaps_parents():
    td = stack_morphologies([_tree()], max_nodes=8)
    out, invalid = D.apply_structure(td, _one({3: D.REMOVE}))
    assert invalid.tolist() == [0]
    assert out[NODE_MASK_KEY][0].tolist() == [True] * 4 + [False] * 4
    assert out[PARENT_KEY][0].tolist() == [-1, 0, 0, 2, -1, -1, -1, -1]
    torch.testing.assert_close(out[BONE_KEY][0, 3], td[BONE_KEY][0, 4])
    assert out[RADIUS_KEY][0, 4:].eq(0).all() and out[GEAR_KEY][0, 4:].eq(0).all()


def test_remove_and_add_in_one_step():
    td = stack_morphologies([_tree()], max_nodes=8)
    out, invalid = D.apply_structure(td, _one({3: D.REMOVE, 4: D.ADD, 1: D.ADD}))
    assert invalid.tolist() == [0]
    # after removing row 3: root, 1, 2, 4->3; adds in node order: child of 1 at 4, child of old 4 at 5
    assert out[PARENT_KEY][0, :6].tolist() == [-1, 0, 0, 2, 1, 3]
    assert out[DEPTH_KEY][0, :6].tolist() == [0, 1, 1, 2, 2, 3]


def test_invalid_choices_are_noops_and_counted():
    td = stack_morphologies([_tree()], max_nodes=8)
    # remove root, remove non-leaf 1, add on padding, out-of-range value
    action = _one({0: D.REMOVE, 1: D.REMOVE, 6: D.ADD, 7: 5})
    out, invalid = D.apply_structure(td, action)
    assert invalid.tolist() == [4]
    for key in (NODE_MASK_KEY, PARENT_KEY, BONE_KEY, GEAR_KEY):
        torch.testing.assert_close(out[key], td[key])


def test_adds_beyond_max_nodes_apply_in_node_order():
    td = stack_morphologies([_tree()], max_nodes=6)
    out, invalid = D.apply_structure(td, _one({2: D.ADD, 3: D.ADD, 4: D.ADD}, n=6), D.StructureLimits(max_depth=8))
    assert invalid.tolist() == [2]
    assert out[NODE_MASK_KEY][0].all() and out[PARENT_KEY][0, 5] == 2


def test_structure_rejects_bad_shape():
    td = stack_morphologies([_tree()], max_nodes=8)
    with pytest.raises(ValueError, match="structure action"):
        D.apply_structure(td, torch.zeros(1, 7, dtype=torch.int64))


def test_inputs_are_not_modified():
    td = stack_morphologies([_tree()], max_nodes=8)
    before = td.clone()
    D.apply_structure(td, _one({3: D.REMOVE, 1: D.ADD}))
    D.apply_attributes(td, torch.ones(1, 8, D.attribute_dim()))
    assert (td == before).all()


def _reference_step(m: Morphology, action: list[int], limits: D.StructureLimits, n_max: int) -> tuple[list, int]:
    """A plain-Python version of one structure step on (parent, depth) lists."""
    parents = [n.parent for n in m.nodes]
    n = len(parents)
    depth = m.depth()
    children = [sum(p == i for p in parents) for i in range(n)]
    invalid = 0
    remove, add = set(), []
    for i, choice in enumerate(action):
        if choice == 0:
            continue
        real = i < n
        if choice == 2 and real and i > 0 and children[i] == 0:
            remove.add(i)
        elif (
            choice == 1
            and real
            and depth[i] + 1 < limits.max_depth
            and n < n_max
            and children[i] < (limits.root_max_children if i == 0 else limits.max_children)
        ):
            add.append(i)
        else:
            invalid += 1
    kept = [i for i in range(n) if i not in remove]
    index = {old: new for new, old in enumerate(kept)}
    new_parents = [index[parents[i]] if parents[i] >= 0 else -1 for i in kept]
    for i in add:
        if len(new_parents) < n_max:
            new_parents.append(index[i])
        else:
            invalid += 1
    return new_parents, invalid


def test_matches_reference_on_random_trees():
    gen = torch.Generator().manual_seed(0)
    limits = D.StructureLimits(max_depth=4, max_children=2, root_max_children=3)
    n_max, batch = 7, 64
    td = stack_morphologies([_atomic()] * batch, max_nodes=n_max)
    for _ in range(12):
        morphs = [Morphology.from_tensordict(td[i]) for i in range(batch)]
        action = torch.randint(0, 3, (batch, n_max), generator=gen)
        td, invalid = D.apply_structure(td, action, limits)
        for i in range(batch):
            parents, count = _reference_step(morphs[i], action[i].tolist(), limits, n_max)
            n = len(parents)
            assert td[PARENT_KEY][i, :n].tolist() == parents
            assert int(td[NODE_MASK_KEY][i].sum()) == n and td[NODE_MASK_KEY][i, :n].all()
            assert int(invalid[i]) == count
        torch.testing.assert_close(td[DEPTH_KEY], depth_from_parent(td[PARENT_KEY], td[NODE_MASK_KEY]))


def test_smooth_squash_stays_in_bounds_and_is_identity_at_zero():
    old = torch.linspace(-2.0, 3.0, 101)
    for a in (-1.0, -0.3, 0.0, 0.7, 1.0):
        new = D.smooth_squash(old, torch.full_like(old, a), 0.03, 0.10, math.pi / 2)
        assert (new >= 0.03).all() and (new <= 0.10).all()
    inside = torch.linspace(0.031, 0.099, 11)
    torch.testing.assert_close(D.smooth_squash(inside, torch.zeros(11), 0.03, 0.10, 1.0), inside)
    up = D.smooth_squash(inside, torch.full((11,), 0.2), 0.03, 0.10, 1.0)
    assert (up > inside).all()
    # from the middle, a = +-1 with phase pi / 2 reaches the bounds
    mid = torch.tensor([0.065, 0.065])
    torch.testing.assert_close(
        D.smooth_squash(mid, torch.tensor([-1.0, 1.0]), 0.03, 0.10, math.pi / 2), torch.tensor([0.03, 0.10])
    )


@pytest.mark.parametrize("edit_range", [False, True])
@pytest.mark.parametrize("bone_plane", ["xy", "xyz"])
def test_attributes_within_bounds(edit_range, bone_plane):
    bound = 0.4 if bone_plane == "xy" else 0.5
    bounds = D.AttributeBounds(bone=(-bound, bound), bone_plane=bone_plane)
    gen = torch.Generator().manual_seed(1)
    td = stack_morphologies([_tree(), _atomic(), _chain(4)] * 4, max_nodes=8)
    width = D.attribute_dim("transform2act", edit_range)
    for _ in range(5):
        action = torch.rand(12, 8, width, generator=gen) * 2 - 1
        action[0, 1, 0] = float("nan")
        new = D.apply_attributes(td, action, bounds, edit_range=edit_range)
        real = new[NODE_MASK_KEY]
        limb = real & (new[PARENT_KEY] >= 0)
        bone = new[BONE_KEY][limb]
        assert (bone.norm(dim=-1) >= bounds.min_bone_length - 1e-6).all()
        if bone_plane == "xy":
            # horizontal edits only: x, y inside +-0.4 (or lengthened to the minimum), z as before
            assert bone[:, :2].abs().max() <= bound + 1e-6
            torch.testing.assert_close(bone[:, 2], td[BONE_KEY][limb][:, 2], rtol=0, atol=0)
        else:
            assert bone.abs().max() <= bound + 1e-6
        assert torch.isfinite(new[BONE_KEY]).all()
        radius = new[RADIUS_KEY]
        assert ((radius[limb] >= 0.03 - 1e-7) & (radius[limb] <= 0.10 + 1e-7)).all()
        # the torso keeps its radius exactly (the action's radius entry of the root is ignored)
        root = real & ~limb
        torch.testing.assert_close(radius[root], td[RADIUS_KEY][root], rtol=0, atol=0)
        assert bool((action[..., 3][root].abs() > 1e-3).any())
        gear = new[GEAR_KEY][new[JOINT_MASK_KEY]]
        assert ((gear >= 20 - 1e-4) & (gear <= 400 + 1e-4)).all()
        rng = new[JOINT_RANGE_KEY][new[JOINT_MASK_KEY]]
        assert (rng[:, 0] < rng[:, 1]).all()
        # untouched: padding, absent hinges, root bone, topology
        assert new[GEAR_KEY][~new[JOINT_MASK_KEY]].eq(0).all()
        assert new[BONE_KEY][root].eq(0).all() and new[RADIUS_KEY][~real].eq(0).all()
        assert torch.equal(new[PARENT_KEY], td[PARENT_KEY])
        for i in range(12):
            Morphology.from_tensordict(new[i])
        td = new
    if not edit_range:
        assert torch.equal(
            td[JOINT_RANGE_KEY], stack_morphologies([_tree(), _atomic(), _chain(4)] * 4, 8)[JOINT_RANGE_KEY]
        )


def test_attribute_action_zero_keeps_in_bound_morphology():
    td = stack_morphologies([_tree()], max_nodes=8)
    td.set(RADIUS_KEY, td[RADIUS_KEY].clamp(max=0.25))
    new = D.apply_attributes(td, torch.zeros(1, 8, D.attribute_dim()))
    for key in (BONE_KEY, RADIUS_KEY, GEAR_KEY):
        torch.testing.assert_close(new[key], td[key])


def test_attribute_rejects_bad_shape_and_mode():
    td = stack_morphologies([_tree()], max_nodes=8)
    with pytest.raises(ValueError, match=r"attribute action: expected shape \[1, 8, 7\]"):
        D.apply_attributes(td, torch.zeros(1, 8, 5))
    with pytest.raises(ValueError, match="attribute mode"):
        D.attribute_dim("other")  # type: ignore[arg-type]


def test_competevo_scaling_factors():
    td = stack_morphologies([_tree()], max_nodes=8)
    action = torch.zeros(1, 8, D.attribute_dim("competevo"))
    action[0, 3] = torch.tensor([1.0, -1.0, 1.0, -1.0, 0.5])
    action[0, 6] = 1.0  # padding: ignored
    new = D.scale_attributes(td, action)
    torch.testing.assert_close(new[BONE_KEY][0, 3], td[BONE_KEY][0, 3] * 1.5)
    torch.testing.assert_close(new[RADIUS_KEY][0, 3], td[RADIUS_KEY][0, 3] * 0.5)
    torch.testing.assert_close(new[GEAR_KEY][0, 3, :2], td[GEAR_KEY][0, 3, :2] * torch.tensor([1.4, 0.6]))
    rows = [0, 1, 2, 4, 5, 6, 7]
    for key in (BONE_KEY, RADIUS_KEY, GEAR_KEY):
        torch.testing.assert_close(new[key][0, rows], td[key][0, rows])
    narrow = D.scale_attributes(td, action, D.AttributeBounds(size_scale=0.3, gear_scale=0.3))
    torch.testing.assert_close(narrow[BONE_KEY][0, 3], td[BONE_KEY][0, 3] * 1.3)
    torch.testing.assert_close(narrow[RADIUS_KEY][0, 3], td[RADIUS_KEY][0, 3] * 0.7)
    torch.testing.assert_close(narrow[GEAR_KEY][0, 3, :2], td[GEAR_KEY][0, 3, :2] * torch.tensor([1.3, 0.7]))
    with pytest.raises(ValueError, match="AttributeBounds.size_scale"):
        D.AttributeBounds(size_scale=1.0)


def test_limits_and_bounds_validate_arguments():
    with pytest.raises(ValueError, match="max_depth"):
        D.StructureLimits(max_depth=0)
    with pytest.raises(ValueError, match="AttributeBounds.gear"):
        D.AttributeBounds(gear=(400.0, 20.0))
    with pytest.raises(ValueError, match="HipTemplate.bone_length"):
        D.HipTemplate(bone_length=0.0)


def test_torso_radius_is_kept_unless_bounds_are_given():
    td = stack_morphologies([_tree(), _atomic()], max_nodes=8)
    action = torch.ones(2, 8, D.attribute_dim())
    kept = D.apply_attributes(td, action)
    torch.testing.assert_close(kept[RADIUS_KEY][:, 0], td[RADIUS_KEY][:, 0], rtol=0, atol=0)
    grown = D.apply_attributes(td, action, D.AttributeBounds(root_radius=(0.10, 0.35)))
    assert (grown[RADIUS_KEY][:, 0] > td[RADIUS_KEY][:, 0]).all() and (grown[RADIUS_KEY][:, 0] <= 0.35 + 1e-6).all()


def test_xy_bone_edit_moves_only_the_horizontal_components():
    td = stack_morphologies([_tree()], max_nodes=8)
    action = torch.zeros(1, 8, D.attribute_dim())
    action[0, 3, :3] = torch.tensor([0.5, -0.5, 1.0])
    flat = D.apply_attributes(td, action)
    assert flat[BONE_KEY][0, 3, 2] == td[BONE_KEY][0, 3, 2]
    assert flat[BONE_KEY][0, 3, 0] > td[BONE_KEY][0, 3, 0] and flat[BONE_KEY][0, 3, 1] < td[BONE_KEY][0, 3, 1]
    spatial = D.apply_attributes(td, action, D.AttributeBounds(bone=(-0.5, 0.5), bone_plane="xyz"))
    assert spatial[BONE_KEY][0, 3, 2] > td[BONE_KEY][0, 3, 2]


@pytest.mark.parametrize("mode", ["transform2act", "competevo"])
def test_attribute_mask_marks_exactly_the_entries_that_change_the_body(mode):
    td = stack_morphologies([_tree(), _atomic()], max_nodes=8)
    width = D.attribute_dim(mode)
    mask = D.attribute_mask(td, mode)
    assert mask.shape == (2, 8, width) and mask.dtype == torch.bool
    apply = D.scale_attributes if mode == "competevo" else D.apply_attributes
    base = td.clone()
    base.set(RADIUS_KEY, base[RADIUS_KEY].clamp(max=0.09).where(base[PARENT_KEY] >= 0, base[RADIUS_KEY]))
    base.set(BONE_KEY, base[BONE_KEY].clamp(-0.35, 0.35))
    before = apply(base, torch.zeros(2, 8, width))
    for b in range(2):
        for n in range(8):
            for a in range(width):
                action = torch.zeros(2, 8, width)
                action[b, n, a] = 0.5
                after = apply(base, action)
                changed = any(not torch.equal(after[k], before[k]) for k in (BONE_KEY, RADIUS_KEY, GEAR_KEY))
                assert changed == bool(mask[b, n, a]), (mode, b, n, a)
    # the root (node 0) and the atomic body change nothing in transform2act; padding never
    if mode == "transform2act":
        assert not mask[:, 0].any() and not mask[1].any()
        assert mask[0, 3].tolist() == [True, True, False, True, True, True, False]
    assert not mask[0, 5:].any()


def test_structure_min_remove_depth_keeps_the_legs():
    td = stack_morphologies([_tree()], max_nodes=8)
    assert D.structure_mask(td)[0, 1:5, 2].tolist() == [False, False, True, True]
    keep = D.StructureLimits(min_remove_depth=3)
    assert not D.structure_mask(td, keep)[0, :, 2].any()
    legs = stack_morphologies([_tree()], max_nodes=8)
    legs, _ = D.apply_structure(legs, _one({3: D.REMOVE, 4: D.REMOVE}))
    assert D.structure_mask(legs)[0, 1:3, 2].tolist() == [True, True]
    assert not D.structure_mask(legs, D.StructureLimits(min_remove_depth=2))[0, :, 2].any()
    with pytest.raises(ValueError, match="min_remove_depth"):
        D.StructureLimits(min_remove_depth=0)


def test_hip_template_yaw_pitch_option_adds_a_yaw_hinge():
    td = stack_morphologies([_atomic()], max_nodes=8)
    out, _ = D.apply_structure(td, _one({0: D.ADD}), hip=D.HipTemplate(hinges="yaw_pitch"))
    assert out[JOINT_MASK_KEY][0, 1].tolist() == [True, True, False]
    with pytest.raises(ValueError, match="HipTemplate.hinges"):
        D.HipTemplate(hinges="three")  # type: ignore[arg-type]
