"""Tests of the MjSpec scene builder."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from equievo.envs.morphology.presets import PRESETS, preset
from equievo.envs.morphology.tree import Hinge, Morphology, MorphologyError, Node
from equievo.envs.scene.builder import (
    SceneOptions,
    build_scene,
    compile_scene,
    kinematic_rest_height,
    to_mjcf,
)

HUMANOID = SceneOptions(density=1000.0)


def _options(name: str) -> SceneOptions:
    return HUMANOID if name == "humanoid" else SceneOptions()


def _root_z(data: mujoco.MjData, agent) -> float:
    return float(data.qpos[agent.root_qpos_adr + 2])


@pytest.mark.parametrize("name", PRESETS)
def test_presets_compile_and_index_matches_model(name):
    morphology = preset(name)
    model, scene = compile_scene([morphology], _options(name), max_nodes=32)
    (agent,) = scene
    n = morphology.num_nodes
    assert len(scene) == 1 and scene.agents[0] is agent
    assert model.nu == morphology.num_hinges
    assert model.njnt == 1 + morphology.num_hinges
    assert agent.body_id.shape == (32,) and (agent.body_id[n:] == -1).all()
    assert agent.qpos_adr.shape == agent.dof_adr.shape == agent.actuator_id.shape == (32, 3)
    assert agent.root_body_id == agent.body_id[0]
    assert model.jnt_type[model.body_jntadr[agent.root_body_id]] == mujoco.mjtJoint.mjJNT_FREE
    assert model.jnt_qposadr[model.body_jntadr[agent.root_body_id]] == agent.root_qpos_adr
    for i, node in enumerate(morphology.nodes):
        if i > 0:
            assert model.body_parentid[agent.body_id[i]] == agent.body_id[node.parent]
            np.testing.assert_allclose(model.body_pos[agent.body_id[i]], morphology.nodes[node.parent].bone)
        for k in range(3):
            act = agent.actuator_id[i, k]
            if k >= len(node.hinges):
                assert act == agent.qpos_adr[i, k] == agent.dof_adr[i, k] == -1
                continue
            hinge = node.hinges[k]
            joint = model.actuator_trnid[act, 0]
            assert model.jnt_type[joint] == mujoco.mjtJoint.mjJNT_HINGE
            assert model.jnt_bodyid[joint] == agent.body_id[i]
            assert model.jnt_qposadr[joint] == agent.qpos_adr[i, k]
            assert model.jnt_dofadr[joint] == agent.dof_adr[i, k]
            np.testing.assert_allclose(model.jnt_axis[joint], hinge.unit_axis(), atol=1e-12)
            np.testing.assert_allclose(model.jnt_range[joint], hinge.range)
            assert model.jnt_limited[joint]
            assert model.actuator_gear[act, 0] == pytest.approx(hinge.gear)
            np.testing.assert_array_equal(model.actuator_ctrlrange[act], [-1.0, 1.0])
    assert set(model.geom_bodyid[agent.geom_ids]) <= set(agent.body_id[:n])
    # The torso sphere plus one capsule per non-root node (the root bones are zero).
    assert len(agent.geom_ids) == n
    assert model.geom_type[agent.geom_ids[0]] == mujoco.mjtGeom.mjGEOM_SPHERE


@pytest.mark.parametrize("name", PRESETS)
def test_rest_height_matches_forward_kinematics_and_touches_the_floor(name):
    model, scene = compile_scene([preset(name)], _options(name))
    agent = scene[0]
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    assert kinematic_rest_height(model, data, agent) == pytest.approx(agent.rest_height, abs=1e-9)
    assert _root_z(data, agent) == pytest.approx(agent.rest_height)
    # At qpos0 the lowest point is on the floor: 1 mm lower touches it, 1 mm higher does not.
    for offset, touching in ((-1e-3, True), (1e-3, False)):
        data.qpos[agent.root_qpos_adr + 2] = agent.rest_height + offset
        mujoco.mj_forward(model, data)
        floor = [c for c in data.contact[: data.ncon] if scene.floor_geom_id in (c.geom1, c.geom2)]
        assert bool(floor) is touching
        assert all(c.dist > -1.1e-3 for c in floor)


def test_ant_stands_with_zero_control():
    model, scene = compile_scene([preset("ant_no_aux")])
    agent = scene[0]
    data = mujoco.MjData(model)
    data.qpos[agent.root_qpos_adr + 2] = agent.rest_height + 0.05
    assert 0.5 <= agent.rest_height <= 0.7
    for _ in range(200):
        mujoco.mj_step(model, data)
    assert np.isfinite(data.qpos).all()
    assert 0.28 < _root_z(data, agent) < 0.8


def test_atomic_torso_rests_below_the_ant_height_bound():
    model, scene = compile_scene([preset("atomic")])
    data = mujoco.MjData(model)
    for _ in range(100):
        mujoco.mj_step(model, data)
    assert _root_z(data, scene[0]) == pytest.approx(0.25, abs=0.01)


def test_humanoid_starts_with_torso_height_in_bounds():
    model, scene = compile_scene([preset("humanoid")], HUMANOID)
    agent = scene[0]
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    assert 1.0 <= agent.rest_height <= 2.0
    assert 1.0 <= _root_z(data, agent) <= 2.0
    head = agent.body_id[3]
    assert 1.5 < data.xpos[head, 2] < 2.0
    for _ in range(50):
        mujoco.mj_step(model, data)
    assert np.isfinite(data.qpos).all() and 1.0 <= _root_z(data, agent) <= 2.0


def test_two_ant_scene_steps_with_independent_agents():
    model, scene = compile_scene([preset("ant_no_aux"), preset("ant_no_aux")], names=["red", "blue"])
    red, blue = scene
    assert (red.name, blue.name) == ("red", "blue")
    assert red.root_qpos_adr != blue.root_qpos_adr and red.root_dof_adr != blue.root_dof_adr
    free = [j for j in range(model.njnt) if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE]
    assert sorted(model.jnt_qposadr[free]) == sorted([red.root_qpos_adr, blue.root_qpos_adr])
    for field in ("body_id", "qpos_adr", "dof_adr", "actuator_id"):
        a, b = getattr(red, field), getattr(blue, field)
        assert not set(a[a >= 0].tolist()) & set(b[b >= 0].tolist()), field
    assert not set(red.geom_ids.tolist()) & set(blue.geom_ids.tolist())
    assert len(set(scene.camera_ids)) == 2
    data = mujoco.MjData(model)
    data.ctrl[:] = 0.5
    for _ in range(100):
        mujoco.mj_step(model, data)
    assert np.isfinite(data.qpos).all() and np.isfinite(data.qvel).all()
    assert 0.28 < _root_z(data, red) < 0.8 and 0.28 < _root_z(data, blue) < 0.8
    # Only the red agent's actuators move the red agent's hinges.
    data2 = mujoco.MjData(model)
    data2.ctrl[red.actuator_id[red.actuator_id >= 0]] = 1.0
    for _ in range(20):
        mujoco.mj_step(model, data2)
    moved = np.abs(data2.qpos - model.qpos0)
    assert moved[red.qpos_adr[red.qpos_adr >= 0]].max() > 1e-3
    assert moved[blue.qpos_adr[blue.qpos_adr >= 0]].max() < 1e-3


def _contact_pairs(model, data, scene):
    owner = {}
    for agent in scene:
        for g in agent.geom_ids:
            owner[int(g)] = agent.name
    pairs = set()
    for c in data.contact[: data.ncon]:
        pairs.add((owner.get(int(c.geom1), "world"), owner.get(int(c.geom2), "world")))
    return pairs


def test_agents_collide_with_each_other_but_not_with_themselves():
    model, scene = compile_scene([preset("ant_no_aux"), preset("ant_no_aux")], SceneOptions(agent_spacing=0.3))
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    pairs = _contact_pairs(model, data, scene)
    assert ("agent0", "agent1") in pairs or ("agent1", "agent0") in pairs
    assert ("agent0", "agent0") not in pairs and ("agent1", "agent1") not in pairs


def _hook() -> Morphology:
    """A chain root-A-B-C-D whose last limb reaches back into the root sphere."""
    hinge = [Hinge((0.0, 0.0, 1.0), (-0.1, 0.1), 10.0)]
    bones = [(0.3, 0.0, 0.0), (0.0, 0.3, 0.0), (-0.3, 0.0, 0.0), (0.0, -0.3, 0.0)]
    return Morphology([Node(-1, (0.0, 0.0, 0.0), 0.1)] + [Node(i, b, 0.04, hinge) for i, b in enumerate(bones)])


def test_self_collision_is_off_by_default_and_optional():
    for self_collision, expected in ((False, False), (True, True)):
        model, scene = compile_scene([_hook()], SceneOptions(self_collision=self_collision))
        data = mujoco.MjData(model)
        mujoco.mj_forward(model, data)
        assert (("agent0", "agent0") in _contact_pairs(model, data, scene)) is expected


def test_self_collision_excludes_siblings():
    # The ant's four hips all start at the torso centre: siblings must not collide.
    model, scene = compile_scene([preset("ant_no_aux")], SceneOptions(self_collision=True))
    agent = scene[0]
    assert model.nexclude == 6  # C(4, 2) pairs of hips
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    hips = {int(agent.body_id[i]) for i in (1, 3, 5, 7)}
    for c in data.contact[: data.ncon]:
        bodies = {int(model.geom_bodyid[c.geom1]), int(model.geom_bodyid[c.geom2])}
        assert not (len(bodies) == 2 and bodies <= hips)


def test_goal_marker_is_a_non_colliding_mocap_body():
    model, scene = compile_scene([preset("ant_no_aux")])
    assert scene.goal_mocap_id == 0 and model.nmocap == 1
    assert model.body_mocapid[scene.goal_body_id] == scene.goal_mocap_id
    goal_geoms = np.flatnonzero(model.geom_bodyid == scene.goal_body_id)
    assert len(goal_geoms) == 1
    assert model.geom_contype[goal_geoms[0]] == 0 and model.geom_conaffinity[goal_geoms[0]] == 0
    data = mujoco.MjData(model)
    data.mocap_pos[scene.goal_mocap_id] = [1.0, 2.0, 0.1]
    mujoco.mj_forward(model, data)
    np.testing.assert_allclose(data.xpos[scene.goal_body_id], [1.0, 2.0, 0.1])
    model, scene = compile_scene([preset("ant_no_aux")], SceneOptions(goal_marker=False))
    assert scene.goal_mocap_id == -1 and scene.goal_body_id == -1 and model.nmocap == 0


def test_arena_cylinder_and_scene_options():
    options = SceneOptions(arena_radius=3.0, arena_height=0.5, integrator="Euler", timestep=0.01)
    model, scene = compile_scene([preset("ant_no_aux"), preset("ant_no_aux")], options)
    arena = scene.arena_geom_id
    assert model.geom_type[arena] == mujoco.mjtGeom.mjGEOM_CYLINDER
    assert model.geom_size[arena, 0] == 3.0
    assert model.geom_pos[arena, 2] + model.geom_size[arena, 1] == pytest.approx(0.5)
    assert model.opt.integrator == mujoco.mjtIntegrator.mjINT_EULER and model.opt.timestep == 0.01
    data = mujoco.MjData(model)
    for agent in scene:  # stand on the arena top
        data.qpos[agent.root_qpos_adr + 2] = agent.rest_height + options.arena_height + 0.02
    for _ in range(100):
        mujoco.mj_step(model, data)
    for agent in scene:
        assert 0.28 + options.arena_height < _root_z(data, agent) < 0.8 + options.arena_height
    assert compile_scene([preset("ant_no_aux")])[1].arena_geom_id == -1
    assert compile_scene([preset("ant_no_aux")])[0].opt.integrator == mujoco.mjtIntegrator.mjINT_RK4


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"integrator": "Verlet"}, "integrator"),
        ({"timestep": 0.0}, "timestep"),
        ({"arena_radius": -1.0}, "arena_radius"),
    ],
)
def test_scene_options_are_checked(kwargs, field):
    with pytest.raises(ValueError, match=f"'{field}'"):
        SceneOptions(**kwargs)


def test_mjcf_export_loads_in_plain_mujoco():
    agents = [preset("ant_no_aux"), preset("humanoid")]
    options = SceneOptions(arena_radius=4.0)
    xml = to_mjcf(agents, options)
    assert xml.lstrip().startswith("<mujoco")
    loaded = mujoco.MjModel.from_xml_string(xml)
    model, _ = compile_scene(agents, options)
    for attr in ("nq", "nv", "nu", "nbody", "ngeom", "njnt", "nmocap", "ncam"):
        assert getattr(loaded, attr) == getattr(model, attr), attr
    np.testing.assert_allclose(loaded.qpos0, model.qpos0, atol=1e-5)
    np.testing.assert_allclose(loaded.body_mass, model.body_mass, rtol=1e-4)
    np.testing.assert_allclose(loaded.jnt_range, model.jnt_range, atol=1e-5)
    np.testing.assert_allclose(loaded.actuator_gear, model.actuator_gear)
    assert loaded.body(1).name == model.body(1).name


def test_invalid_morphology_is_reported_with_the_agent_name():
    bad = preset("ant_no_aux").replace_node(4, radius=-0.1)
    with pytest.raises(MorphologyError, match=r"agent 'agent1': node 4 field 'radius'"):
        build_scene([preset("ant_no_aux"), bad])
    with pytest.raises(MorphologyError, match=r"agent 'agent0': morphology field 'nodes': 9 nodes exceed max_nodes=8"):
        compile_scene([preset("ant_no_aux")], max_nodes=8)


def test_mujoco_compile_errors_are_mapped_to_the_agent():
    # Valid for the data model, but too light for MuJoCo (mass below mjMINVAL).
    tiny = preset("ant_no_aux").replace_node(3, radius=1e-7)
    with pytest.raises(MorphologyError, match=r"agent 'agent1': MuJoCo failed to compile.*mjMINVAL") as info:
        compile_scene([preset("ant_no_aux"), tiny])
    assert isinstance(info.value, ValueError)
    with pytest.raises(MorphologyError, match="agent 'agent0'.*mjMINVAL"):
        to_mjcf([tiny])


def test_names_are_checked_and_used_as_prefixes():
    spec, names = build_scene([preset("ant_no_aux")], names=["walker"])
    assert names == ["walker"]
    model = spec.compile()
    assert model.body("walker/hip_fl").id > 0 and model.camera("walker/track").id >= 0
    with pytest.raises(ValueError, match="distinct"):
        build_scene([preset("ant_no_aux"), preset("ant_no_aux")], names=["a", "a"])
    with pytest.raises(ValueError, match="expected 2 names"):
        build_scene([preset("ant_no_aux"), preset("ant_no_aux")], names=["a"])
    with pytest.raises(ValueError, match="at least one"):
        build_scene([])
    dup = preset("ant_no_aux").replace_node(2, name="hip_fl")
    with pytest.raises(MorphologyError, match="node 2 field 'name'"):
        build_scene([dup])


def test_root_bone_and_unnamed_nodes_build():
    m = Morphology(
        [
            Node(-1, (0.0, 0.0, 0.3), 0.1),
            Node(0, (0.3, 0.0, 0.0), 0.05, [Hinge((0.0, 0.0, 2.0), (-1.0, 1.0), 30.0)]),
        ]
    )
    model, scene = compile_scene([m])
    agent = scene[0]
    assert len(agent.geom_ids) == 3  # sphere and capsule on the root, capsule on the child
    np.testing.assert_allclose(model.body_pos[agent.body_id[1]], [0.0, 0.0, 0.3])
    np.testing.assert_allclose(model.jnt_axis[model.actuator_trnid[agent.actuator_id[1, 0], 0]], [0, 0, 1])
    assert model.body(int(agent.body_id[1])).name == "agent0/node1"
    assert agent.rest_height == pytest.approx(0.1)
    assert math.isfinite(agent.rest_height)
