"""The paper's code's first-child rule (``UNCHANGED = ["11", "12", "13", "14"]``) and frozen attribute nodes."""

from __future__ import annotations

import torch

from equievo.envs.morphology import design_ops as D
from equievo.envs.morphology.presets import START_STRUCTURE_RULES, preset
from equievo.envs.morphology.tree import BONE_KEY, GEAR_KEY, NODE_MASK_KEY, RADIUS_KEY, stack_morphologies

RULES = {k: v for k, v in START_STRUCTURE_RULES["four_leg"].items()}
N = 32


def _grow(limits: D.StructureLimits, b: int, seed: int, steps: int = 5, p_add: float = 1 / 3):
    """``b`` random four-leg designs: ``steps`` structure steps, per node add with ``p_add``, else no-op
    or remove alike."""
    td = stack_morphologies([preset("four_leg")] * b, max_nodes=N)
    g = torch.Generator().manual_seed(seed)
    probs = torch.tensor([(1 - p_add) / 2, p_add, (1 - p_add) / 2])
    for _ in range(steps):
        choice = torch.multinomial(probs, b * N, replacement=True, generator=g).reshape(b, N)
        td, _ = D.apply_structure(td, choice, limits)
    return td


def test_four_leg_start_turns_the_rule_on():
    assert RULES["freeze_first_child"] is True and START_STRUCTURE_RULES["atomic"]["freeze_first_child"] is False


def test_no_body_above_21_nodes_over_2000_random_four_leg_designs():
    on = D.StructureLimits(**RULES)
    off = D.StructureLimits(**{**RULES, "freeze_first_child": False})
    for p_add, seed in ((1 / 3, 0), (0.8, 1)):  # uniform choices, and add-heavy ones
        td = _grow(on, 2000, seed=seed, p_add=p_add)
        sizes = td.get(NODE_MASK_KEY).sum(-1)
        assert int(sizes.max()) <= 21  # 1 + 4 x (leg + 2 children + 2 grandchildren of the second child)
        assert not D.structure_mask(td, on)[..., D.ADD][D.first_children(td)].any()  # a first child grows nothing
    # without the rule the add-heavy sampling goes past 21 (29 at most), so the bound above can fail
    assert int(_grow(off, 2000, seed=1, p_add=0.8).get(NODE_MASK_KEY).sum(-1).max()) > 21


def test_the_next_sibling_becomes_first_when_the_first_child_goes():
    td = stack_morphologies([preset("four_leg")], max_nodes=N)
    limits = D.StructureLimits(**RULES)
    add = torch.zeros(1, N, dtype=torch.int64)
    add[0, 1] = D.ADD
    td, _ = D.apply_structure(td, add, limits)  # leg 1 -> node 5
    td, _ = D.apply_structure(td, add, limits)  # leg 1 -> node 6
    assert D.first_children(td)[0, :7].tolist() == [False] * 5 + [True, False]
    assert D.structure_mask(td, limits)[0, 5:7, D.ADD].tolist() == [False, True]
    remove = torch.zeros(1, N, dtype=torch.int64)
    remove[0, 5] = D.REMOVE
    td, _ = D.apply_structure(td, remove, limits)  # the code renames the sibling "11" and freezes it
    assert D.first_children(td)[0, :6].tolist() == [False] * 5 + [True]


def test_attribute_edits_leave_frozen_nodes_and_mask_them():
    td = _grow(D.StructureLimits(**RULES), 64, seed=1)
    bounds = D.AttributeBounds(freeze_first_child=True)
    frozen = D.frozen_nodes(td, bounds)
    assert bool(frozen.any())
    g = torch.Generator().manual_seed(2)
    action = torch.rand(64, N, D.attribute_dim("transform2act"), generator=g) * 2 - 1
    edited = D.keep_frozen(D.apply_attributes(td, action, bounds), td, frozen)
    for key in (BONE_KEY, RADIUS_KEY, GEAR_KEY):
        assert torch.equal(edited.get(key)[frozen], td.get(key)[frozen]), key
        assert not torch.equal(
            edited.get(key)[~frozen & td.get(NODE_MASK_KEY)], td.get(key)[~frozen & td.get(NODE_MASK_KEY)]
        )
    assert not D.attribute_mask(td, "transform2act", bounds)[frozen].any()
    assert D.attribute_mask(td, "transform2act", D.AttributeBounds())[frozen].any()


def test_frozen_node_indices_for_competevo_scaling():
    td = stack_morphologies([preset("gym_humanoid")], max_nodes=N)
    bounds = D.AttributeBounds(size_scale=0.3, gear_scale=0.15, frozen_nodes=(13, 14, 16, 17))
    action = torch.ones(1, N, 5)
    scaled = D.keep_frozen(D.scale_attributes(td, action, bounds), td, D.frozen_nodes(td, bounds))
    gear, old = scaled.get(GEAR_KEY)[0], td.get(GEAR_KEY)[0]
    assert torch.equal(gear[[13, 14, 16, 17]], old[[13, 14, 16, 17]])  # the arms keep their gears
    torch.testing.assert_close(gear[7], old[7] * 1.15)  # a thigh: 1 + 0.15 s
    torch.testing.assert_close(scaled.get(RADIUS_KEY)[0, 7], td.get(RADIUS_KEY)[0, 7] * 1.3)  # sizes: 1 + 0.3 s
