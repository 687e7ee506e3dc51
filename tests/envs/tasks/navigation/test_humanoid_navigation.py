"""HumanoidNavigation: specs, defaults, rewards from MjData, ends, contact invariance, seeding, standing."""

import copy
import math

import mujoco
import numpy as np
import pytest
import torch
from torchrl.collectors import Collector
from torchrl.envs import TransformedEnv
from torchrl.envs.utils import check_env_specs

from equievo import keys
from equievo.envs import AttributeStage, HumanoidNavigation, preset
from equievo.envs.scene.builder import kinematic_rest_height
from equievo.envs.tasks.navigation.goals import GoalProcess
from equievo.envs.tasks.navigation.humanoid import contact_cost
from equievo.episode import EndReason, Stage

N = 32


def _env(b=2, **kwargs):
    kwargs.setdefault("seed", 0)
    kwargs.setdefault("num_threads", 2)
    return HumanoidNavigation(batch_size=[b], **kwargs)


def _actions(steps, b, seed, scale=1.0):
    g = torch.Generator().manual_seed(seed)
    return (torch.rand(steps, b, N, 3, generator=g) * 2 - 1) * scale


def _step(env, td, action):
    td = td.clone(False)
    td.set(keys.ACTION, action)
    out = env.step(td)
    return out, out["next"].exclude(keys.REWARD, keys.DONE, keys.TERMINATED, keys.TRUNCATED)


def _yaw(theta):
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@pytest.mark.parametrize("b", [1, 4])
def test_check_env_specs(b):
    env = _env(b)
    check_env_specs(env, seed=1)
    env.close()


def test_defaults_follow_spec():
    env = _env(1)
    assert env.control_dt == pytest.approx(0.015) and env.frame_skip == 5 and env.max_control_steps == 1000
    model = env._physics.models[0]
    assert model.opt.timestep == pytest.approx(0.003)
    assert env.healthy_z == (1.0, 2.0)
    assert env.goals == GoalProcess((3.0, 4.0), 0.5)
    assert env.weights == {
        "success": 1000.0,
        "forward": 1.25,
        "distance": 1.0,
        "control": 0.1,
        "contact": 0.5e-6,
        "survive": 5.0,
    }
    assert env.contact_cost_max == 10.0
    root = env._physics.indices[0].root_body_id
    # the paper's code's gym humanoid: 42.12 kg (its XML in MuJoCo 4.0.1), 17 motors limited to +-0.4
    assert model.body_subtreemass[root] == pytest.approx(42.12, rel=0.01)
    assert env._physics.indices[0].num_nodes == 18 and model.nu == 17
    np.testing.assert_array_equal(model.actuator_ctrlrange, np.tile([-0.4, 0.4], (17, 1)))
    assert model.actuator_ctrllimited.all() and env.time_base == "timestep"
    env.close()


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"goal_distance": (4.0, 3.0)}, "goal_distance"),
        ({"goal_radius": 0.0}, "goal_radius"),
        ({"contact_cost_weight": float("inf")}, "contact_cost_weight"),
        ({"contact_cost_max": -1.0}, "contact_cost_max"),
        ({"forward_reward_weight": float("nan")}, "forward_reward_weight"),
        ({"density": 0.0}, "density"),
        ({"time_base": "second"}, "time_base"),
        ({"ctrl_range": 0.0}, "ctrl_range"),
        ({"healthy_z": (2.0, 1.0)}, "healthy_z"),
    ],
)
def test_invalid_arguments(kwargs, field):
    with pytest.raises(ValueError, match=field):
        HumanoidNavigation(batch_size=[1], **kwargs)


def test_collector_with_competevo_attribute_stage():
    base = _env(2, max_control_steps=20)
    env = TransformedEnv(base, AttributeStage(1, mode="competevo"))
    check_env_specs(env, seed=0)
    template = base._initial_td.clone()
    collector = Collector(
        env, None, frames_per_batch=2 * 25, total_frames=2 * 50, auto_register_policy_transforms=False
    )
    stages, scaled = set(), 0
    for batch in collector:
        assert batch[keys.ATTRIBUTE_ACTION].shape[-1] == 5
        assert keys.STRUCTURE_ACTION not in batch.keys(True)
        stages.update(batch[keys.STAGE].flatten().tolist())
        control = batch[keys.STAGE] == int(Stage.CONTROL)
        bone = batch[keys.BONE][control].norm(dim=-1)
        ref = template.get(keys.BONE[-1])[0].norm(dim=-1).expand_as(bone)
        nonzero = ref > 0
        ratio = bone[nonzero] / ref[nonzero]
        assert ratio.ge(0.5 - 1e-5).all() and ratio.le(1.5 + 1e-5).all()  # design_ops: length x (1 + 0.5 s)
        scaled += int((ratio - 1).abs().gt(1e-3).any())
        # the structure never changes
        assert torch.equal(batch[keys.NODE_MASK], template.get(keys.NODE_MASK[-1])[0].expand_as(batch[keys.NODE_MASK]))
    collector.shutdown()
    assert stages == {int(Stage.ATTRIBUTE), int(Stage.CONTROL)}
    assert scaled > 0
    env.close()


def _snapshot(env, i):
    data = env._physics.datas[i]
    return copy.deepcopy(data), env._target[i].double().numpy().copy()


def _reference_terms(env, i, data, target, action):
    """Steps a copy of element ``i``'s MjData with plain MuJoCo calls and computes every term."""
    model, index = env._physics.models[i], env._physics.indices[i]
    root = index.root_body_id
    prev = np.linalg.norm(target[:2] - data.qpos[index.root_qpos_adr : index.root_qpos_adr + 2])
    act = np.clip(action.double().numpy(), -1.0, 1.0)
    data.ctrl[:] = 0.0
    valid = index.actuator_id >= 0
    data.ctrl[index.actuator_id[valid]] = act[valid]
    mujoco.mj_step(model, data, nstep=env.frame_skip)
    mujoco.mj_kinematics(model, data)
    mujoco.mj_comPos(model, data)
    mujoco.mj_comVel(model, data)
    mujoco.mj_rnePostConstraint(model, data)
    velocity = np.zeros(6)
    mujoco.mj_objectVelocity(model, data, mujoco.mjtObj.mjOBJ_BODY, root, velocity, 0)
    heading = data.xmat[root].reshape(3, 3)[:2, 0]
    heading = heading / np.linalg.norm(heading)
    distance = np.linalg.norm(target[:2] - data.qpos[index.root_qpos_adr : index.root_qpos_adr + 2])
    agent = np.flatnonzero(model.body_rootid == root)  # every body of the agent's tree
    contact = 0.5e-6 * np.square(data.cfrc_ext[agent]).sum()
    return data, {
        "success": 0.0,
        # the paper's code divides both displacements by the physics timestep (0.003 s), not the control step
        "forward": 1.25 * float(heading @ velocity[3:5]) * env.frame_skip,
        "distance": (prev - distance) / model.opt.timestep,
        "control": -0.1 * float(np.square(data.ctrl).sum()),
        "contact": -min(contact, 10.0),
        "survive": 5.0,
    }


@pytest.mark.parametrize("time_base", ["timestep", "control"])
def test_every_reward_term_against_mjdata(time_base):
    env = _env(2, seed=3, time_base=time_base)
    td = env.reset()
    for action in _actions(7, 2, seed=1, scale=0.4):  # both bodies touch the floor at the next step
        out, td = _step(env, td, action)
    assert not bool(out["next", keys.DONE].any())
    action = _actions(1, 2, seed=2, scale=0.8)[0]
    refs = [_snapshot(env, i) for i in range(2)]
    out, _ = _step(env, td, action)
    terms = out["next", keys.REWARD_TERMS]
    masked = torch.where(td[keys.ACTUATOR_MASK], action, 0.0)
    for i in range(2):
        data, expected = _reference_terms(env, i, *refs[i], masked[i])
        if time_base == "control":  # the named option: rates per second of control time, 5x smaller
            expected["forward"] /= env.frame_skip
            expected["distance"] /= env.frame_skip
        np.testing.assert_array_equal(data.qpos, env._physics.datas[i].qpos)  # the reference steps identically
        for name, value in expected.items():
            assert terms[name][i, 0].item() == pytest.approx(value, rel=1e-4, abs=1e-3), name
            if name != "success":
                assert value != 0.0, name  # a real state: every term is live
        total = sum(expected.values())
        assert out["next", keys.REWARD][i, 0].item() == pytest.approx(total, rel=1e-4, abs=2e-3)
    env.close()


def test_contact_cost_is_capped():
    env = _env(1, contact_cost_weight=1.0)
    td = env.reset()
    for _ in range(10):
        out, td = _step(env, td, torch.zeros(1, N, 3))
    assert out["next", keys.REWARD_TERMS, "contact"].item() == -10.0
    env.close()


def test_goal_reached_pays_and_draws_a_new_goal():
    env = _env(2)
    env.reset()
    data = env._physics.datas[0]
    root = data.qpos[:3].copy()
    td = env.set_state(0, root, data.qpos[3:7].copy(), target=(root[0] + 0.1, root[1], 0.0))
    out, _ = _step(env, td, torch.zeros(2, N, 3))
    nxt = out["next"]
    assert nxt[keys.REWARD_TERMS, "success"][:, 0].tolist() == [1000.0, 0.0]
    assert nxt[keys.GOALS_REACHED][:, 0].tolist() == [1, 0]
    assert 3.0 - 1e-4 <= nxt[keys.GOAL][0, :2].norm().item() <= 4.0 + 1e-4
    assert not bool(nxt[keys.DONE].any())
    env.close()


def test_set_state_restarts_the_distance_measure():
    env = _env(1)
    env.reset()
    td = env.set_state(0, (5.0, -4.0, 1.15), (1.0, 0.0, 0.0, 0.0), target=(8.0, -4.0, 0.0))
    out, _ = _step(env, td, torch.zeros(1, N, 3))
    # one control step moves the root by millimetres: no teleport artefact in the rate
    assert abs(out["next", keys.REWARD_TERMS, "distance"].item()) < 5.0  # a teleport: ~1000
    env.close()


@pytest.mark.parametrize("height, ends", [(0.9, True), (1.15, False), (2.2, True)])
def test_terminates_outside_height_bounds(height, ends):
    env = _env(2)
    env.reset()
    td = env.set_state(1, (0.0, 0.0, height), (1.0, 0.0, 0.0, 0.0))
    out, _ = _step(env, td, torch.zeros(2, N, 3))
    assert out["next", keys.TERMINATED][:, 0].tolist() == [False, ends]
    expected = EndReason.OUT_OF_BOUNDS if ends else EndReason.RUNNING
    assert out["next", keys.END_REASON][1, 0].item() == expected
    env.close()


def test_truncates_at_max_steps():
    env = _env(1, max_control_steps=3)
    td = env.reset()
    for _ in range(3):
        out, td = _step(env, td, torch.zeros(1, N, 3))
    assert out["next", keys.TRUNCATED].item() and not out["next", keys.TERMINATED].item()
    assert out["next", keys.END_REASON].item() == EndReason.TRUNCATED
    env.close()


def _l1_squared(forces):
    """Negative control: element-wise abs (L1 norm) of each 3-vector, squared: not rotation invariant."""
    return (forces[..., :3].abs().sum(-1).square() + forces[..., 3:].abs().sum(-1).square()).sum(-1)


def test_contact_term_is_invariant_to_rotating_the_scene():
    env = _env(2, seed=5, num_threads=1)
    td = env.reset()
    for action in _actions(15, 2, seed=0, scale=0.3):
        _, td = _step(env, td, action)
    source = env._physics.datas[0]
    qpos, qvel = source.qpos.copy(), source.qvel.copy()
    theta = 1.1
    rot = _yaw(theta)
    for i, r, angle in ((0, np.eye(3), 0.0), (1, rot, theta)):
        data = env._physics.datas[i]
        data.qpos[:], data.qvel[:] = qpos, qvel
        data.qpos[:3] = r @ qpos[:3]
        mujoco.mju_mulQuat(data.qpos[3:7], np.array([math.cos(angle / 2), 0.0, 0.0, math.sin(angle / 2)]), qpos[3:7])
        data.qvel[:3] = r @ qvel[:3]  # free-joint linear velocity is world-frame; angular is body-frame
    env._physics.forward([0, 1])
    env._on_target_changed([0, 1])  # the bodies moved: restart the distance measure (as set_state does)
    td = env.observe()
    out, _ = _step(env, td, _actions(1, 1, seed=4, scale=0.3)[0].expand(2, N, 3))
    contact = out["next", keys.REWARD_TERMS, "contact"][:, 0]
    assert contact[0].item() < -1e-3  # feet on the floor: a live term
    assert contact[1].item() == pytest.approx(contact[0].item(), rel=1e-6)
    forces = env.external_forces()
    # the forces themselves rotate with the scene (torque and force halves alike)
    r = torch.as_tensor(rot)
    rotated = torch.cat([forces[0, :, :3] @ r.T, forces[0, :, 3:] @ r.T], dim=-1)
    torch.testing.assert_close(forces[1], rotated, rtol=1e-5, atol=1e-4 * forces.abs().max().item())
    cost = contact_cost(forces, 1.0, math.inf)
    assert cost[1].item() == pytest.approx(cost[0].item(), rel=1e-9)
    # negative control: an element-wise abs variant changes under the same rotation
    l1 = _l1_squared(forces)
    assert abs(l1[1].item() - l1[0].item()) > 1e-3 * l1[0].item()
    env.close()


def test_contact_cost_of_rotated_forces_exact():
    g = torch.Generator().manual_seed(0)
    forces = torch.randn(3, 18, 6, generator=g, dtype=torch.float64) * 300
    r = torch.as_tensor(_yaw(0.7))
    rotated = torch.cat([forces[..., :3] @ r.T, forces[..., 3:] @ r.T], dim=-1)
    torch.testing.assert_close(
        contact_cost(rotated, 0.5e-6, math.inf), contact_cost(forces, 0.5e-6, math.inf), rtol=1e-12, atol=0
    )
    assert not torch.allclose(_l1_squared(rotated), _l1_squared(forces), rtol=1e-3)


def test_same_seed_same_rollout_bit_for_bit():
    actions = _actions(12, 3, seed=5)
    runs = []
    for seed, global_seed in ((7, 0), (7, 1), (8, 0)):
        torch.manual_seed(global_seed)  # the env draws from its own generator only
        env = _env(3, seed=seed)
        td = env.reset()
        frames = [td[keys.NODE_VECTORS].clone(), td[keys.GOAL].clone()]
        for action in actions:
            out, td = _step(env, td, action)
            frames += [td[keys.NODE_SCALARS].clone(), out["next", keys.REWARD].clone()]
            frames += [out["next", keys.REWARD_TERMS, name].clone() for name in HumanoidNavigation.reward_terms]
        runs.append(frames)
        env.close()
    assert all(torch.equal(a, b) for a, b in zip(runs[0], runs[1], strict=True))
    assert not all(torch.equal(a, b) for a, b in zip(runs[0], runs[2], strict=True))


def test_start_stands_on_the_floor_above_the_lower_bound():
    env = _env(16, seed=2)
    for _ in range(2):
        env.reset()
        for i in range(16):
            model, data, index = env._physics.models[i], env._physics.datas[i], env._physics.indices[i]
            root_z = data.xpos[index.root_body_id, 2]
            lowest = root_z - kinematic_rest_height(model, data, index)
            assert root_z >= env.healthy_z[0]
            assert 0.0 <= lowest <= 0.05  # not in the floor, not dropped from high
            assert all(data.contact[k].dist >= -1e-9 for k in range(data.ncon))
    assert preset("humanoid").rest_height() > env.healthy_z[0]
    env.close()


def test_zero_action_stands_for_20_control_steps():
    env = _env(8, seed=4)
    td = env.reset()
    for t in range(20):
        out, td = _step(env, td, torch.zeros(8, N, 3))
        assert not bool(out["next", keys.DONE].any()), f"fell at control step {t + 1}"
    assert td[keys.CONTROL_STEPS][:, 0].eq(20).all()
    env.close()


def test_benchmark_script_quick():
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[4] / "benchmarks" / "humanoid_env_throughput.py"
    spec = importlib.util.spec_from_file_location("humanoid_env_throughput", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    result = module.main(["--quick"])[2]
    assert result["env"] > 0 and result["raw"] > 0 and math.isfinite(result["ratio"])
    assert 0 < result["contact_share"] < 1
