"""AntsSumo: specs, multi-agent layout, arena radius, start layout, rewards and outcomes from MjData, design stage."""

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
from equievo.envs import SceneOptions, compile_scene, preset
from equievo.envs.stages.sumo_attribute import SumoAttributeStage
from equievo.envs.tasks.sumo.env import SUMO_NUM_SCALARS, SUMO_NUM_VECTORS, AntsSumo, set_arena_radius, start_layout
from equievo.envs.tasks.sumo.outcome import Outcome, SumoRewardWeights
from equievo.episode import EndReason, Stage
from equievo.matches import AgentPolicies
from equievo.modules import make_actor, make_critic
from equievo.objectives.advantage import make_advantage_module

N = 16
TOP = 0.5
UPRIGHT_Z = TOP + preset("ant").rest_height() + 0.005
FLIPPED = (0.0, 1.0, 0.0, 0.0)  # 180 deg about x: on its back, torso sphere on the arena


def _env(b=2, **kwargs):
    kwargs.setdefault("seed", 0)
    kwargs.setdefault("num_threads", 2)
    kwargs.setdefault("max_nodes", N)
    return AntsSumo(batch_size=[b], **kwargs)


def _yaw(theta):
    return (math.cos(theta / 2), 0.0, 0.0, math.sin(theta / 2))


def _step(env, td, action):
    td = td.clone(False)
    td.set(keys.AGENT_ACTION, action)
    return env.step(td)["next"]


def _root(data, agent):
    adr, dof = agent.root_qpos_adr, agent.root_dof_adr
    return data.qpos[adr : adr + 3].copy(), data.qvel[dof : dof + 3].copy()


def _is_out(data, scene, radius):
    out = []
    for agent in scene:
        p, _ = _root(data, agent)
        out.append(bool(math.hypot(p[0], p[1]) > radius or p[2] < TOP + 0.29))
    return out


# ---------------------------------------------------------------------------- specs, layout
@pytest.mark.parametrize("b", [1, 3])
def test_check_env_specs(b):
    env = _env(b)
    check_env_specs(env, seed=1)
    env.close()


def test_check_env_specs_with_attribute_stage():
    env = TransformedEnv(_env(2), SumoAttributeStage())
    check_env_specs(env, seed=1)
    env.close()


def test_multi_agent_layout():
    env = _env(2)
    assert env.reset_keys == [keys.RESET, keys.AGENT_RESET]
    assert keys.AGENT_DONE in env.done_keys and keys.DONE in env.done_keys
    assert env.reward_keys == [keys.AGENT_REWARD] and env.action_keys == [keys.AGENT_ACTION]
    td = env.rollout(3)
    assert td[keys.AGENTS].batch_size == (2, 3, 2)
    assert td[keys.AGENT_NODE_SCALARS].shape == (2, 3, 2, N, SUMO_NUM_SCALARS)
    assert td[keys.AGENT_NODE_VECTORS].shape == (2, 3, 2, N, 3, SUMO_NUM_VECTORS)
    assert td[(keys.AGENTS, *keys.BONE)].shape == (2, 3, 2, N, 3)
    assert td[keys.AGENT_ACTION].shape == (2, 3, 2, N, 3)
    assert td["next", keys.AGENT_REWARD].shape == (2, 3, 2, 1)
    assert td["next", keys.AGENT_DONE].shape == (2, 3, 2, 1) and td["next", keys.DONE].shape == (2, 3, 1)
    assert len(env.vector_channel_names) == SUMO_NUM_VECTORS
    env.close()


def test_defaults_follow_spec():
    env = _env(1)
    assert env.control_dt == pytest.approx(0.015) and env.frame_skip == 5 and env.max_control_steps == 500
    assert env.arena_radius == (2.5, 4.5) and env.arena_height == 0.5 and env.fall_height == 0.29
    assert env.weights == SumoRewardWeights(2000.0, 2000.0, 1000.0, 0.1, 10.0, 10.0, 2.0)
    model, _, scene = env.scene(0)
    assert model.opt.timestep == pytest.approx(0.003)
    assert model.opt.cone == mujoco.mjtCone.mjCONE_PYRAMIDAL and env.friction_cone == "pyramidal"
    g = scene.arena_geom_id
    assert model.geom_pos[g, 2] + model.geom_size[g, 1] == pytest.approx(0.5)  # arena top
    env.close()


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(arena_radius=(3.0, 2.0)),
        dict(max_control_steps=0),
        dict(start_inner=2.0),
        dict(dense_weight=1.5),
        dict(friction_cone="round"),
    ],
)
def test_invalid_arguments(kwargs):
    with pytest.raises(ValueError):
        _env(1, **kwargs)


# ---------------------------------------------------------------------------- arena radius
def test_set_arena_radius_equals_a_recompile():
    ant = preset("ant")
    options = SceneOptions(arena_radius=3.0, goal_marker=False)
    template, scene = compile_scene([ant, ant], options)
    edited = copy.copy(template)
    set_arena_radius(edited, scene, 4.1)
    fresh, _ = compile_scene([ant, ant], SceneOptions(arena_radius=4.1, goal_marker=False))
    differ = [
        name
        for name in dir(fresh)
        if not name.startswith("_")
        and isinstance(getattr(fresh, name), np.ndarray)
        and not np.array_equal(getattr(fresh, name), getattr(edited, name))
    ]
    assert differ == []
    # the check can fail: the template keeps its radius and differs from the fresh model
    assert not np.array_equal(template.geom_size, fresh.geom_size)
    assert not np.array_equal(template.bvh_aabb, fresh.bvh_aabb)
    # and the two models step the same state to the same bits
    datas = [mujoco.MjData(m) for m in (edited, fresh)]
    for m, d in zip((edited, fresh), datas, strict=True):
        d.qpos[0:3] = (3.9, 0.3, 1.1)  # an agent over the edge of the ring
        d.ctrl[:] = 0.5
        mujoco.mj_step(m, d, nstep=200)
    np.testing.assert_array_equal(datas[0].qpos, datas[1].qpos)


def test_radius_drawn_per_episode_and_written_into_the_model():
    env = _env(4)
    radii = []
    for _ in range(3):
        td = env.reset()
        r = td[keys.ARENA_RADIUS].squeeze(-1)
        assert bool(((r >= 2.5) & (r <= 4.5)).all())
        for i in range(4):
            model, _, scene = env.scene(i)
            assert model.geom_size[scene.arena_geom_id, 0] == pytest.approx(float(r[i]))
        radii.append(r)
        scalar = td[keys.AGENT_NODE_SCALARS][..., 0, -1]  # root row, arena radius column
        torch.testing.assert_close(scalar, r.unsqueeze(-1).expand(4, 2))
    assert len(torch.cat(radii).unique()) == 12
    # scenes own their models: one radius per scene
    assert len({id(env.scene(i)[0]) for i in range(4)}) == 4
    env.close()


def test_start_layout_opposite_sides_inside_the_ring():
    g = torch.Generator().manual_seed(0)
    radius = 2.5 + 2.0 * torch.rand(2000, generator=g, dtype=torch.float64)
    inner, gap = 0.3, 0.3 + 2.5 / 2
    xy, phi = start_layout(radius, inner, gap, g)
    c, s = phi.cos()[:, None], phi.sin()[:, None]
    x = xy[..., 0] * c + xy[..., 1] * s  # back into the unrotated frame
    y = -xy[..., 0] * s + xy[..., 1] * c
    assert bool((x[:, 0] <= -inner).all()) and bool((x[:, 1] >= inner).all())
    assert bool((x.abs() <= radius[:, None] - gap + 1e-9).all())
    assert bool((xy.norm(dim=-1) < radius[:, None] - 1.0).all())
    assert bool((y.abs() <= (radius[:, None] ** 2 - x**2).sqrt() - gap + 1e-9).all())
    # rotated layouts: the direction between the agents covers every angle
    angle = torch.atan2(*(xy[:, 1] - xy[:, 0]).unbind(-1)[::-1])
    assert torch.histc(angle, bins=8, min=-math.pi, max=math.pi).min() > 100


def test_start_state_on_the_arena_with_random_yaws():
    env = _env(3, init_noise=0.0)
    env.reset()
    yaws = []
    for i in range(3):
        _, data, scene = env.scene(i)
        for agent in scene:
            p, v = _root(data, agent)
            assert p[2] == pytest.approx(TOP + agent.rest_height + env.start_lift)
            assert np.abs(v).max() == 0.0
            q = data.qpos[agent.root_qpos_adr + 3 : agent.root_qpos_adr + 7]
            yaws.append(2 * math.atan2(q[3], q[0]))
    assert np.std(yaws) > 0.5
    env.close()


def test_start_height_drops_the_agents_as_the_code():
    """The paper's code registers both torsos at z 1.5 (1 m above the arena top); task=ants_sumo does the same."""
    from equievo.configs import make_config

    env = _env(2, init_noise=0.0, start_height=1.5)
    env.reset()
    for i in range(2):
        _, data, scene = env.scene(i)
        assert [_root(data, agent)[0][2] for agent in scene] == pytest.approx([1.5, 1.5])
    env.close()
    assert make_config(["task=ants_sumo"], config_name="train_sumo").task.start_state() == {
        "start_height": 1.5,
        "start_height_noise": 0.0,
        "init_noise": 0.1,
    }
    with pytest.raises(ValueError, match="start_height"):
        _env(1, start_height=float("nan"))


# ---------------------------------------------------------------------------- rewards from MjData
def _standing_pair(env, index, p0, p1, yaw0=0.3, yaw1=2.0, radius=3.5):
    return env.set_state(index, [(*p0, UPRIGHT_Z), (*p1, UPRIGHT_Z)], [_yaw(yaw0), _yaw(yaw1)], radius=radius)


def test_every_reward_term_against_mjdata():
    env = _env(2)
    env.reset()
    _standing_pair(env, 0, (-1.0, 0.4), (1.2, -0.5))
    _standing_pair(env, 1, (0.5, 1.5), (-0.8, -0.6), radius=2.8)
    for i, velocity in ((0, (1.5, -0.4, 0.0)), (1, (-0.3, 0.2, 0.0))):
        _, data, scene = env.scene(i)
        data.qvel[scene[0].root_dof_adr : scene[0].root_dof_adr + 3] = velocity
        env._physics.forward([i])
    td = env.observe()
    g = torch.Generator().manual_seed(3)
    action = torch.rand(2, 2, N, 3, generator=g) * 3 - 1.5  # some entries beyond [-1, 1]
    nxt = _step(env, td, action)
    terms = nxt[keys.AGENT_REWARD_TERMS]
    for i in range(2):
        _, data, scene = env.scene(i)
        roots = [_root(data, agent) for agent in scene]
        for a in range(2):
            (p, v), (q, _) = roots[a], roots[1 - a]
            mask = nxt[(keys.AGENTS, *keys.JOINT_MASK)][i, a]
            ctrl = torch.where(mask, action[i, a], 0.0).clamp(-1, 1)
            to_opp = (q - p)[:2]
            expected = {
                "control": -0.1 * float(ctrl.square().sum()),
                "push": -10.0 * math.exp(-math.hypot(q[0], q[1])),
                "move": 10.0 * max(float(np.dot(v[:2], to_opp / np.linalg.norm(to_opp))), 0.0),
                "survive": 2.0,
                "win": 0.0,
                "lose": 0.0,
                "draw": 0.0,
            }
            for name, value in expected.items():
                assert float(terms[name][i, a]) == pytest.approx(value, rel=1e-5, abs=1e-5), (i, a, name)
            assert float(nxt[keys.AGENT_REWARD][i, a]) == pytest.approx(sum(expected.values()), rel=1e-5, abs=1e-4)
    assert float(terms["move"][0, 0]) > 1.0  # agent 0 of scene 0 runs at its opponent
    env.close()


def test_dense_weight_anneals_dense_against_sparse():
    env = _env(1, max_control_steps=1)
    td = env.reset()
    action = torch.full((1, 2, N, 3), 0.5)
    plain = _step(env, td, action)
    total = plain[keys.AGENT_REWARD]
    terms = plain[keys.AGENT_REWARD_TERMS]
    dense = sum(terms[k] for k in ("control", "push", "move", "survive"))
    sparse = sum(terms[k] for k in ("win", "lose", "draw"))
    torch.testing.assert_close(total, dense + sparse)
    assert float(sparse.abs().min()) == 1000.0  # a time-limit draw
    env.set_dense_weight(0.25)
    env.reset()
    weighted = _step(env, env.observe(), action)
    t = weighted[keys.AGENT_REWARD_TERMS]
    dense = sum(t[k] for k in ("control", "push", "move", "survive"))
    sparse = sum(t[k] for k in ("win", "lose", "draw"))
    torch.testing.assert_close(weighted[keys.AGENT_REWARD], 0.25 * dense + 0.75 * sparse)
    with pytest.raises(ValueError):
        env.set_dense_weight(-0.1)
    env.close()


# ---------------------------------------------------------------------------- outcomes
CASES = {
    # scene: (agent 0 state, agent 1 state, expected outcome of agents 0 and 1)
    "running": (("in",), ("in",), (Outcome.RUNNING, Outcome.RUNNING)),
    "ring_out_1": (("in",), ("ring",), (Outcome.WIN, Outcome.LOSS)),
    "fallen_0": (("fallen",), ("in",), (Outcome.LOSS, Outcome.WIN)),
    "both_ring_out": (("ring",), ("ring",), (Outcome.DRAW, Outcome.DRAW)),
    "ring_and_fall": (("ring",), ("fallen",), (Outcome.DRAW, Outcome.DRAW)),
}
RADIUS = 3.0


def _place(kind, side):
    x = side * (RADIUS + 0.6 if kind == "ring" else 1.2)
    if kind == "fallen":
        return (x, 0.2, TOP + 0.25 + 0.002), FLIPPED
    return (x, 0.2, UPRIGHT_Z), _yaw(0.4 * side)


def test_every_outcome_against_mjdata():
    env = _env(len(CASES))
    env.reset()
    for i, (a0, a1, _) in enumerate(CASES.values()):
        (p0, q0), (p1, q1) = _place(a0[0], -1), _place(a1[0], 1)
        env.set_state(i, [p0, p1], [q0, q1], radius=RADIUS)
    nxt = _step(env, env.observe(), torch.zeros(len(CASES), 2, N, 3))
    outcome = nxt[keys.OUTCOME].squeeze(-1)
    terms = nxt[keys.AGENT_REWARD_TERMS]
    for i, (name, (a0, a1, expected)) in enumerate(CASES.items()):
        _, data, scene = env.scene(i)
        out = _is_out(data, scene, RADIUS)  # the direct computation
        assert out == [a0[0] != "in", a1[0] != "in"], name  # the constructed states are what they claim
        assert outcome[i].tolist() == [int(e) for e in expected], name
        win = [float(2000 * (out[1 - a] and not out[a])) for a in range(2)]
        lose = [float(-2000 * (out[a] and not out[1 - a])) for a in range(2)]
        draw = [float(-1000 * (out[0] and out[1]))] * 2
        assert terms["win"][i].squeeze(-1).tolist() == win, name
        assert terms["lose"][i].squeeze(-1).tolist() == lose, name
        assert terms["draw"][i].squeeze(-1).tolist() == draw, name
        ended = any(out)
        assert bool(nxt[keys.TERMINATED][i]) == ended and not bool(nxt[keys.TRUNCATED][i])
        assert nxt[keys.AGENT_TERMINATED][i].squeeze(-1).tolist() == [ended, ended]
        reason = int(EndReason.OUT_OF_BOUNDS) if ended else int(EndReason.RUNNING)
        assert nxt[keys.AGENT_END_REASON][i].squeeze(-1).tolist() == [reason, reason]
    # never a double win
    assert not bool((outcome == int(Outcome.WIN)).all(-1).any())
    env.close()


def test_time_limit_is_a_draw_and_a_last_step_loss_is_not():
    env = _env(2, max_control_steps=3)
    env.reset()
    _standing_pair(env, 0, (-1.0, 0.0), (1.0, 0.0))
    _standing_pair(env, 1, (-1.0, 0.0), (1.0, 0.0))
    td = env.observe()
    for step in range(3):
        if step == 2:  # scene 1: agent 1 is pushed off the ring in the last step
            _, data, scene = env.scene(1)
            adr = scene[1].root_qpos_adr
            data.qpos[adr : adr + 2] = (env._radius[1].item() + 0.5, 0.0)
            env._physics.forward([1])
            td = env.observe()
        nxt = _step(env, td, torch.zeros(2, 2, N, 3))
        td = nxt
        if step < 2:
            assert not bool(nxt[keys.DONE].any())
    assert nxt[keys.TRUNCATED].squeeze(-1).tolist() == [True, False]
    assert nxt[keys.TERMINATED].squeeze(-1).tolist() == [False, True]
    assert nxt[keys.AGENT_TRUNCATED][0].squeeze(-1).tolist() == [True, True]
    assert nxt[keys.OUTCOME].squeeze(-1).tolist() == [[int(Outcome.DRAW)] * 2, [int(Outcome.WIN), int(Outcome.LOSS)]]
    assert nxt[(keys.AGENT_REWARD_TERMS, "draw")].squeeze(-1).tolist() == [[-1000.0, -1000.0], [0.0, 0.0]]
    assert nxt[(keys.AGENT_REWARD_TERMS, "win")].squeeze(-1).tolist() == [[0.0, 0.0], [2000.0, 0.0]]
    assert nxt[keys.AGENT_END_REASON][:, 0, 0].tolist() == [int(EndReason.TRUNCATED), int(EndReason.OUT_OF_BOUNDS)]
    env.close()


def test_non_finite_action_ends_only_that_scene_without_outcome_rewards():
    env = _env(2)
    td = env.reset()
    action = torch.zeros(2, 2, N, 3)
    action[1, 0, 2, 0] = float("nan")  # node 2: the first hip (node 1 is the welded segment)
    nxt = _step(env, td, action)
    assert nxt[keys.TERMINATED].squeeze(-1).tolist() == [False, True]
    assert int(nxt[keys.AGENT_END_REASON][1, 0]) == int(EndReason.NON_FINITE_ACTION)
    assert nxt[keys.OUTCOME][1].squeeze(-1).tolist() == [int(Outcome.DRAW)] * 2
    assert float(nxt[keys.AGENT_REWARD][1].abs().sum()) == 0.0
    env.close()


# ---------------------------------------------------------------------------- resets, seeds
def test_partial_reset_restarts_only_masked_scenes():
    env = _env(2)
    env.reset()
    before = [env.scene(i)[1].qpos.copy() for i in range(2)]
    td = env.observe()
    td.set(keys.AGENT_RESET, torch.tensor([[False, False], [True, True]]))
    env.reset(td)
    np.testing.assert_array_equal(env.scene(0)[1].qpos, before[0])
    assert not np.array_equal(env.scene(1)[1].qpos, before[1])
    env.close()


def test_same_seed_same_rollout():
    outs = []
    for _ in range(2):
        env = _env(2, seed=7)
        env.set_seed(7)
        torch.manual_seed(0)
        outs.append(env.rollout(20, break_when_any_done=False))
        env.close()
    torch.testing.assert_close(outs[0]["next", keys.AGENT_REWARD], outs[1]["next", keys.AGENT_REWARD], rtol=0, atol=0)


# ---------------------------------------------------------------------------- design stage, collector
def test_attribute_stage_edits_each_agent_and_the_match_uses_it():
    env = TransformedEnv(_env(2, init_noise=0.0), SumoAttributeStage())
    td = env.reset()
    assert td[keys.AGENT_STAGE].tolist() == [[int(Stage.ATTRIBUTE)] * 2] * 2
    # design steps observe the rest pose: no velocities, no opponent, no radius
    assert float(td[keys.AGENT_GOAL].abs().max()) == 0.0
    assert float(td[keys.OPPONENT_VELOCITY].abs().max()) == 0.0
    assert float(td[keys.AGENT_NODE_SCALARS][..., -1].abs().max()) == 0.0
    mask = td[keys.AGENT_ATTRIBUTE_MASK]
    assert mask.shape == (2, 2, N, 5)
    assert not bool(mask[:, :, 0, 0].any()) and not bool(mask[:, :, 13:].any())  # the root's zero bone, padding
    assert bool(mask[:, :, 1, :2].all()) and not bool(mask[:, :, 1, 2:].any())  # the welded segment: no gear
    assert bool(mask[:, :, 2, :3].all()) and not bool(mask[:, :, 2, 3:].any())  # a hip: length, radius, one gear
    scale = torch.zeros(2, 2, N, 5)
    scale[:, 0] = 0.5  # agent 0: limbs x1.25, gears x1.2
    scale[:, 1] = -0.5  # agent 1: limbs x0.75, gears x0.8
    td.set(keys.AGENT_ACTION, torch.zeros(2, 2, N, 3))
    td.set(keys.AGENT_ATTRIBUTE_ACTION, scale)
    out = env.step(td)
    nxt = out["next"]
    assert nxt[keys.AGENT_STAGE].tolist() == [[int(Stage.CONTROL)] * 2] * 2
    radius = nxt[(keys.AGENTS, *keys.RADIUS)]
    torch.testing.assert_close(radius[:, 0, 2], torch.full((2,), 0.1))
    torch.testing.assert_close(radius[:, 1, 2], torch.full((2,), 0.06))
    # the stored transition keeps the pre-action morphology
    torch.testing.assert_close(out[(keys.AGENTS, *keys.RADIUS)][:, :, 2], torch.full((2, 2), 0.08))
    model, _, scene = env.base_env.scene(0)
    gears = [model.actuator_gear[scene[a].actuator_id[2, 0], 0] for a in range(2)]
    assert gears == pytest.approx([180.0, 120.0])
    assert float(nxt[keys.AGENT_GOAL].norm(dim=-1).min()) > 0.5  # the match has started
    env.close()


def _policies(env, method="equievo"):
    torch.manual_seed(0)
    dims = env.graph_dims()
    actor = make_actor(method=method, attribute_dim=5, **dims)
    critic = make_critic(method=method, num_scalars=dims["num_scalars"], num_vectors=dims["num_vectors"])
    return actor, critic


def test_collector_and_gae_with_the_agents_group():
    base = _env(2, max_control_steps=8)
    env = TransformedEnv(base, SumoAttributeStage())
    actor, critic = _policies(base)
    collector = Collector(
        env, policy=AgentPolicies(actor), frames_per_batch=20, total_frames=40, auto_register_policy_transforms=False
    )
    batches = [batch for batch in collector]
    collector.shutdown()
    assert len(batches) == 2
    batch = batches[0]
    assert batch["next", keys.AGENT_REWARD].shape == (2, 10, 2, 1)
    assert bool((batch[keys.AGENT_STAGE][:, 0] == int(Stage.ATTRIBUTE)).all())
    assert bool(batch["next", keys.DONE].any())  # 1 design + 8 control steps < 10
    # TorchRL's GAE (equievo's configuration) on the per-agent keys, as in TorchRL's multi-agent PPO recipe
    gae = make_advantage_module(
        AgentPolicies(critic),
        gamma=0.99,
        advantage_key=(keys.AGENTS, keys.ADVANTAGE),
        value_target_key=(keys.AGENTS, keys.VALUE_TARGET),
        value_key=(keys.AGENTS, keys.STATE_VALUE),
        reward_key=keys.AGENT_REWARD,
        done_key=keys.AGENT_DONE,
        terminated_key=keys.AGENT_TERMINATED,
    )
    with torch.no_grad():
        gae(batch)
    assert batch[(keys.AGENTS, keys.ADVANTAGE)].shape == (2, 10, 2, 1)
    assert bool(torch.isfinite(batch[(keys.AGENTS, keys.ADVANTAGE)]).all())
    env.close()


def test_benchmark_script_quick():
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[4] / "benchmarks" / "sumo_env_throughput.py"
    spec = importlib.util.spec_from_file_location("sumo_env_throughput", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    result = module.main(["--quick"])[2]
    assert result["env"] > 0 and result["raw"] > 0 and math.isfinite(result["ratio"]) and result["cpu_ratio"] > 0


def test_trim_padding_gives_the_same_rollout_bit_for_bit():
    outs = []
    for trim in (True, False):
        env = _env(2, seed=3, trim_padding=trim, max_nodes=32)
        actions = torch.rand(12, 2, 2, 32, 3, generator=torch.Generator().manual_seed(0)) * 2 - 1
        td = env.reset()
        steps = []
        for t in range(12):
            td.set(keys.AGENT_ACTION, actions[t])
            out, td = env.step_and_maybe_reset(td)
            steps.append(out)
        outs.append(torch.stack(steps))
        env.close()
    assert outs[0][keys.AGENT_NODE_SCALARS].shape[-2] == 32
    for key in (keys.AGENT_NODE_SCALARS, keys.AGENT_NODE_VECTORS, (keys.AGENTS, *keys.NODE_POSITIONS), keys.AGENT_GOAL):
        torch.testing.assert_close(outs[0]["next", *key], outs[1]["next", *key], rtol=0, atol=0)
    torch.testing.assert_close(outs[0]["next", keys.AGENT_REWARD], outs[1]["next", keys.AGENT_REWARD], rtol=0, atol=0)


def test_attribute_stage_scale_amplitudes_come_from_the_bounds():
    from equievo.envs.morphology.design_ops import AttributeBounds

    env = TransformedEnv(_env(1), SumoAttributeStage(bounds=AttributeBounds(size_scale=0.3, gear_scale=0.3)))
    td = env.reset()
    td.set(keys.AGENT_ACTION, torch.zeros(1, 2, N, 3))
    td.set(keys.AGENT_ATTRIBUTE_ACTION, torch.ones(1, 2, N, 5))
    nxt = env.step(td)["next"]
    torch.testing.assert_close(nxt[(keys.AGENTS, *keys.RADIUS)][0, :, 2], torch.full((2,), 0.08 * 1.3))
    torch.testing.assert_close(nxt[(keys.AGENTS, *keys.GEAR)][0, :, 2, 0], torch.full((2,), 150 * 1.3))
    env.close()


# ---------------------------------------------------------------------------- carried state (docs/design.md §6)
# The step count and the arena radius travel in the TensorDict, as the navigation tasks' goal does.


def _sumo_twins(**kwargs):
    envs = [AntsSumo(batch_size=[2], seed=0, max_nodes=14, num_threads=1, **kwargs) for _ in range(2)]  # 13-node ant
    tds = [env.reset() for env in envs]
    for td in tds:
        td.set(keys.AGENT_ACTION, torch.zeros(2, 2, 14, 3))
    return envs, tds


def test_sumo_state_is_declared():
    (env, _), _ = _sumo_twins()
    keys_ = set(env.state_spec.keys(True, True))
    assert {keys.AGENT_CONTROL_STEPS, keys.ARENA_RADIUS} <= keys_


def test_sumo_arena_radius_follows_the_tensordict():
    (edited_env, twin_env), (edited, twin) = _sumo_twins()
    radius = edited[keys.ARENA_RADIUS].clone()
    radius[0] = 0.3  # both agents start outside a 0.3 m ring
    edited.set(keys.ARENA_RADIUS, radius)
    out, ref = edited_env.step(edited)["next"], twin_env.step(twin)["next"]
    assert out[keys.TERMINATED][:, 0].tolist() == [True, False]
    assert out[keys.ARENA_RADIUS][0, 0].item() == pytest.approx(0.3)
    model, _, scene = edited_env.scene(0)
    assert model.geom_size[scene.arena_geom_id][0] == pytest.approx(0.3)  # the physics follows too
    assert ref[keys.TERMINATED][:, 0].tolist() == [False, False]  # negative control


def test_sumo_draw_follows_the_tensordict_step_count():
    (edited_env, twin_env), (edited, twin) = _sumo_twins(max_control_steps=50)
    steps = edited[keys.AGENT_CONTROL_STEPS].clone()
    steps[0] = 49
    edited.set(keys.AGENT_CONTROL_STEPS, steps)
    out, ref = edited_env.step(edited)["next"], twin_env.step(twin)["next"]
    assert out[keys.TRUNCATED][:, 0].tolist() == [True, False]
    assert out[keys.AGENT_CONTROL_STEPS][:, 0, 0].tolist() == [50, 1]
    assert ref[keys.TRUNCATED][:, 0].tolist() == [False, False]  # negative control
