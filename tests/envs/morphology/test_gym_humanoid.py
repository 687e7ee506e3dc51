"""The gym_humanoid preset against the paper's code's body (facts measured from its XML in MuJoCo 4.0.1)."""

import math

import pytest
import torch

from equievo import keys
from equievo.envs import HumanoidNavigation, preset
from equievo.envs.morphology.gym_humanoid import CODE_BODY_MASSES, GYM_HUMANOID_ARMS, capsule_radius, node_indices
from equievo.envs.morphology.tree import Morphology
from equievo.envs.scene.builder import SceneOptions, compile_scene

# The code's 17 motors (dev_humanoid_body.xml): joint -> (gear, range in degrees, unit axis).
_S2, _S6 = 1 / math.sqrt(2), 1 / math.sqrt(6)
CODE_MOTORS = {
    "lwaist": [(100, (-45, 45), (0, 0, 1)), (100, (-75, 30), (0, 1, 0))],
    "pelvis": [(100, (-35, 35), (1, 0, 0))],
    "right_thigh": [(100, (-25, 5), (1, 0, 0)), (100, (-60, 35), (0, 0, 1)), (300, (-110, 20), (0, 1, 0))],
    "left_thigh": [(100, (-25, 5), (-1, 0, 0)), (100, (-60, 35), (0, 0, -1)), (300, (-120, 20), (0, 1, 0))],
    "right_shin": [(200, (-160, -2), (0, -1, 0))],
    "left_shin": [(200, (-160, -2), (0, -1, 0))],
    "right_upper_arm": [(25, (-85, 60), (2 * _S6, _S6, _S6)), (25, (-85, 60), (0, -_S2, _S2))],
    "left_upper_arm": [(25, (-60, 85), (2 * _S6, -_S6, _S6)), (25, (-60, 85), (0, _S2, _S2))],
    "right_lower_arm": [(25, (-90, 50), (0, -_S2, _S2))],
    "left_lower_arm": [(25, (-90, 50), (0, -_S2, -_S2))],
}
# The code's bodies and their parents (13 bodies; equievo adds welded offsets between some).
CODE_PARENTS = {
    "lwaist": "torso",
    "pelvis": "lwaist",
    "right_thigh": "pelvis",
    "right_shin": "right_thigh",
    "right_foot": "right_shin",
    "left_thigh": "pelvis",
    "left_shin": "left_thigh",
    "left_foot": "left_shin",
    "right_upper_arm": "torso",
    "right_lower_arm": "right_upper_arm",
    "left_upper_arm": "torso",
    "left_lower_arm": "left_upper_arm",
}
WELDED = {"uwaist", "right_hip", "left_hip", "right_foot", "left_foot", "right_shoulder", "left_shoulder"}
# Control steps a zero-action code humanoid keeps its torso inside (1, 2), dropped from z 1.4 (its start),
# measured from its XML in MuJoCo 4.0.1 (RK4, timestep 0.003, 5 substeps per control step, PGS): 40.
CODE_ZERO_ACTION_STEPS = 40


def test_topology_hinges_gears_ranges_axes_as_the_code():
    body = preset("gym_humanoid")
    names = [n.name for n in body.nodes]
    assert body.num_nodes == 18 and body.num_hinges == 17
    index = dict(zip(names, range(len(names)), strict=True))
    for child, parent in CODE_PARENTS.items():  # the code's parent, through welded offsets only
        j = body.nodes[index[child]].parent
        while names[j] in WELDED:
            j = body.nodes[j].parent
        assert names[j] == parent, child
    for node in body.nodes[1:]:
        expected = CODE_MOTORS.get(node.name, [])
        assert (node.name in WELDED) == (not expected), node.name
        assert len(node.hinges) == len(expected), node.name
        for hinge, (gear, rng, axis) in zip(node.hinges, expected, strict=True):
            assert hinge.gear == gear
            assert hinge.range == pytest.approx(tuple(math.radians(r) for r in rng))
            assert hinge.unit_axis() == pytest.approx(axis)


def test_masses_and_heights_as_the_code():
    body = preset("gym_humanoid")
    model, index = compile_scene([body], SceneOptions(density=1000.0, goal_marker=False))
    masses = {model.body(b).name.split("/")[-1]: model.body_mass[b] for b in range(1, model.nbody)}
    masses["torso"] += masses.pop("uwaist")  # the code's torso body holds the upper waist
    for name, mass in masses.items():
        part = name.replace("right_", "").replace("left_", "")
        if name.endswith(("_hip", "_shoulder")):
            assert mass < 0.07, name  # a welded offset: 1 cm radius
        else:
            assert mass == pytest.approx(CODE_BODY_MASSES[part], rel=1e-3), name
    assert model.body_subtreemass[index[0].root_body_id] == pytest.approx(42.12, rel=0.01)
    assert body.rest_height() == pytest.approx(1.293, abs=0.005)  # the code: torso centre 1.293 m above the soles


def test_capsule_radius_solves_the_volume():
    r = capsule_radius(0.14, math.pi * 0.09**2 * 0.14 + 4 / 3 * math.pi * 0.09**3)
    assert r == pytest.approx(0.09, abs=1e-10)
    with pytest.raises(ValueError, match="length"):
        capsule_radius(0.0, 1.0)


def test_welded_nodes_have_no_joint_and_round_trip():
    body = preset("gym_humanoid")
    model, index = compile_scene([body], SceneOptions(density=1000.0))
    assert model.njnt == 1 + 17 and model.nu == 17
    back = Morphology.from_tensordict(body.to_tensordict())
    assert [len(n.hinges) for n in back.nodes] == [len(n.hinges) for n in body.nodes]
    assert Morphology.from_tensordict(back.to_tensordict()) == back  # welded nodes survive the tensor form


def test_the_humanoid_task_config_agrees_with_the_preset():
    from equievo.configs import make_config
    from equievo.envs.morphology import gym_humanoid as G

    t = make_config(["task=humanoid_navigation"]).task
    assert tuple(t.frozen_nodes) == node_indices(preset("gym_humanoid"), GYM_HUMANOID_ARMS)
    assert (t.ctrl_range, t.joint_damping, t.joint_armature) == (
        G.GYM_HUMANOID_CTRL_RANGE,
        G.GYM_HUMANOID_JOINT_DAMPING,
        G.GYM_HUMANOID_JOINT_ARMATURE,
    )
    assert t.start_state()["start_height"] == G.GYM_HUMANOID_START_HEIGHT


def test_arm_indices_are_the_arms():
    body = preset("gym_humanoid")
    arms = node_indices(body, GYM_HUMANOID_ARMS)
    assert [body.nodes[i].name for i in arms] == list(GYM_HUMANOID_ARMS)
    with pytest.raises(ValueError, match="hand"):
        node_indices(body, ("hand",))


def _zero_action_steps(env):
    td = env.reset()
    for t in range(1000):
        td = td.clone(False)
        td.set(keys.ACTION, torch.zeros(1, 32, 3))
        out = env.step(td)
        if out["next", keys.DONE].item():
            return t + 1
        td = out["next"].exclude(keys.REWARD, keys.DONE, keys.TERMINATED, keys.TRUNCATED)
    return 1000


def test_zero_action_torso_stays_in_the_band_as_long_as_the_code_body():
    env = HumanoidNavigation(batch_size=[1], seed=0, num_threads=1, start_height=1.4, init_noise=0.0)
    steps = _zero_action_steps(env)
    env.close()
    # measured 43 against the code's 40; the old body (pelvis band, ctrlrange +-1) lasted 93
    assert abs(steps - CODE_ZERO_ACTION_STEPS) <= 0.25 * CODE_ZERO_ACTION_STEPS, steps
