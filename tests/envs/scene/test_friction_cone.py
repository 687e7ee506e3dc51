"""The elliptic friction cone (``SceneOptions.friction_cone``, the envs' ``friction_cone``,
``task.friction_cone``): with it a four-leg scene and its rotated and mirrored copies stay
equal to round-off over 100 control steps of random controls; with MuJoCo's default
pyramidal cone (the paper's code) they drift apart (the negative control; docs/design.md
measures the drift over longer horizons)."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from equievo.envs import AntNavigation, compile_scene, preset
from equievo.envs.scene.builder import SceneOptions
from equievo.testing.mirror import mirror_morphology, mirror_state, vertical_mirror

N = 16
STEPS = 120  # control steps
FRAME_SKIP = 5


def _rot_z(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _quat_mul_rot(rot: np.ndarray, quat: np.ndarray) -> np.ndarray:
    mat, out = np.zeros(9), np.zeros(4)
    mujoco.mju_quat2Mat(mat, quat)
    mujoco.mju_mat2Quat(out, (rot @ mat.reshape(3, 3)).reshape(-1))
    return out


def rotated_state(qpos: np.ndarray, qvel: np.ndarray, rot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The scene turned by ``rot`` about the vertical: root pose and world linear velocity
    turned; the free joint's angular velocity (body frame) and the hinges unchanged."""
    q, v = qpos.copy(), qvel.copy()
    q[:3] = rot @ qpos[:3]
    q[3:7] = _quat_mul_rot(rot, qpos[3:7])
    v[:3] = rot @ qvel[:3]
    return q, v


def start_state(model: mujoco.MjModel, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """A state near the floor with random hinge angles and velocities (contacts from the start)."""
    rng = np.random.default_rng(seed)
    qpos = model.qpos0.copy()
    qpos[:3] = [rng.uniform(-1, 1), rng.uniform(-1, 1), 0.45]
    qpos[7:] = rng.uniform(-0.3, 0.3, size=model.nq - 7)
    qvel = np.zeros(model.nv)
    qvel[:3] = rng.normal(scale=0.3, size=3)
    qvel[6:] = rng.normal(scale=1.0, size=model.nv - 6)
    return qpos, qvel


def rollouts(cone: str, seed: int = 0, steps: int = STEPS) -> dict[str, float]:
    """Largest deviation of the rotated and of the mirrored copy from the original (their
    states mapped back), over ``steps`` control steps with the same random controls."""
    body = preset("four_leg")
    options = SceneOptions(friction_cone=cone)
    model, index = compile_scene([body], options, max_nodes=N)
    mirrored = mirror_morphology(body)
    model_m, index_m = compile_scene([mirrored], options, max_nodes=N)
    rot, mirror = _rot_z(0.7), vertical_mirror(0.3)
    qpos, qvel = start_state(model, seed)
    data, data_r, data_m = mujoco.MjData(model), mujoco.MjData(model), mujoco.MjData(model_m)
    data.qpos[:], data.qvel[:] = qpos, qvel
    data_r.qpos[:], data_r.qvel[:] = rotated_state(qpos, qvel, rot)
    data_m.qpos[:], data_m.qvel[:] = mirror_state(qpos, qvel, index[0], index_m[0], mirror)
    rng = np.random.default_rng(seed + 1)
    worst = {"rotated": 0.0, "mirrored": 0.0, "contacts": 0}
    for _ in range(steps):
        ctrl = rng.uniform(-1, 1, size=model.nu)
        data.ctrl[:], data_r.ctrl[:], data_m.ctrl[:] = ctrl, ctrl, ctrl
        for d, m in ((data, model), (data_r, model), (data_m, model_m)):
            mujoco.mj_step(m, d, nstep=FRAME_SKIP)
        worst["contacts"] = max(worst["contacts"], data.ncon)
        expect_r, _ = rotated_state(data.qpos, data.qvel, rot)
        expect_m, _ = mirror_state(data.qpos, data.qvel, index[0], index_m[0], mirror)
        worst["rotated"] = max(
            worst["rotated"], np.abs(data_r.qpos[:3] - expect_r[:3]).max(), np.abs(data_r.qpos[7:] - expect_r[7:]).max()
        )
        worst["mirrored"] = max(
            worst["mirrored"],
            np.abs(data_m.qpos[:3] - expect_m[:3]).max(),
            np.abs(data_m.qpos[7:] - expect_m[7:]).max(),
        )
    return worst


def test_elliptic_cone_keeps_rotated_and_mirrored_scenes_equal():
    worst = rollouts("elliptic")
    assert worst["contacts"] > 0  # the feet touch the floor: friction acts
    assert worst["rotated"] < 1e-10 and worst["mirrored"] < 1e-10, worst


def test_pyramidal_cone_drifts_apart():
    # negative control: MuJoCo's default cone, the same rollouts
    worst = rollouts("pyramidal")
    assert worst["rotated"] > 1e-6 and worst["mirrored"] > 1e-6, worst


def test_friction_cone_reaches_the_model_and_is_checked():
    env = AntNavigation(batch_size=[1], seed=0, max_nodes=N, num_threads=1, friction_cone="elliptic")
    assert env.scene_options.friction_cone == "elliptic"
    env.reset()
    assert env._physics.models[0].opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC  # the model it steps
    env.close()
    with pytest.raises(ValueError, match=r"SceneOptions field 'friction_cone': expected one of .*'cubic'"):
        SceneOptions(friction_cone="cubic")
    default, _ = compile_scene([preset("four_leg")], SceneOptions(), max_nodes=N)
    elliptic, _ = compile_scene([preset("four_leg")], SceneOptions(friction_cone="elliptic"), max_nodes=N)
    assert default.opt.cone == mujoco.mjtCone.mjCONE_PYRAMIDAL and elliptic.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC
