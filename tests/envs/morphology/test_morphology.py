"""Tests of the morphology data model and the presets."""

from __future__ import annotations

import json
import math
import random
import re

import mujoco
import numpy as np
import pytest
import torch

from equievo import keys
from equievo.envs.morphology.presets import PRESETS, preset
from equievo.envs.morphology.tree import (
    MAX_HINGES,
    MORPHOLOGY_LEAVES,
    Hinge,
    Morphology,
    MorphologyError,
    Node,
    depth_from_parent,
    stack_morphologies,
)


def _random_morphology(rng: random.Random, max_nodes: int = 12) -> Morphology:
    """A random valid tree in topological order with random attributes."""
    n = rng.randint(1, max_nodes)
    nodes = [Node(-1, tuple(rng.uniform(-0.3, 0.3) for _ in range(3)), rng.uniform(0.05, 0.3))]
    for i in range(1, n):
        hinges = [
            Hinge(
                axis=tuple(rng.uniform(-2.0, 2.0) for _ in range(3)),
                range=(rng.uniform(-1.5, -0.1), rng.uniform(0.1, 1.5)),
                gear=rng.uniform(10.0, 300.0),
            )
            for _ in range(rng.randint(1, MAX_HINGES))
        ]
        bone = (rng.uniform(0.05, 0.5), rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5))
        nodes.append(Node(rng.randrange(i), bone, rng.uniform(0.02, 0.1), hinges))
    return Morphology(nodes)


def _assert_td_equal(a, b) -> None:
    assert set(a.keys()) == set(b.keys())
    for key in a.keys():
        assert a[key].dtype == b[key].dtype, key
        assert torch.equal(a[key], b[key]), key


def _assert_close(a: Morphology, b: Morphology, tol: float = 1e-6) -> None:
    assert a.num_nodes == b.num_nodes
    for na, nb in zip(a.nodes, b.nodes, strict=True):
        assert na.parent == nb.parent
        assert na.bone == pytest.approx(nb.bone, abs=tol)
        assert na.radius == pytest.approx(nb.radius, abs=tol)
        assert len(na.hinges) == len(nb.hinges)
        for ha, hb in zip(na.hinges, nb.hinges, strict=True):
            assert ha.unit_axis() == pytest.approx(hb.unit_axis(), abs=tol)
            assert ha.range == pytest.approx(hb.range, abs=tol)
            assert ha.gear == pytest.approx(hb.gear, rel=tol)


# --- tensor form -------------------------------------------------------------------


def test_tensordict_layout_matches_design_contract():
    td = preset("ant_no_aux").to_tensordict(max_nodes=16)
    assert td.batch_size == torch.Size([])
    assert set(td.keys()) == set(MORPHOLOGY_LEAVES)
    n, leaf = 9, lambda k: k[-1]  # noqa: E731
    expected = {
        keys.NODE_MASK: ((16,), torch.bool),
        keys.PARENT: ((16,), torch.int64),
        keys.DEPTH: ((16,), torch.int64),
        keys.BONE: ((16, 3), torch.float32),
        keys.RADIUS: ((16,), torch.float32),
        keys.JOINT_MASK: ((16, 3), torch.bool),
        keys.JOINT_AXIS: ((16, 3, 3), torch.float32),
        keys.JOINT_RANGE: ((16, 3, 2), torch.float32),
        keys.GEAR: ((16, 3), torch.float32),
    }
    for key, (shape, dtype) in expected.items():
        assert td[leaf(key)].shape == shape, key
        assert td[leaf(key)].dtype == dtype, key
    assert td[leaf(keys.NODE_MASK)].tolist() == [True] * n + [False] * (16 - n)
    assert td[leaf(keys.PARENT)][:n].tolist() == [-1, 0, 1, 0, 3, 0, 5, 0, 7]
    assert (td[leaf(keys.PARENT)][n:] == -1).all()
    assert td[leaf(keys.DEPTH)][:n].tolist() == [0, 1, 2, 1, 2, 1, 2, 1, 2]
    for key in (keys.BONE, keys.RADIUS, keys.JOINT_MASK, keys.JOINT_AXIS, keys.JOINT_RANGE, keys.GEAR):
        assert not td[leaf(key)][n:].any(), key
    # The root has no hinge; every leg node has exactly one.
    assert td[leaf(keys.JOINT_MASK)][:n].sum(-1).tolist() == [0] + [1] * 8
    assert td[leaf(keys.RADIUS)][0] == pytest.approx(0.25)
    assert td[leaf(keys.GEAR)][1, 0] == pytest.approx(150.0)


def test_axes_are_normalised_on_the_way_in():
    m = Morphology(
        [Node(-1, (0.0, 0.0, 0.0), 0.2), Node(0, (0.3, 0.0, 0.0), 0.05, [Hinge((0.0, 3.0, 4.0), (-1.0, 1.0), 50.0)])]
    )
    axis = m.to_tensordict()[keys.JOINT_AXIS[-1]][1, 0]
    assert axis.tolist() == pytest.approx([0.0, 0.6, 0.8], abs=1e-7)
    assert float(axis.norm()) == pytest.approx(1.0, abs=1e-7)
    back = Morphology.from_tensordict(m.to_tensordict())
    assert back.nodes[1].hinges[0].axis == pytest.approx((0.0, 0.6, 0.8), abs=1e-7)


@pytest.mark.parametrize("name", PRESETS)
def test_preset_round_trip_is_exact_after_one_quantisation(name):
    m = preset(name)
    td = m.to_tensordict()
    back = Morphology.from_tensordict(td)
    _assert_close(back, m)
    _assert_td_equal(back.to_tensordict(), td)
    assert Morphology.from_tensordict(back.to_tensordict()) == back  # a fixed point


def test_random_trees_round_trip():
    rng = random.Random(0)
    for _ in range(40):
        m = _random_morphology(rng)
        td = m.to_tensordict(max_nodes=12)
        back = Morphology.from_tensordict(td)
        _assert_close(back, m, tol=1e-5)
        _assert_td_equal(back.to_tensordict(max_nodes=12), td)
        assert back.depth() == m.depth()


def test_batched_round_trip_and_stack():
    rng = random.Random(1)
    morphs = [preset("ant_no_aux"), preset("atomic"), preset("humanoid")] + [_random_morphology(rng) for _ in range(3)]
    td = stack_morphologies(morphs, max_nodes=32)
    assert td.batch_size == torch.Size([len(morphs)])
    assert td[keys.JOINT_AXIS[-1]].shape == (len(morphs), 32, 3, 3)
    for i, m in enumerate(morphs):
        back = Morphology.from_tensordict(td[i])
        _assert_close(back, m, tol=1e-5)
        _assert_td_equal(back.to_tensordict(), td[i])


def test_dict_round_trip_is_exact_and_json_ready():
    rng = random.Random(1)
    for m in [preset(name) for name in PRESETS] + [_random_morphology(rng) for _ in range(20)]:
        record = json.loads(json.dumps(m.to_dict()))
        assert Morphology.from_dict(record) == m  # floats kept as given, not rounded to float32


@pytest.mark.parametrize(
    "record, words",
    [
        ([], "a dict with a list under 'nodes'"),
        ({"nodes": [{"parent": -1, "bone": [0, 0, 0], "radius": 0.1}]}, "node 0: missing fields ['hinges']"),
        ({"nodes": [{"parent": -1, "bone": [0, 0], "radius": 0.1, "hinges": []}]}, "node 0 field 'bone'"),
        (
            {
                "nodes": [
                    {"parent": -1, "bone": [0, 0, 0], "radius": 0.1, "hinges": []},
                    {"parent": 0, "bone": [0.2, 0, 0], "radius": 0.05, "hinges": [{"axis": [0, 1], "gear": 1.0}]},
                ]
            },
            "node 1 hinge 0",
        ),
        ({"nodes": [{"parent": 0, "bone": [0, 0, 0], "radius": 0.1, "hinges": []}]}, "parent"),
    ],
)
def test_from_dict_names_what_is_wrong(record, words):
    with pytest.raises(MorphologyError, match=re.escape(words)):
        Morphology.from_dict(record)


def test_from_tensordict_reads_a_nested_morphology_entry():
    td = preset("ant_no_aux").to_tensordict()
    outer = td.empty()
    outer[keys.MORPHOLOGY] = td
    assert Morphology.from_tensordict(outer) == Morphology.from_tensordict(td)


def test_from_tensordict_rejects_batched_and_incomplete_input():
    td = stack_morphologies([preset("ant_no_aux"), preset("ant_no_aux")])
    with pytest.raises(MorphologyError, match=r"batch size \[\].*\[2\]"):
        Morphology.from_tensordict(td)
    single = preset("ant_no_aux").to_tensordict()
    del single[keys.GEAR[-1]]
    with pytest.raises(MorphologyError, match="missing entries.*gear"):
        Morphology.from_tensordict(single)
    with pytest.raises(ValueError, match="at least one"):
        stack_morphologies([])


def test_from_tensordict_validates_edited_tensors():
    td = preset("ant_no_aux").to_tensordict()
    td[keys.RADIUS[-1]][2] = -1.0
    with pytest.raises(MorphologyError, match="node 2 field 'radius'"):
        Morphology.from_tensordict(td)


def test_depth_from_parent_matches_python_depth():
    rng = random.Random(2)
    morphs = [_random_morphology(rng, max_nodes=20) for _ in range(8)] + [preset("humanoid")]
    # A chain is the deepest case: depth N - 1.
    chain = [Node(-1, (0.0, 0.0, 0.0), 0.1)] + [
        Node(i, (0.1, 0.0, 0.0), 0.05, [Hinge((0.0, 0.0, 1.0), (-1.0, 1.0), 10.0)]) for i in range(31)
    ]
    morphs.append(Morphology(chain))
    td = stack_morphologies(morphs, max_nodes=32)
    depth = depth_from_parent(td[keys.PARENT[-1]], td[keys.NODE_MASK[-1]])
    assert torch.equal(depth, td[keys.DEPTH[-1]])
    assert depth[-1].max() == 31


# --- object form ---------------------------------------------------------------------


def test_children_depth_and_rest_height():
    ant = preset("ant_no_aux")
    assert ant.num_nodes == 9 and ant.num_hinges == 8
    assert ant.children(0) == [1, 3, 5, 7]
    assert ant.children(1) == [2]
    assert ant.children(2) == []
    assert ant.depth() == [0, 1, 2, 1, 2, 1, 2, 1, 2]
    assert preset("atomic").rest_height() == pytest.approx(0.25)
    assert 0.5 <= ant.rest_height() <= 0.7


def test_copy_is_independent_and_names_do_not_affect_equality():
    ant = preset("ant_no_aux")
    twin = ant.copy()
    assert twin == ant
    twin.nodes[1].hinges[0].gear = 10.0
    twin.nodes[2].radius = 0.01
    assert ant.nodes[1].hinges[0].gear == 150.0 and ant.nodes[2].radius == 0.08
    renamed = ant.replace_node(1, name="other")
    assert renamed == ant and renamed.nodes[1].name == "other"
    assert ant.replace_node(1, radius=0.05) != ant


# --- validation: one case per error ------------------------------------------------


def _hinge(**changes) -> Hinge:
    base = dict(axis=(0.0, 0.0, 1.0), range=(-0.5, 0.5), gear=100.0)
    base.update(changes)
    return Hinge(**base)


def _chain(*changes: dict) -> Morphology:
    """Root plus one child per dict; each dict overrides that child's defaults."""
    nodes = [Node(-1, (0.0, 0.0, 0.0), 0.25)]
    for i, change in enumerate(changes, start=1):
        fields = dict(parent=i - 1, bone=(0.2, 0.0, 0.0), radius=0.05, hinges=[_hinge()])
        fields.update(change)
        nodes.append(Node(**fields))
    return Morphology(nodes)


def _too_many() -> Morphology:
    return _chain(*[{} for _ in range(5)])


def _with_root(**changes) -> Morphology:
    m = _chain({})
    m.nodes[0] = Node(**{**dict(parent=-1, bone=(0.0, 0.0, 0.0), radius=0.25, hinges=[]), **changes})
    return m


VALIDATION_CASES = {
    "too_many_nodes": (_too_many(), dict(max_nodes=4), r"node 4\b", "nodes"),
    "empty": (Morphology([]), {}, "morphology", "nodes"),
    "root_parent": (_with_root(parent=0), {}, "node 0", "parent"),
    "root_hinges": (_with_root(hinges=[_hinge()]), {}, "node 0", "hinges"),
    "root_radius": (_with_root(radius=0.0), {}, "node 0", "radius"),
    "root_bone_non_finite": (_with_root(bone=(0.0, math.nan, 0.0)), {}, "node 0", "bone"),
    "dangling_parent": (_chain({}, {"parent": 7}), {}, "node 2", "parent"),
    "negative_parent": (_chain({}, {"parent": -1}), {}, "node 2", "parent"),
    "self_cycle": (_chain({}, {"parent": 2}), {}, "node 2", "parent"),
    "cycle": (_chain({"parent": 2}, {"parent": 1}), {}, "node 1", "parent"),
    "not_topological": (
        Morphology(
            [Node(-1, (0, 0, 0), 0.2), Node(2, (0.1, 0, 0), 0.05, [_hinge()]), Node(0, (0.1, 0, 0), 0.05, [_hinge()])]
        ),
        {},
        "node 1",
        "parent",
    ),
    "depth": (_chain({}, {}, {}), dict(max_depth=2), "node 3", "depth"),
    "radius_zero": (_chain({}, {"radius": 0.0}), {}, "node 2", "radius"),
    "radius_negative": (_chain({"radius": -0.1}), {}, "node 1", "radius"),
    "radius_nan": (_chain({"radius": math.nan}), {}, "node 1", "radius"),
    "bone_zero": (_chain({}, {"bone": (0.0, 0.0, 0.0)}), {}, "node 2", "bone"),
    "bone_inf": (_chain({"bone": (math.inf, 0.0, 0.0)}), {}, "node 1", "bone"),
    "four_hinges": (_chain({"hinges": [_hinge()] * 4}), {}, "node 1", "hinges"),
    "axis_zero": (_chain({"hinges": [_hinge(), _hinge(axis=(0.0, 0.0, 0.0))]}), {}, "node 1 hinge 1", "axis"),
    "axis_nan": (_chain({"hinges": [_hinge(axis=(math.nan, 1.0, 0.0))]}), {}, "node 1 hinge 0", "axis"),
    "range_empty": (_chain({}, {"hinges": [_hinge(range=(0.5, 0.5))]}), {}, "node 2 hinge 0", "range"),
    "range_reversed": (_chain({"hinges": [_hinge(range=(1.0, -1.0))]}), {}, "node 1 hinge 0", "range"),
    "range_inf": (_chain({"hinges": [_hinge(range=(-math.inf, 1.0))]}), {}, "node 1 hinge 0", "range"),
    "gear_zero": (_chain({"hinges": [_hinge(gear=0.0)]}), {}, "node 1 hinge 0", "gear"),
    "gear_nan": (_chain({}, {"hinges": [_hinge(gear=math.nan)]}), {}, "node 2 hinge 0", "gear"),
}


@pytest.mark.parametrize("case", sorted(VALIDATION_CASES))
def test_validation_error_names_node_and_field(case):
    morphology, kwargs, node, field = VALIDATION_CASES[case]
    with pytest.raises(MorphologyError) as info:
        morphology.validate(**kwargs)
    message = str(info.value)
    assert isinstance(info.value, ValueError)
    assert f"'{field}'" in message, message
    assert re.search(node, message), message


def test_cycle_message_says_cycle_and_order_message_says_topological():
    with pytest.raises(MorphologyError, match="cycle"):
        VALIDATION_CASES["cycle"][0].validate()
    with pytest.raises(MorphologyError, match="topological order"):
        VALIDATION_CASES["not_topological"][0].validate()
    with pytest.raises(MorphologyError, match="dangling"):
        VALIDATION_CASES["dangling_parent"][0].validate()


def test_valid_morphologies_pass_validation_and_limits_are_inclusive():
    chain = _chain({}, {}, {})
    assert chain.validate(max_nodes=4, max_depth=3) is chain
    for name in PRESETS:
        preset(name).validate()


def test_to_tensordict_validates_against_its_max_nodes():
    with pytest.raises(MorphologyError, match="max_nodes=8"):
        preset("ant_no_aux").to_tensordict(max_nodes=8)


# --- presets --------------------------------------------------------------------------


def test_presets_shapes():
    assert PRESETS == ("four_leg", "atomic", "ant", "humanoid", "gym_humanoid", "ant_no_aux")
    atomic = preset("atomic")
    assert atomic.num_nodes == 1 and atomic.nodes[0].radius == 0.25
    ant = preset("ant_no_aux")
    hips = [ant.nodes[i] for i in ant.children(0)]
    angles = sorted(round(math.degrees(math.atan2(h.bone[1], h.bone[0])) % 360) for h in hips)
    assert angles == [45, 135, 225, 315]
    for hip in hips:
        assert hip.bone[2] == 0.0 and math.hypot(*hip.bone) == pytest.approx(0.2 * math.sqrt(2))
        assert hip.hinges[0].axis == (0.0, 0.0, 1.0)
        assert hip.hinges[0].range == pytest.approx((-math.radians(30), math.radians(30)))
    for i in range(1, 9):
        assert ant.nodes[i].radius == 0.08 and ant.nodes[i].hinges[0].gear == 150.0
    humanoid = preset("humanoid")
    assert humanoid.num_nodes <= 32
    counts = [len(n.hinges) for n in humanoid.nodes]
    assert max(counts) == 3 and counts.count(3) == 2  # the two thighs
    assert preset("ant_no_aux") is not preset("ant_no_aux")


def test_four_leg_preset_is_the_paper_codes_start():
    body = preset("four_leg")
    assert body.num_nodes == 5 and body.nodes[0].radius == 0.25 and body.nodes[0].hinges == []
    bones = sorted(tuple(body.nodes[i].bone) for i in range(1, 5))
    assert bones == [(-0.4, -0.4, 0.0), (-0.4, 0.4, 0.0), (0.4, -0.4, 0.0), (0.4, 0.4, 0.0)]
    for node in body.nodes[1:]:
        assert node.parent == 0 and node.radius == 0.08 and len(node.hinges) == 1
        hinge = node.hinges[0]
        assert hinge.gear == 150.0 and hinge.range == pytest.approx((-math.radians(30), math.radians(30)))
        axis, bone = torch.tensor(hinge.axis), torch.tensor(node.bone)
        assert abs(float(axis[2])) < 1e-12 and abs(float(axis @ bone)) < 1e-12
        # a positive angle lowers the leg: d/dt of the bone end under axis x bone points down
        assert float(torch.linalg.cross(axis, bone)[2]) < 0
    assert body.rest_height() == pytest.approx(0.25)


def test_ant_ankle_axis_lowers_the_leg_and_spans_30_to_70_degrees_down():
    ant = preset("ant_no_aux")
    for i in (2, 4, 6, 8):
        bone = torch.tensor(ant.nodes[i].bone)
        axis = torch.tensor(ant.nodes[i].hinges[0].unit_axis())
        assert float(axis[2]) == 0.0 and float(axis @ bone) == pytest.approx(0.0, abs=1e-9)
        rest_slope = math.asin(-float(bone[2]) / float(bone.norm()))
        low, high = ant.nodes[i].hinges[0].range
        # Positive rotation about axis moves the bone down (right-hand rule): d(bone)/dθ = axis x bone.
        assert float(torch.linalg.cross(axis, bone)[2]) < 0
        assert math.degrees(rest_slope + low) == pytest.approx(30.0)
        assert math.degrees(rest_slope + high) == pytest.approx(70.0)


def test_ant_has_the_codes_fixed_hip_segment():
    """The code's gym ant (dev_ant_body.xml): a welded 0.2 sqrt 2 segment, the hip hinge at (+-0.2, +-0.2),
    the ankle hinge at (+-0.4, +-0.4), the leg reaching 0.4 sqrt 2 beyond it (0.28 m more than before)."""
    from equievo.envs.scene.builder import SceneOptions, compile_scene

    ant, old = preset("ant"), preset("ant_no_aux")
    assert ant.num_nodes == 13 and ant.num_hinges == 8 and old.num_nodes == 9
    model, index = compile_scene([ant], SceneOptions(goal_marker=False))
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    root = data.xpos[index[0].root_body_id]
    hips = sorted(
        tuple(np.round(data.xanchor[j][:2] - root[:2], 6))
        for j in range(model.njnt)
        if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE and model.jnt_axis[j][2] == 1.0
    )
    assert hips == sorted((sx * 0.2, sy * 0.2) for sx in (-1, 1) for sy in (-1, 1))
    ankles = sorted(
        tuple(np.round(data.xanchor[j][:2] - root[:2], 6))
        for j in range(model.njnt)
        if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE and model.jnt_axis[j][2] == 0.0
    )
    assert ankles == sorted((sx * 0.4, sy * 0.4) for sx in (-1, 1) for sy in (-1, 1))
    assert [len(ant.nodes[i].hinges) for i in (1, 4, 7, 10)] == [0, 0, 0, 0]  # the welded segments
    assert model.nu == 8 and int(np.count_nonzero(model.actuator_gear[:, 0] == 150.0)) == 8


def test_unknown_preset_lists_valid_names():
    with pytest.raises(ValueError, match="'atomic', 'ant', 'humanoid'"):
        preset("spider")


def test_module_level_tables_are_read_only():
    from equievo.envs.morphology.presets import START_STRUCTURE_RULES
    from equievo.envs.tasks.sumo.models import CONES

    tables = [START_STRUCTURE_RULES, *START_STRUCTURE_RULES.values(), CONES]
    for table in tables:
        with pytest.raises(TypeError):
            table["new"] = 0
    with pytest.raises(TypeError):
        START_STRUCTURE_RULES["atomic"]["root_max_children"] = 1
    assert dict(START_STRUCTURE_RULES["four_leg"]) == {
        "root_max_children": 0,
        "min_remove_depth": 2,
        "freeze_first_child": True,
    }
    # negative control: the plain dict these replace accepts the write
    plain = dict(START_STRUCTURE_RULES)
    plain["new"] = 0
