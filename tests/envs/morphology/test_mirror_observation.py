"""How the graph observation transforms under a physical mirror (docs/design.md "Reflections").

Every claim is checked on real MuJoCo states: a body and its mirror image
(``equievo.testing.mirror``) are compiled by equievo's builder, the mirrored state is set,
and the observations equievo computes are compared channel by channel, in float64.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest
import torch

from equievo import keys
from equievo.channels import (
    NUM_SCALARS,
    NUM_VECTORS,
    PSEUDOSCALAR_INDICES,
    SCALAR_LAYOUT,
    VECTOR_LAYOUT,
    channel_parity,
)
from equievo.envs import compile_scene, preset
from equievo.envs.morphology.tree import Hinge, Morphology, Node
from equievo.testing.mirror import (
    BODY_MIRROR,
    body_state_of,
    mirror_morphology,
    mirror_state,
    mirrored_observations,
    scene_observation,
    vertical_mirror,
)

N = 12
FOUR_LEG_SWAP = np.array([0, 4, 3, 2, 1])  # fl <-> fr, bl <-> br (y -> -y)


def evolved_body() -> Morphology:
    """An asymmetric body as co-evolution makes them: four legs, two grown limbs, 1-3 hinges."""
    body = preset("four_leg")
    nodes = list(body.nodes)
    nodes[2] = Node(parent=0, bone=(-0.45, 0.3, 0.05), radius=0.07, hinges=nodes[2].hinges)
    two = [Hinge((0.2, 0.9, 0.3), (-0.5, 0.7), 90.0), Hinge((1.0, -0.2, 0.4), (-0.3, 0.4), 60.0)]
    nodes.append(Node(1, (0.3, 0.1, -0.2), 0.06, two))
    nodes.append(
        Node(
            3,
            (-0.1, -0.35, -0.15),
            0.05,
            [
                Hinge((0.6, 0.1, -0.8), (-0.4, 0.9), 120.0),
                Hinge((0.1, 0.2, 1.0), (-1.0, 0.2), 40.0),
                Hinge((1.0, 0.5, 0.0), (-0.2, 0.2), 30.0),
            ],
        )
    )
    nodes.append(Node(5, (0.2, -0.2, -0.1), 0.05, [Hinge((0.0, 1.0, 1.0), (-0.6, 0.6), 80.0)]))
    return Morphology(nodes)


BODIES = {"four_leg": lambda: preset("four_leg"), "evolved": evolved_body, "ant": lambda: preset("ant_no_aux")}


def random_state(morphology: Morphology, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A generic state: random root pose and velocity, hinge angles and velocities, goal."""
    model, _ = compile_scene([morphology], max_nodes=N)
    rng = np.random.default_rng(seed)
    qpos = model.qpos0.copy()
    qpos[:3] = [rng.uniform(-2, 2), rng.uniform(-2, 2), rng.uniform(0.4, 0.8)]
    quat = rng.normal(size=4)
    qpos[3:7] = quat / np.linalg.norm(quat)
    qpos[7:] = rng.uniform(-0.5, 0.5, size=model.nq - 7)
    qvel = rng.normal(size=model.nv)
    return qpos, qvel, np.array([rng.uniform(-4, 4), rng.uniform(-4, 4), 0.0])


def mirrored_pair(morphology: Morphology, seed: int, mirror: np.ndarray, hinge_sign: int = 1):
    """Observations of a body in a random state and of its mirror image in the mirrored state."""
    qpos, qvel, target = random_state(morphology, seed)
    return mirrored_observations(morphology, qpos, qvel, target, mirror, N, hinge_sign)


def reflect(mirror: np.ndarray, vectors: torch.Tensor) -> torch.Tensor:
    """``R z`` on the xyz dim (-2) of ``[B, N, 3, C]``."""
    return torch.einsum("ij,bnjc->bnic", torch.as_tensor(mirror), vectors)


MIRRORS = [vertical_mirror(a) for a in (0.0, math.pi / 2, 0.7, -2.1)]


def test_mirror_is_a_vertical_reflection():
    for r in MIRRORS:
        assert np.allclose(r @ r.T, np.eye(3)) and math.isclose(np.linalg.det(r), -1.0)
        assert np.allclose(r[:, 2], [0.0, 0.0, 1.0])
    assert np.allclose(np.linalg.det(BODY_MIRROR), -1.0)


@pytest.mark.parametrize("body", sorted(BODIES))
@pytest.mark.parametrize("which", range(len(MIRRORS)))
def test_vectors_and_pseudovectors(body, which):
    """Positions, velocities, bones, target and heading map as ``R z``; angular velocity and
    hinge axes as ``-R z`` (the mirrored body's hinge axes are ``-S a``)."""
    r = MIRRORS[which]
    obs, obs_m = mirrored_pair(BODIES[body](), seed=which, mirror=r)
    formal = reflect(r, obs[keys.NODE_VECTORS])
    physical = obs_m[keys.NODE_VECTORS]
    for name, channels in VECTOR_LAYOUT.items():
        sign = -1.0 if name in ("angular_velocity", "hinge_axes") else 1.0
        torch.testing.assert_close(physical[..., channels], sign * formal[..., channels], atol=1e-12, rtol=0)
        if physical[..., channels].abs().max() > 1e-3:  # the other parity is wrong: the check can fail
            assert (physical[..., channels] - (-sign) * formal[..., channels]).abs().max() > 1e-2, name
    rot = torch.as_tensor(r)
    torch.testing.assert_close(obs_m[keys.NODE_POSITIONS], obs[keys.NODE_POSITIONS] @ rot.T, atol=1e-12, rtol=0)
    torch.testing.assert_close(obs_m[keys.GOAL], obs[keys.GOAL] @ rot.T, atol=1e-12, rtol=0)


@pytest.mark.parametrize("body", sorted(BODIES))
def test_scalars_and_pseudoscalars(body):
    """Hinge angles, velocities, ranges, gears, heights: unchanged; the bone's y component
    (parent frame) changes sign."""
    obs, obs_m = mirrored_pair(BODIES[body](), seed=5, mirror=MIRRORS[2])
    s, s_m = obs[keys.NODE_SCALARS], obs_m[keys.NODE_SCALARS]
    parity = torch.tensor(channel_parity()[0], dtype=s.dtype)
    torch.testing.assert_close(s_m, s * parity, atol=1e-12, rtol=0)
    assert PSEUDOSCALAR_INDICES == (SCALAR_LAYOUT["bone"].start + 1,)
    assert s[..., SCALAR_LAYOUT["joint_velocity"]].abs().max() > 0.1  # a moving, non-trivial state
    assert s[..., PSEUDOSCALAR_INDICES[0]].abs().max() > 0.1  # a pseudoscalar that is not zero


def test_other_hinge_convention_negates_angles():
    """The construction with axes ``S a`` and ranges ``[-high, -low]``: the same physical body,
    but hinge angles and velocities are pseudoscalars and the world axes vectors."""
    r = MIRRORS[2]
    obs, obs_m = mirrored_pair(evolved_body(), seed=3, mirror=r, hinge_sign=-1)
    s, s_m = obs[keys.NODE_SCALARS], obs_m[keys.NODE_SCALARS]
    for name in ("joint_position", "joint_velocity"):
        torch.testing.assert_close(s_m[..., SCALAR_LAYOUT[name]], -s[..., SCALAR_LAYOUT[name]], atol=1e-12, rtol=0)
    low, high = s[..., SCALAR_LAYOUT["range"]][..., 0::2], s[..., SCALAR_LAYOUT["range"]][..., 1::2]
    torch.testing.assert_close(s_m[..., SCALAR_LAYOUT["range"]][..., 0::2], -high)
    torch.testing.assert_close(s_m[..., SCALAR_LAYOUT["range"]][..., 1::2], -low)
    axes = VECTOR_LAYOUT["hinge_axes"]
    formal = reflect(r, obs[keys.NODE_VECTORS])
    torch.testing.assert_close(obs_m[keys.NODE_VECTORS][..., axes], formal[..., axes], atol=1e-12, rtol=0)
    av = VECTOR_LAYOUT["angular_velocity"]
    torch.testing.assert_close(obs_m[keys.NODE_VECTORS][..., av], -formal[..., av], atol=1e-12, rtol=0)


def test_four_leg_is_its_own_mirror_with_legs_swapped():
    """The four-leg start is mirror-symmetric under this construction: its mirror image is the
    same body with the legs swapped left-right, so its mirrored state lives in the same model."""
    body = preset("four_leg")
    mirrored = mirror_morphology(body)
    for i, j in enumerate(FOUR_LEG_SWAP):
        a, b = mirrored.nodes[i], body.nodes[j]
        assert a.parent == (b.parent if b.parent < 0 else FOUR_LEG_SWAP[b.parent])
        assert np.allclose(a.bone, b.bone) and a.radius == b.radius
        assert [(np.allclose(h.axis, g.axis), h.range, h.gear) for h, g in zip(a.hinges, b.hinges, strict=True)] == [
            (True, g.range, g.gear) for g in b.hinges
        ]
    r = MIRRORS[3]
    qpos, qvel, target = random_state(body, seed=11)
    _, index = compile_scene([body], max_nodes=N)
    qpos2, qvel2 = mirror_state(qpos, qvel, index[0], index[0], r, node_map=FOUR_LEG_SWAP)
    obs, obs_m = scene_observation(body, qpos, qvel, target, N), scene_observation(body, qpos2, qvel2, r @ target, N)
    scalars, vectors = (torch.tensor(p, dtype=torch.float64) for p in channel_parity())
    perm = torch.as_tensor(FOUR_LEG_SWAP)
    expect_v = (reflect(r, obs[keys.NODE_VECTORS]) * vectors)[:, :5]
    torch.testing.assert_close(obs_m[keys.NODE_VECTORS][:, perm], expect_v, atol=1e-12, rtol=0)
    torch.testing.assert_close(obs_m[keys.NODE_SCALARS][:, perm], (obs[keys.NODE_SCALARS] * scalars)[:, :5])


def test_ant_hips_follow_the_other_convention():
    """The ant's hips all turn about +z, so left and right hips are mirror images with
    *negated* angles (axes ``S a``): within the same model, the ant's mirrored state is
    not this construction's mirror (its hips would need axis -z)."""
    ant = preset("ant_no_aux")
    mirrored = mirror_morphology(ant)
    hips = [i for i, node in enumerate(ant.nodes) if node.name and node.name.startswith("hip")]
    for i in hips:
        assert np.allclose(mirrored.nodes[i].hinges[0].axis, (0.0, 0.0, -1.0))
    ankles = [i for i, node in enumerate(ant.nodes) if node.name and node.name.startswith("ankle")]
    for i in ankles:  # z x d: pseudovector rule, as for the four-leg legs
        bone = np.asarray(ant.nodes[i].bone)
        axis = np.cross([0.0, 0.0, 1.0], bone)
        axis /= np.linalg.norm(axis)
        assert np.allclose(ant.nodes[i].hinges[0].axis, axis)


@pytest.mark.parametrize("hinge_sign", [1, -1])
def test_mirrored_scenes_obey_mirrored_dynamics(hinge_sign):
    """Stepped with the same controls (times ``hinge_sign``), the mirror stays the mirror."""
    body = evolved_body()
    mirrored = mirror_morphology(body, hinge_sign)
    r = MIRRORS[2]
    model, index = compile_scene([body], max_nodes=N)
    model_m, index_m = compile_scene([mirrored], max_nodes=N)
    data, data_m = mujoco.MjData(model), mujoco.MjData(model_m)
    qpos, qvel, _ = random_state(body, seed=2)
    data.qpos[:], data.qvel[:] = qpos, qvel
    data_m.qpos[:], data_m.qvel[:] = mirror_state(qpos, qvel, index[0], index_m[0], r, hinge_sign=hinge_sign)
    rng = np.random.default_rng(0)
    for _ in range(40):
        ctrl = rng.uniform(-1, 1, size=model.nu)
        data.ctrl[:], data_m.ctrl[:] = ctrl, hinge_sign * ctrl
        mujoco.mj_step(model, data, nstep=2)
        mujoco.mj_step(model_m, data_m, nstep=2)
    expect_q, expect_v = mirror_state(data.qpos, data.qvel, index[0], index_m[0], r, hinge_sign=hinge_sign)
    assert data.ncon > 0  # touching the floor: contacts are mirrored too
    np.testing.assert_allclose(data_m.qpos[:3], expect_q[:3], atol=1e-6)
    np.testing.assert_allclose(data_m.qpos[7:], expect_q[7:], atol=1e-6)
    np.testing.assert_allclose(data_m.qvel, expect_v, atol=1e-5)
    q1, q2 = data_m.qpos[3:7], expect_q[3:7]
    assert min(np.abs(q1 - q2).max(), np.abs(q1 + q2).max()) < 1e-6  # q and -q: the same rotation


def test_channel_parity_covers_the_layout_and_task_extras():
    scalars, vectors = channel_parity()
    assert len(scalars) == NUM_SCALARS and len(vectors) == NUM_VECTORS
    assert [c for c, p in enumerate(vectors) if p < 0] == [2, 5, 6, 7]
    s, v = channel_parity(NUM_SCALARS + 1, NUM_VECTORS + 2)  # Ants Sumo: radius, centre, opponent velocity
    assert s[NUM_SCALARS:] == (1,) and v[NUM_VECTORS:] == (1, 1)
    with pytest.raises(ValueError, match="at least 26 scalars"):
        channel_parity(5, 9)


def test_humanoid_preset_mixes_both_conventions():
    """Left vs right: ``y`` hinges follow ``-S a``, ``x`` hinges ``S a``, thigh ``z`` neither."""
    body = preset("humanoid")
    names = [node.name for node in body.nodes]
    kinds = {}
    for sign in (1, -1):
        mirrored = mirror_morphology(body, sign)
        for i, node in enumerate(body.nodes):
            if not node.name.endswith("_l"):
                continue
            right = body.nodes[names.index(node.name[:-2] + "_r")]
            assert np.allclose(mirrored.nodes[i].bone, right.bone)
            for k, (h, g) in enumerate(zip(mirrored.nodes[i].hinges, right.hinges, strict=True)):
                if np.allclose(h.axis, g.axis) and np.allclose(h.range, g.range):
                    kinds[(node.name, k)] = sign
    axis_of = {(n.name, k): h.axis for n in body.nodes if n.name.endswith("_l") for k, h in enumerate(n.hinges)}
    for key, axis in axis_of.items():
        expected = {(0.0, 1.0, 0.0): 1, (1.0, 0.0, 0.0): -1}.get(tuple(axis))
        assert kinds.get(key) == expected, key
    assert axis_of[("thigh_l", 1)] == (0.0, 0.0, 1.0) and ("thigh_l", 1) not in kinds


@pytest.mark.parametrize("body", ["four_leg", "evolved"])
def test_body_state_linear_velocity_is_that_of_the_body_origin(body):
    # The env's channel (observation.py): the velocity of each body's origin (xpos), not of
    # its centre of mass; checked against a central difference of the origins' positions.
    morphology = BODIES[body]()
    model, index = compile_scene([morphology], max_nodes=N)
    qpos, qvel, _ = random_state(morphology, seed=5)
    data = mujoco.MjData(model)
    data.qpos[:], data.qvel[:] = qpos, qvel
    mujoco.mj_forward(model, data)
    state = body_state_of(model, data, index[0], N)
    ids, h, moved = index[0].body_id[: morphology.num_nodes], 1e-6, []
    for sign in (1.0, -1.0):
        other = mujoco.MjData(model)
        other.qpos[:] = qpos
        mujoco.mj_integratePos(model, other.qpos, qvel, sign * h)
        mujoco.mj_kinematics(model, other)
        moved.append(other.xpos[ids].copy())
    origin_velocity = (moved[0] - moved[1]) / (2 * h)
    got = state.linear_velocity[0, : morphology.num_nodes].numpy()
    np.testing.assert_allclose(got, origin_velocity, rtol=0, atol=1e-6)
    # negative control: the centre of mass of a limb moves at another velocity
    com_velocity = np.zeros(6)
    mujoco.mj_objectVelocity(model, data, mujoco.mjtObj.mjOBJ_BODY, int(ids[1]), com_velocity, 0)
    assert np.abs(com_velocity[3:] - origin_velocity[1]).max() > 1e-2
