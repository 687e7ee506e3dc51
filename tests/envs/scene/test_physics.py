"""Batched physics stepping and the state gather (equievo.envs.scene.physics, observation)."""

import mujoco
import numpy as np
import pytest
import torch

from equievo.envs.morphology.observation import graph_observation, rest_pose_state
from equievo.envs.morphology.presets import preset
from equievo.envs.morphology.tree import stack_morphologies
from equievo.envs.scene.builder import SceneOptions, compile_scene
from equievo.envs.scene.physics import BatchedPhysics


def _physics(names, num_threads=2, frame_skip=3):
    phys = BatchedPhysics(len(names), 32, frame_skip, num_threads)
    for i, name in enumerate(names):
        model, scene = compile_scene([preset(name)], SceneOptions(), max_nodes=32)
        phys.set_element(i, model, scene[0])
    phys.forward(range(len(names)))
    return phys


def _perturb(phys, seed):
    rng = np.random.default_rng(seed)
    for d in phys.datas:
        d.qvel[:] = rng.normal(size=d.qvel.shape)
        d.qpos[3:7] = rng.normal(size=4)
        d.qpos[3:7] /= np.linalg.norm(d.qpos[3:7])
    phys.forward(range(phys.batch_size))


def test_body_state_matches_mujoco_world_velocities():
    phys = _physics(["ant", "humanoid"])
    _perturb(phys, 0)
    state = phys.body_state()
    for i, (m, d, index) in enumerate(zip(phys.models, phys.datas, phys.indices, strict=True)):
        for node in range(index.num_nodes):
            body = int(index.body_id[node])
            vel = np.zeros(6)
            mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_XBODY, body, vel, 0)  # body frame origin
            np.testing.assert_allclose(state.angular_velocity[i, node].numpy(), vel[:3], rtol=1e-4, atol=1e-4)
            np.testing.assert_allclose(state.linear_velocity[i, node].numpy(), vel[3:], rtol=1e-4, atol=1e-4)
            np.testing.assert_allclose(state.position[i, node].numpy(), d.xpos[body], rtol=1e-5, atol=1e-5)
        for node in range(index.num_nodes):
            for k in range(3):
                adr = index.qpos_adr[node, k]
                if adr >= 0:
                    assert state.joint_position[i, node, k].item() == pytest.approx(d.qpos[adr], abs=1e-6)


def test_free_joint_body_frame_velocity_would_differ():
    # Negative control: the free joint's qvel[3:6] is body-frame, our angular velocity is not.
    phys = _physics(["ant"])
    _perturb(phys, 1)
    state = phys.body_state()
    d = phys.datas[0]
    assert not np.allclose(state.angular_velocity[0, 0].numpy(), d.qvel[3:6], atol=1e-3)


def test_step_only_active_elements_and_threads_agree():
    results = []
    for threads in (1, 2):
        phys = _physics(["ant", "atomic", "ant"], num_threads=threads)
        ctrl = np.linspace(-1, 1, 3 * 32 * 3).reshape(3, 96)
        phys.set_control(ctrl)
        before = phys.datas[1].qpos.copy()
        phys.step(np.array([True, False, True]))
        assert phys.datas[0].time == pytest.approx(3 * phys.models[0].opt.timestep)
        assert phys.datas[1].time == 0.0
        np.testing.assert_array_equal(phys.datas[1].qpos, before)
        results.append(np.concatenate([phys.datas[0].qpos, phys.datas[2].qpos]))
        phys.close()
    np.testing.assert_array_equal(results[0], results[1])


def test_control_reaches_the_right_actuators():
    phys = _physics(["ant"])
    action = np.zeros((1, 96))
    index = phys.indices[0]
    node, k = 2, 0
    action[0, node * 3 + k] = 0.7
    phys.set_control(action)
    phys.step(np.array([True]))
    ctrl = phys.datas[0].ctrl
    assert ctrl[index.actuator_id[node, k]] == pytest.approx(0.7)
    assert np.count_nonzero(ctrl) == 1


def test_rest_pose_matches_morphology():
    morphs = [preset("ant"), preset("humanoid"), preset("atomic")]
    td = stack_morphologies(morphs, 32)
    state = rest_pose_state(td)
    for i, m in enumerate(morphs):
        height = m.rest_height()
        for node, origin in enumerate(m.rest_positions()):
            expected = np.array(origin) + np.array([0, 0, height])
            np.testing.assert_allclose(state.position[i, node].numpy(), expected, atol=1e-5)
    obs = graph_observation(state, td, torch.zeros(3, 3), torch.zeros(3, dtype=torch.bool))
    assert torch.all(obs["goal"] == 0)
    assert torch.all(obs["node_vectors"][2, 1:] == 0)  # padding of the atomic body
    assert obs["node_scalars"].shape == (3, 32, 26)


def test_invalid_arguments():
    with pytest.raises(ValueError, match="frame_skip"):
        BatchedPhysics(2, 32, 0)
    with pytest.raises(ValueError, match="num_threads"):
        BatchedPhysics(2, 32, 1, num_threads=0)
