"""AntNavigation: specs, seeding, resets, rewards, ends, design stages, equivariance, collector."""

import math

import mujoco
import numpy as np
import pytest
import torch
from torchrl.collectors import Collector
from torchrl.envs.utils import check_env_specs

from equievo import keys
from equievo.channels import SCALAR_LAYOUT, VECTOR_LAYOUT
from equievo.envs import AntNavigation, Morphology, MorphologyError, preset
from equievo.episode import EndReason, Stage


def _env(b=2, **kwargs):
    kwargs.setdefault("seed", 0)
    kwargs.setdefault("num_threads", 2)
    return AntNavigation(batch_size=[b], **kwargs)


def _random_actions(steps, b, seed):
    g = torch.Generator().manual_seed(seed)
    return torch.rand(steps, b, 32, 3, generator=g) * 2 - 1


def _step(env, td, action):
    td = td.clone(False)
    td.set(keys.ACTION, action)
    out = env.step(td)
    return out, out["next"].exclude(keys.REWARD, keys.DONE, keys.TERMINATED, keys.TRUNCATED)


@pytest.mark.parametrize("b", [1, 8])
def test_check_env_specs(b):
    env = _env(b)
    check_env_specs(env, seed=1)
    env.close()


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"batch_size": [0]}, "batch_size"),
        ({"batch_size": [2, 2]}, "batch_size"),
        ({"max_nodes": 0}, "max_nodes"),
        ({"timestep": -1.0}, "timestep"),
        ({"frame_skip": 0}, "frame_skip"),
        ({"max_control_steps": 0}, "max_control_steps"),
        ({"goal_distance": (4.0, 3.0)}, "goal_distance"),
        ({"goal_radius": 0.0}, "goal_radius"),
        ({"healthy_z": (0.8, 0.2)}, "healthy_z"),
        ({"init_noise": -0.1}, "init_noise"),
        ({"success_reward": float("nan")}, "success_reward"),
        ({"morphology": ["ant"]}, "morphology"),
        ({"morphology": 3}, "morphology"),
        ({"num_threads": 0}, "num_threads"),
    ],
)
def test_invalid_arguments(kwargs, field):
    kwargs = {"batch_size": [2], **kwargs}
    with pytest.raises(ValueError, match=field):
        AntNavigation(**kwargs)


def test_too_many_nodes_raises_morphology_error():
    with pytest.raises(MorphologyError):
        AntNavigation(batch_size=[1], morphology="humanoid", max_nodes=8)


def test_same_seed_same_rollout_bit_for_bit():
    actions = _random_actions(15, 3, seed=5)
    runs = []
    for seed in (7, 7, 8):
        env = _env(3, seed=seed)
        td = env.reset()
        frames = [td[keys.NODE_VECTORS].clone()]
        for t in range(15):
            out, td = _step(env, td, actions[t])
            frames += [td[keys.NODE_SCALARS].clone(), td[keys.NODE_VECTORS].clone(), out["next", keys.REWARD].clone()]
        runs.append(frames)
        env.close()
    assert all(torch.equal(a, b) for a, b in zip(runs[0], runs[1], strict=True))
    assert not all(torch.equal(a, b) for a, b in zip(runs[0], runs[2], strict=True))


def test_set_seed_restarts_the_generator():
    env = _env(2)
    env.set_seed(3)
    a = env.reset()[keys.GOAL].clone()
    env.set_seed(3)
    b = env.reset()[keys.GOAL].clone()
    assert torch.equal(a, b)


def test_partial_reset_only_restarts_masked_elements():
    env = _env(2)
    td = env.reset()
    for action in _random_actions(5, 2, seed=0):
        _, td = _step(env, td, action)
    before = td.clone()
    td.set("_reset", torch.tensor([[True], [False]]))
    reset = env.reset(td)
    assert reset[keys.CONTROL_STEPS][:, 0].tolist() == [0, 5]
    assert torch.equal(reset[keys.NODE_VECTORS][1], before[keys.NODE_VECTORS][1])
    assert not torch.equal(reset[keys.NODE_VECTORS][0], before[keys.NODE_VECTORS][0])
    assert not torch.equal(reset[keys.GOAL][0], before[keys.GOAL][0])
    assert env._physics.datas[0].time == 0.0 and env._physics.datas[1].time > 0.0


def test_reward_terms_sum_to_reward_and_forward_weight():
    env = _env(2, forward_reward_weight=5.0)
    td = env.reset()
    for action in _random_actions(6, 2, seed=1):
        out, td = _step(env, td, action)
        terms = out["next", keys.REWARD_TERMS]
        total = sum(terms[name] for name in AntNavigation.reward_terms)
        torch.testing.assert_close(total, out["next", keys.REWARD])
        assert torch.all(terms["survive"] == 1.0)
        # the ant has 8 hinges: only masked (actuated) entries are charged
        mask = td[keys.ACTUATOR_MASK]
        expected = -0.01 * torch.where(mask, action, 0.0).square().flatten(1).sum(1, keepdim=True)
        torch.testing.assert_close(terms["control"], expected)
    assert torch.any(terms["forward"] != 0)


def test_goal_reached_pays_and_draws_a_new_goal():
    env = _env(2)
    env.reset()
    root = env._physics.datas[0].qpos[:3].copy()
    td = env.set_state(0, root, env._physics.datas[0].qpos[3:7].copy(), target=(root[0], root[1], 0.0))
    out, td = _step(env, td, torch.zeros(2, 32, 3))
    nxt = out["next"]
    assert nxt[keys.REWARD_TERMS, "success"][:, 0].tolist() == [1000.0, 0.0]
    assert nxt[keys.GOALS_REACHED][:, 0].tolist() == [1, 0]
    distance = nxt[keys.GOAL][0, :2].norm().item()
    assert 3.0 - 1e-4 <= distance <= 4.0 + 1e-4
    assert not bool(nxt[keys.DONE].any())


def test_terminates_outside_height_bounds():
    env = _env(2)
    env.reset()
    d = env._physics.datas[1]
    td = env.set_state(1, (0.0, 0.0, 1.5), (1.0, 0.0, 0.0, 0.0))
    out, _ = _step(env, td, torch.zeros(2, 32, 3))
    assert out["next", keys.TERMINATED][:, 0].tolist() == [False, True]
    assert out["next", keys.END_REASON][1, 0].item() == EndReason.OUT_OF_BOUNDS
    assert d.time > 0


def test_truncates_at_max_steps():
    env = _env(1, max_control_steps=3)
    td = env.reset()
    for _ in range(3):
        out, td = _step(env, td, torch.zeros(1, 32, 3))
    assert out["next", keys.TRUNCATED].item() and not out["next", keys.TERMINATED].item()
    assert out["next", keys.END_REASON].item() == EndReason.TRUNCATED


def test_nan_action_ends_only_that_element():
    env = _env(2)
    td = env.reset()
    action = torch.zeros(2, 32, 3)
    action[0, 2, 0] = float("nan")  # node 2: an actuated hinge of both ants
    action[1, 20, 2] = float("nan")  # padding entry of element 1: ignored
    time_before = env._physics.datas[0].time
    out, nxt = _step(env, td, action)
    assert out["next", keys.TERMINATED][:, 0].tolist() == [True, False]
    assert out["next", keys.END_REASON][:, 0].tolist() == [EndReason.NON_FINITE_ACTION, EndReason.RUNNING]
    assert env._physics.datas[0].time == time_before
    assert out["next", keys.REWARD][0].item() == 0.0
    assert all(torch.isfinite(v).all() for v in nxt.values(True, True) if v.is_floating_point())


def test_non_finite_state_terminates_with_clean_observation():
    env = _env(2)
    td = env.reset()
    env._physics.datas[0].qvel[0] = float("nan")
    out, nxt = _step(env, td, torch.zeros(2, 32, 3))
    assert out["next", keys.END_REASON][:, 0].tolist() == [EndReason.NON_FINITE_STATE, EndReason.RUNNING]
    assert bool(out["next", keys.TERMINATED][0])
    assert all(torch.isfinite(v).all() for v in out["next"].values(True, True) if v.is_floating_point())


def test_design_stage_runs_no_physics_and_observes_rest_pose():
    env = _env(2)
    td = env.reset()
    td[keys.STAGE] = torch.tensor([int(Stage.STRUCTURE), int(Stage.CONTROL)])
    td[keys.STRUCTURE_STEPS_LEFT] = torch.tensor([2, 0])
    td[keys.ATTRIBUTE_STEPS_LEFT] = torch.tensor([1, 0])
    times = [d.time for d in env._physics.datas]
    out, nxt = _step(env, td, _random_actions(1, 2, 0)[0])
    assert env._physics.datas[0].time == times[0]
    assert env._physics.datas[1].time > times[1]
    assert out["next", keys.REWARD][0].item() == 0.0
    assert not bool(out["next", keys.DONE][0])
    assert nxt[keys.STAGE].tolist() == [int(Stage.STRUCTURE), int(Stage.CONTROL)]
    assert nxt[keys.STRUCTURE_STEPS_LEFT].tolist() == [2, 0]
    vectors = nxt[keys.NODE_VECTORS][0]
    assert torch.all(vectors[..., VECTOR_LAYOUT["linear_velocity"]] == 0)
    assert torch.all(vectors[..., VECTOR_LAYOUT["target"]] == 0)
    assert torch.all(nxt[keys.GOAL][0] == 0)
    rest = preset("ant_no_aux").rest_height()
    assert nxt[keys.NODE_SCALARS][0, 0, SCALAR_LAYOUT["height"]].item() == pytest.approx(rest, abs=1e-5)
    assert nxt[keys.CONTROL_STEPS][:, 0].tolist() == [0, 1]


def test_attribute_stage_end_rebuilds_from_the_input_morphology():
    env = _env(2)
    td = env.reset()
    model_before = env._physics.models[0]
    td[keys.STAGE] = torch.tensor([int(Stage.ATTRIBUTE), int(Stage.CONTROL)])
    longer = td[keys.BONE].clone()
    longer[0, 2] *= 1.5  # first ankle bone
    td[keys.BONE] = longer
    out, nxt = _step(env, td, torch.zeros(2, 32, 3))
    model = env._physics.models[0]
    assert model is not model_before
    assert model.geom_size.sum() > model_before.geom_size.sum()
    assert env._physics.models[1] is model_before
    assert torch.equal(nxt[keys.BONE][0], longer[0])
    assert nxt[keys.STAGE].tolist() == [int(Stage.CONTROL)] * 2
    assert nxt[keys.CONTROL_STEPS][0].item() == 0
    assert not bool(out["next", keys.DONE].any())
    assert nxt[keys.GOAL][0, :2].norm().item() >= 3.0 - 1e-4
    xml = env.morphology_to_mjcf(0)
    assert mujoco.MjModel.from_xml_string(xml).nbody == model.nbody
    # a reset restores the initial morphology and model
    env.reset()
    assert env._physics.models[0] is model_before


def test_compile_failure_ends_that_episode_cleanly():
    env = _env(2)
    td = env.reset()
    td[keys.STAGE] = torch.tensor([int(Stage.ATTRIBUTE), int(Stage.CONTROL)])
    radius = td[keys.RADIUS].clone()
    radius[0, 1] = -1.0
    td[keys.RADIUS] = radius
    out, _ = _step(env, td, torch.zeros(2, 32, 3))
    assert out["next", keys.TERMINATED][:, 0].tolist() == [True, False]
    assert out["next", keys.END_REASON][0, 0].item() == EndReason.COMPILE_FAILED


def _yaw_quat(angle):
    return np.array([math.cos(angle / 2), 0.0, 0.0, math.sin(angle / 2)])


def _quat_mul(a, b):
    out = np.zeros(4)
    mujoco.mju_mulQuat(out, a, b)
    return out


def test_observation_rotates_with_the_scene():
    env = _env(2, init_noise=0.0)
    env.reset()
    rng = np.random.default_rng(0)
    quat = rng.normal(size=4)
    quat /= np.linalg.norm(quat)
    joints = rng.uniform(-0.3, 0.3, size=(32, 3))
    pos, goal = np.array([0.4, -0.7, 0.6]), np.array([2.0, 1.5, 0.0])
    theta = 0.9
    rot = np.array([[math.cos(theta), -math.sin(theta), 0], [math.sin(theta), math.cos(theta), 0], [0, 0, 1]])
    env.set_state(0, pos, quat, joints, target=goal)
    qvel = rng.normal(size=env._physics.datas[0].qvel.shape)
    env._physics.datas[0].qvel[:] = qvel
    obs = env.set_state(1, rot @ pos, _quat_mul(_yaw_quat(theta), quat), joints, target=rot @ goal)
    d1 = env._physics.datas[1]
    d1.qvel[:] = qvel
    d1.qvel[0:3] = rot @ qvel[0:3]  # world-frame linear velocity of the free joint rotates
    # free-joint angular velocity qvel[3:6] is body-frame: unchanged under a world rotation
    env._physics.datas[0].qvel[:] = qvel
    env._physics.forward([0, 1])
    obs = env.observe()
    s, v = obs[keys.NODE_SCALARS], obs[keys.NODE_VECTORS]
    torch.testing.assert_close(s[1], s[0], atol=1e-4, rtol=1e-4)
    r = torch.tensor(rot, dtype=torch.float32)
    torch.testing.assert_close(v[1], torch.einsum("ij,njc->nic", r, v[0]), atol=1e-4, rtol=1e-4)
    torch.testing.assert_close(obs[keys.GOAL][1], r @ obs[keys.GOAL][0], atol=1e-4, rtol=1e-4)
    pos_rot = torch.einsum("ij,nj->ni", r, obs[keys.NODE_POSITIONS][0])
    torch.testing.assert_close(obs[keys.NODE_POSITIONS][1], pos_rot, atol=1e-4, rtol=1e-4)
    # negative control: the vectors do change (the check can fail)
    assert not torch.allclose(v[1], v[0], atol=1e-3)


def test_collector_with_random_policy():
    env = _env(2)
    collector = Collector(env, policy=None, frames_per_batch=20, total_frames=40, auto_register_policy_transforms=False)
    batches = [batch for batch in collector]
    collector.shutdown()
    assert len(batches) == 2
    assert batches[0][keys.NODE_VECTORS].shape[-2:] == (3, 9)
    env.close()


def test_rollout_50():
    env = _env(2, max_control_steps=30)
    td = env.rollout(50, break_when_any_done=False)
    assert td.shape == (2, 50)
    assert bool(td["next", keys.TRUNCATED].any())
    env.close()


def test_heterogeneous_batch():
    atomic = preset("atomic")
    env = AntNavigation(batch_size=[2], morphology=["ant_no_aux", atomic], seed=0, num_threads=2)

    def zero_torque(td):  # deterministic: a random policy can tip the ant over
        return td.set(keys.ACTION, torch.zeros(2, env.max_nodes, 3))

    td = env.rollout(40, zero_torque, break_when_any_done=False)
    assert td[keys.NODE_MASK][0, 0].sum().item() == 9
    assert td[keys.NODE_MASK][1, 0].sum().item() == 1
    # Both start at the absolute start height and survive their first step; the torso
    # alone (it rests at 0.25, below 0.28) then falls out of bounds, the ant (no torque) does not.
    assert td[keys.NODE_POSITIONS].shape[-1] == 3
    assert td["next", keys.END_REASON][:, 0, 0].tolist() == [EndReason.RUNNING, EndReason.RUNNING]
    reasons = td["next", keys.END_REASON][1, :, 0]
    first_end = int((reasons != EndReason.RUNNING).nonzero()[0])
    assert first_end > 5 and reasons[first_end].item() == EndReason.OUT_OF_BOUNDS
    assert not bool((td["next", keys.END_REASON][0, :, 0] == EndReason.OUT_OF_BOUNDS).any())
    assert isinstance(env.morphology(1), Morphology)


def test_benchmark_script_quick():
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[4] / "benchmarks" / "env_throughput.py"
    spec = importlib.util.spec_from_file_location("env_throughput", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    result = module.main(["--quick"])
    assert result["env"] > 0 and result["raw"] > 0 and math.isfinite(result["ratio"])
    assert result["coevo"] > 0 and math.isfinite(result["coevo_ratio"])


def test_heading_channel_is_the_root_x_axis_in_world():
    import mujoco

    from equievo.channels import VECTOR_CHANNEL_NAMES

    env = AntNavigation(batch_size=[2], seed=3, num_threads=1)
    td = env.reset()
    channel = VECTOR_CHANNEL_NAMES.index("heading")
    assert env.vector_channel_names[channel] == "heading"
    for i in range(2):
        model, data = env._physics.models[i], env._physics.datas[i]
        mujoco.mj_kinematics(model, data)
        body = env._physics.indices[i].root_body_id
        x_axis = torch.as_tensor(data.xmat[body].reshape(3, 3)[:, 0], dtype=torch.float32)
        torch.testing.assert_close(td[keys.NODE_VECTORS][i, 0, :, channel], x_axis, atol=1e-5, rtol=0)
    # the random start yaw differs between the two scenes, so do their headings
    assert not torch.allclose(td[keys.NODE_VECTORS][0, 0, :, channel], td[keys.NODE_VECTORS][1, 0, :, channel])


def test_set_state_with_a_target_resets_the_previous_distance():
    env = _env(1, init_noise=0.0)
    env.reset()
    env.set_state(0, (0.0, 0.0, 0.75), (1.0, 0.0, 0.0, 0.0), target=(30.0, 40.0, 0.0))
    out, _ = _step(env, env.observe(), torch.zeros(1, 32, 3))
    distance = float(out["next", keys.REWARD_TERMS, "distance"][0, 0])
    # the body drops a few millimetres in one step: progress is ~0, not (d_old - 50) / dt
    assert abs(distance) < 1.0, distance
    # moving the root (no new target) also restarts the progress measure
    env.set_state(0, (20.0, 0.0, 0.75), (1.0, 0.0, 0.0, 0.0))
    out, _ = _step(env, env.observe(), torch.zeros(1, 32, 3))
    assert abs(float(out["next", keys.REWARD_TERMS, "distance"][0, 0])) < 1.0
    env.close()


def test_control_starts_at_the_absolute_start_height():
    env = _env(8, morphology="four_leg")
    env.reset()
    z = [float(d.qpos[i.root_qpos_adr + 2]) for d, i in zip(env._physics.datas, env._physics.indices, strict=True)]
    assert z == pytest.approx([0.75] * 8)
    env.close()
    # Transform2Act's start: 0.4 +- 0.1 with joint noise, never under the floor or the bound
    env = _env(64, morphology="four_leg", start_height=0.4, start_height_noise=0.1, init_noise=0.1)
    env.reset()
    z = torch.tensor(
        [float(d.qpos[i.root_qpos_adr + 2]) for d, i in zip(env._physics.datas, env._physics.indices, strict=True)]
    )
    floor = max(env._physics.indices[0].rest_height, env.healthy_z[0]) + env.start_lift
    assert z.min() >= floor - 1e-9 and z.max() <= 0.5 + 1e-9 and z.std() > 0.01
    assert bool((z > floor + 1e-6).any())
    joints = np.concatenate([d.qpos[7:] for d in env._physics.datas])
    assert np.abs(joints).max() > 0.01
    env.close()


def test_forward_term_is_zero_for_a_vertical_heading():
    """A root x axis with no horizontal part (norm < HORIZONTAL_EPS) pays no forward reward.

    Element 0's x axis leans 5e-7 off vertical: dividing by the clamped norm (the ant's
    former guard) would give half the horizontal speed, so the case can fail. Element 1
    is a plain horizontal heading, the normalised dot product.
    """
    from equievo.envs.morphology.observation import BodyState
    from equievo.envs.tasks.navigation.goals import HORIZONTAL_EPS

    env = _env(2, forward_reward_weight=5.0)
    env.reset()
    n = env.max_nodes
    lean = 0.5 * HORIZONTAL_EPS
    rotation = torch.eye(3).expand(2, n, 3, 3).clone()
    rotation[0, 0] = torch.tensor([[lean, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, lean]])
    rotation[1, 0] = torch.tensor([[0.6, -0.8, 0.0], [0.8, 0.6, 0.0], [0.0, 0.0, 1.0]])
    velocity = torch.zeros(2, n, 3)
    velocity[:, 0] = torch.tensor([1.0, 2.0, 0.5])
    zeros = torch.zeros(2, n, 3)
    state = BodyState(torch.zeros(2, n, 3), rotation, velocity, zeros, zeros, zeros)
    terms = env._task_rewards(state, torch.zeros(2, n, 3), torch.zeros(2, dtype=torch.bool))
    assert terms["forward"][0].item() == 0.0
    assert terms["forward"][1].item() == pytest.approx(5.0 * (0.6 * 1.0 + 0.8 * 2.0))
    # negative control: the clamped division does not zero the near-vertical heading
    heading = rotation[0, 0, :2, 0]
    clamped = heading / heading.norm().clamp_min(HORIZONTAL_EPS)
    assert (clamped * velocity[0, 0, :2]).sum().item() == pytest.approx(0.5)
    env.close()
