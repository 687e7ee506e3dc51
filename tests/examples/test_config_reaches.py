"""Every task, PPO and collector config field reaches what it configures.

For each field a non-default value is set on the tiny preset and the object that
``examples/train.py`` builds from the config is read back; the field's own getter must
see the new value (and, as the negative control, must not see it with the default).
A field added to the config without an entry here fails ``test_every_field_is_covered``.
"""

from __future__ import annotations

import dataclasses

import pytest
import torch
import train  # noqa: E402  (examples/, see conftest.py)
import train_sumo  # noqa: E402
import utils_train  # noqa: E402

from equievo.configs import TASK_CONFIGS, CollectorConfig, ConfigError, PPOConfig, SelfPlayConfig, make_config
from equievo.envs import AttributeStage, StructureStage
from equievo.envs.stages.sumo_attribute import SumoAttributeStage
from equievo.policy_loading import make_networks

BASE = ["preset=tiny", "collector.num_threads=1"]


def _stage(env, cls):
    found = [t for t in env.transform if isinstance(t, cls)]
    return found[0] if found else None


def _env(overrides):
    cfg = make_config(BASE + overrides)
    return utils_train.make_env(cfg, cfg.collector.num_envs, 0)


def _base(env):
    return env.base_env


# field: (override text, getter of the built env, expected value read back)
TASK = {
    "max_nodes": ("12", lambda e: _base(e).max_nodes, 12),
    "max_control_steps": ("7", lambda e: _base(e).max_control_steps, 7),
    "timestep": ("0.004", lambda e: _base(e).scene_options.timestep, 0.004),
    "frame_skip": ("3", lambda e: _base(e).frame_skip, 3),
    "friction_cone": ("elliptic", lambda e: _base(e).scene_options.friction_cone, "elliptic"),
    "structure_steps": ("2", lambda e: _stage(e, StructureStage).n_steps, 2),
    "attribute_steps": ("2", lambda e: _stage(e, AttributeStage).n_steps, 2),
    "max_depth": ("3", lambda e: _stage(e, StructureStage).limits.max_depth, 3),
    "max_children": ("1", lambda e: _stage(e, StructureStage).limits.max_children, 1),
    "root_max_children": ("3", lambda e: _stage(e, StructureStage).limits.root_max_children, 3),
    "min_remove_depth": ("3", lambda e: _stage(e, StructureStage).limits.min_remove_depth, 3),
    "hip_hinges": ("yaw_pitch", lambda e: _stage(e, StructureStage).hip.hinges, "yaw_pitch"),
    "freeze_first_child": ("false", lambda e: _stage(e, StructureStage).limits.freeze_first_child, False),
    "mask_structure_choices": ("true", lambda e: _stage(e, StructureStage).masked, True),
    "bone_plane": ("xyz", lambda e: _stage(e, AttributeStage).bounds.bone_plane, "xyz"),
    "bone_bound": ("[-0.5,0.5]", lambda e: _stage(e, AttributeStage).bounds.bone, (-0.5, 0.5)),
    "radius_bounds": ("[0.02,0.2]", lambda e: _stage(e, AttributeStage).bounds.radius, (0.02, 0.2)),
    "gear_bounds": ("[10,300]", lambda e: _stage(e, AttributeStage).bounds.gear, (10.0, 300.0)),
    "attribute_mode": ("competevo", lambda e: _stage(e, AttributeStage).mode, "competevo"),
    "size_scale": ("0.2", lambda e: _stage(e, AttributeStage).bounds.size_scale, 0.2),
    "gear_scale": ("0.1", lambda e: _stage(e, AttributeStage).bounds.gear_scale, 0.1),
    "initial_morphology": ("atomic", lambda e: int(_base(e)._initial_td["node_mask"][0].sum()), 1),
    "goal_distance": ("[1,2]", lambda e: _base(e).goal_distance, (1.0, 2.0)),
    "goal_radius": ("0.3", lambda e: _base(e).goal_radius, 0.3),
    "success_reward": ("10", lambda e: _base(e).weights["success"], 10.0),
    "distance_weight": ("2", lambda e: _base(e).weights["distance"], 2.0),
    "ctrl_cost_weight": ("0.5", lambda e: _base(e).weights["control"], 0.5),
    "survive_reward": ("3", lambda e: _base(e).weights["survive"], 3.0),
    "forward_reward_weight": ("5", lambda e: _base(e).weights["forward"], 5.0),
    "healthy_z": ("[0.2,0.9]", lambda e: _base(e).healthy_z, (0.2, 0.9)),
    # the start fields: read from 4096 start states the built env draws (mean root height,
    # half the height range, largest hinge noise); tests/envs/tasks/test_control_start.py checks
    # that a reset puts such draws into MjData
    "start": ("transform2act", lambda e: round(float(_base(e)._sample_start(4096)["z"].mean()), 2), 0.4),
    "start_height": ("0.6", lambda e: round(float(_base(e)._sample_start(4096)["z"].mean()), 2), 0.6),
    "start_height_noise": (
        "0.05",
        lambda e: (lambda z: round(float(z.max() - z.min()) / 2, 2))(_base(e)._sample_start(4096)["z"]),
        0.05,
    ),
    "init_noise": ("0.2", lambda e: round(float(_base(e)._sample_start(4096)["qpos"].abs().max()), 2), 0.2),
}
# Humanoid Navigation's own fields (the contact term), read from a humanoid env.
HUMANOID_TASK = {
    "contact_cost_weight": ("1e-6", lambda e: _base(e).weights["contact"], 1e-6),
    "contact_cost_max": ("5", lambda e: _base(e).contact_cost_max, 5.0),
    "ctrl_range": ("0.7", lambda e: float(_base(e)._physics.models[0].actuator_ctrlrange[0, 1]), 0.7),
    "joint_damping": ("2", lambda e: float(_base(e)._physics.models[0].dof_damping[-1]), 2.0),
    "joint_armature": ("0.5", lambda e: float(_base(e)._physics.models[0].dof_armature[-1]), 0.5),
    "frozen_nodes": ("[1,2]", lambda e: float(len(_stage(e, AttributeStage).bounds.frozen_nodes)), 2.0),
    # 1 for the physics timestep, 5 for the control step (the rate's divisor over the timestep)
    "time_base": ("control", lambda e: float(_base(e).time_base == "control") * 4 + 1, 5.0),
}
PLAIN_TASK = {"fixed_morphology": ("four_leg", lambda e: int(_base(e)._initial_td["node_mask"][0].sum()), 5)}
# Ants Sumo's own fields, and the shared ones its env reads differently, from examples/train_sumo.py's env.
SUMO_TASK = {
    "arena_radius": ("[2,3]", lambda e: _base(e).arena_radius, (2.0, 3.0)),
    "win_reward": ("5", lambda e: _base(e).weights.win_reward, 5.0),
    "lose_penalty": ("6", lambda e: _base(e).weights.lose_penalty, 6.0),
    "draw_penalty": ("7", lambda e: _base(e).weights.draw_penalty, 7.0),
    "push_weight": ("8", lambda e: _base(e).weights.push_weight, 8.0),
    "move_weight": ("9", lambda e: _base(e).weights.move_weight, 9.0),
    "ctrl_cost_weight": ("0.5", lambda e: _base(e).weights.ctrl_cost_weight, 0.5),
    "survive_reward": ("3", lambda e: _base(e).weights.survive_reward, 3.0),
    "init_noise": ("0.2", lambda e: _base(e).init_noise, 0.2),
    "max_control_steps": ("7", lambda e: _base(e).max_control_steps, 7),
    "friction_cone": ("elliptic", lambda e: _base(e).friction_cone, "elliptic"),
    "size_scale": ("0.2", lambda e: _stage(e, SumoAttributeStage).bounds.size_scale, 0.2),
    "gear_scale": ("0.1", lambda e: _stage(e, SumoAttributeStage).bounds.gear_scale, 0.1),
}
SUMO_ANNEAL = {"dense_anneal_iterations"}  # acts in the loop: tested below
UNTESTABLE = {"name"}  # the task registry itself: tested in tests/utils


def _sumo_env(overrides):
    cfg = make_config(BASE + ["task=ants_sumo"] + overrides)
    return utils_train.make_env(cfg, cfg.collector.num_envs, 0, evolve=True)


@pytest.mark.parametrize("field", sorted(SUMO_TASK))
def test_sumo_task_field_reaches_the_env(field):
    text, get, expected = SUMO_TASK[field]
    default, changed = get(_sumo_env([])), get(_sumo_env([f"task.{field}={text}"]))
    assert default != pytest.approx(expected)
    assert changed == pytest.approx(expected)


def test_dense_anneal_iterations_reach_the_dense_weight():
    default = make_config(BASE + ["task=ants_sumo"])
    changed = make_config(BASE + ["task=ants_sumo", "task.dense_anneal_iterations=100"])
    off = make_config(BASE + ["task=ants_sumo", "task.dense_anneal_iterations=0"])
    assert train_sumo.dense_weight(default, 51) == pytest.approx(0.95)
    assert train_sumo.dense_weight(changed, 51) == pytest.approx(0.5)
    assert train_sumo.dense_weight(changed, 1) == 1.0 and train_sumo.dense_weight(changed, 500) == 0.0
    assert train_sumo.dense_weight(off, 51) is None


SELFPLAY = {
    "opponent_method": ("plain", lambda cfg: cfg.selfplay.side_methods(cfg.method)[1].evolve, False),
    "delta": ("0.75", lambda cfg: train_sumo.make_pool(cfg).delta, 0.75),
    "side_samples": ("half", lambda cfg: train_sumo.collection(cfg).collector.num_envs, 2),  # full: 4 (tiny: 2)
}
# selfplay.opponent_draw acts in the loop: tests/test_selfplay.py and test_opponent_draw_reaches_the_policy


@pytest.mark.parametrize("field", sorted(SELFPLAY))
def test_selfplay_field_reaches_what_it_configures(field):
    text, get, expected = SELFPLAY[field]
    sumo = BASE + ["task=ants_sumo"]
    assert get(make_config(sumo)) != expected
    assert get(make_config(sumo + [f"selfplay.{field}={text}"])) == expected


def test_every_field_is_covered():
    task = {f.name for cls in TASK_CONFIGS.values() for f in dataclasses.fields(cls)}
    assert task == set(TASK) | set(PLAIN_TASK) | set(HUMANOID_TASK) | set(SUMO_TASK) | SUMO_ANNEAL | UNTESTABLE
    assert {f.name for f in dataclasses.fields(SelfPlayConfig)} == set(SELFPLAY) | {"opponent_draw"}
    assert {f.name for f in dataclasses.fields(PPOConfig)} == set(PPO) | set(UPDATE) | THREADS | ADVANTAGE | ALLOCATOR
    assert {f.name for f in dataclasses.fields(CollectorConfig)} == set(COLLECTOR)


@pytest.mark.parametrize("field", sorted(TASK))
def test_task_field_reaches_the_env(field):
    text, get, expected = TASK[field]
    default = get(_env([]))
    assert default != expected, "pick a non-default value"
    changed = get(_env([f"task.{field}={text}"]))
    assert changed == (pytest.approx(expected) if isinstance(expected, float) else expected)


@pytest.mark.parametrize("field", sorted(PLAIN_TASK))
def test_plain_task_field_reaches_the_env(field):
    text, get, expected = PLAIN_TASK[field]
    assert get(_env(["method=plain"])) != expected
    assert get(_env(["method=plain", f"task.{field}={text}"])) == expected


@pytest.mark.parametrize("field", sorted(HUMANOID_TASK))
def test_humanoid_task_field_reaches_the_env(field):
    text, get, expected = HUMANOID_TASK[field]
    task = ["task=humanoid_navigation", "task.max_nodes=18"]
    assert get(_env(task)) != pytest.approx(expected)
    assert get(_env(task + [f"task.{field}={text}"])) == pytest.approx(expected)


def test_contact_term_refused_where_the_task_has_none():
    with pytest.raises(ConfigError, match="task.contact_cost_weight"):
        make_config(BASE + ["task.contact_cost_weight=1e-6"])
    with pytest.raises(ConfigError, match="task.structure_steps"):
        make_config(BASE + ["task=humanoid_navigation", "task.structure_steps=2"])
    for field in ("ctrl_range=0.4", "time_base=timestep", "joint_damping=5", "frozen_nodes=[1]"):
        with pytest.raises(ConfigError, match="task." + field.split("=")[0]):
            make_config(BASE + ["task." + field])


def _objective(overrides):
    cfg = make_config(BASE + overrides)
    env = utils_train.make_env(cfg, cfg.collector.num_envs, 0)
    actor, critic = make_networks(cfg, env)
    return utils_train.make_objective(cfg, actor, critic)


PPO = {
    "lr_policy": ("1e-3", lambda o: o[2][0].param_groups[0]["lr"], 1e-3),
    "lr_value": ("1e-2", lambda o: o[2][1].param_groups[0]["lr"], 1e-2),
    "clip_epsilon": ("0.3", lambda o: o[0].clip_epsilon, 0.3),
    "gamma": ("0.9", lambda o: float(o[1].gamma), 0.9),
    "lmbda": ("0.8", lambda o: float(o[1].lmbda), 0.8),
    "entropy_coef": ("0.01", lambda o: float(o[0].entropy_coef.max()), 0.01),
    "critic_coef": ("0.7", lambda o: o[0].critic_coef, 0.7),
    "loss_critic_type": ("smooth_l1", lambda o: o[0].loss_critic_type, "smooth_l1"),
    "clip_value": ("0.5", lambda o: o[0].clip_value, 0.5),
}


@pytest.mark.parametrize("field", sorted(PPO))
def test_ppo_field_reaches_the_loss(field):
    text, get, expected = PPO[field]
    assert get(_objective([])) != pytest.approx(expected)
    assert get(_objective([f"ppo.{field}={text}"])) == pytest.approx(expected)


# epochs, minibatch_size and max_grad_norm act in the update loop: count its calls
UPDATE = {"epochs": "3", "minibatch_size": "16", "max_grad_norm": "7.5", "critic_thread": "false"}


def _update_calls(monkeypatch, overrides):
    cfg = make_config(BASE + ["ppo.advantage_scope=minibatch"] + overrides)  # a bare tensor: no advantage to scale
    calls = []

    def record(loss, batch, optimizers, max_grad_norm, critic_thread=False):
        calls.append((batch.numel(), max_grad_norm, critic_thread))
        return {}, True

    monkeypatch.setattr(utils_train, "ppo_update", record)
    flat = torch.zeros(cfg.collector.frames_per_batch)
    utils_train.optimise(cfg, None, None, flat)
    return calls


@pytest.mark.parametrize("field", sorted(UPDATE))
def test_update_field_reaches_the_loop(monkeypatch, field):
    default = _update_calls(monkeypatch, [])
    changed = _update_calls(monkeypatch, [f"ppo.{field}={UPDATE[field]}"])
    if field == "epochs":
        assert len(changed) == 3 * len(default)
    elif field == "minibatch_size":
        assert max(n for n, _, _ in changed) == 16 and max(n for n, _, _ in default) == 32
    elif field == "critic_thread":  # the default (null) resolves to on for equievo's graph critic
        assert {c for _, _, c in changed} == {False} and {c for _, _, c in default} == {True}
    else:
        assert {g for _, g, _ in changed} == {7.5} and {g for _, g, _ in default} == {40.0}


def _collector_objects(overrides):
    cfg = make_config(BASE + overrides)
    env = utils_train.make_env(cfg, cfg.collector.num_envs, 0)
    actor, _ = make_networks(cfg, env)
    collector = utils_train.make_collector(cfg, env, actor, cfg.collector.iterations)
    return cfg, env, collector


# update_threads acts around GAE and the epochs of the training loop: read it there
THREADS = {"update_threads"}
ALLOCATOR = {"keep_freed_memory"}  # test_keep_freed_memory_reaches_the_allocator
ADVANTAGE = {"normalize_advantage", "advantage_scope"}  # test_advantage_standardisation_scope


def test_advantage_standardisation_scope(monkeypatch):
    """ppo.advantage_scope=batch (the code): standardised once over the batch, before the epochs, and not
    again per minibatch; minibatch: TorchRL's per-minibatch standardisation; normalize_advantage=false: none."""
    from tensordict import TensorDict

    from equievo import keys

    def seen(overrides):
        cfg = make_config(BASE + overrides)
        loss = _objective(overrides)[0]
        got = []
        monkeypatch.setattr(
            utils_train,
            "ppo_update",
            lambda loss, batch, o, g, critic_thread=False: (got.append(batch.get(keys.ADVANTAGE)), ({}, True))[1],
        )
        adv = torch.arange(cfg.collector.frames_per_batch, dtype=torch.float32)[:, None] * 3.0 + 7.0
        flat = TensorDict({keys.ADVANTAGE: adv}, batch_size=[adv.shape[0]])
        train.optimise(cfg, None, None, flat)
        assert torch.equal(flat.get(keys.ADVANTAGE), adv)  # the caller's batch is not changed
        return loss.normalize_advantage, torch.cat(got)

    in_loss, batch = seen([])
    assert in_loss is False and abs(float(batch.mean())) < 1e-5 and abs(float(batch.std()) - 1.0) < 1e-5
    in_loss, raw = seen(["ppo.advantage_scope=minibatch"])
    assert in_loss is True and float(raw.mean()) > 7.0
    in_loss, raw = seen(["ppo.normalize_advantage=false"])
    assert in_loss is False and float(raw.mean()) > 7.0


@pytest.mark.parametrize(
    ("overrides", "expected"),
    [
        ([], True),
        (["method=plain"], False),  # the flat MLP: its small step is slower on two threads
        (["method=plain", "network.plain_network=gnn"], True),
        (["method=evo"], True),
        (["ppo.update_threads=1"], False),
        (["method=plain", "ppo.critic_thread=true"], True),
        (["ppo.critic_thread=false"], False),
    ],
)
def test_critic_thread_default_is_on_for_graph_critics_on_two_threads(overrides, expected):
    assert utils_train.use_critic_thread(make_config(BASE + overrides)) is expected


def test_keep_freed_memory_reaches_the_allocator(monkeypatch):
    calls = []
    monkeypatch.setattr(utils_train, "keep_freed_memory", lambda: calls.append(True) or True)
    before = torch.get_num_threads()
    try:
        utils_train.configure_torch(make_config(BASE + ["ppo.keep_freed_memory=false"]))
        assert calls == []
        utils_train.configure_torch(make_config(BASE))  # on by default
        assert calls == [True]
    finally:
        torch.set_num_threads(before)


@pytest.mark.parametrize("script", [train, train_sumo])
def test_update_threads_reach_gae_and_the_epochs(monkeypatch, tmp_path, script):
    seen = {"update": set()}
    original_optimise = script.optimise

    def optimise(*args):
        seen["update"].add(torch.get_num_threads())
        return original_optimise(*args)

    monkeypatch.setattr(script, "optimise", optimise)
    task = ["task=ants_sumo", "task.max_control_steps=8"] if script is train_sumo else []
    before = torch.get_num_threads()
    try:
        script.main(
            BASE
            + task
            + [
                "ppo.update_threads=2",
                "collector.torch_threads=1",
                "collector.iterations=1",
                "logging.eval_episodes=1",
                f"logging.output_dir={tmp_path}",
            ]
        )
        after = torch.get_num_threads()
    finally:
        torch.set_num_threads(before)
    assert seen["update"] == {2}, "the PPO epochs did not run on ppo.update_threads"
    assert after == 1, "collection threads (collector.torch_threads) not restored after the update"


COLLECTOR = {
    "num_envs": ("4", lambda cfg, env, col: env.batch_size[0], 4),
    "frames_per_batch": ("96", lambda cfg, env, col: col.requested_frames_per_batch, 96),
    "iterations": ("5", lambda cfg, env, col: col.total_frames, 5 * 64),
    "num_threads": ("2", lambda cfg, env, col: env.base_env._physics.num_threads, 2),
    "torch_threads": ("2", None, 2),
}
# the Ray fields: read from the RayTaskCollector's arguments (spied: no Ray started here);
# tests/test_ray_collector.py runs them on a local Ray cluster
RAY_FIELDS = {
    "kind": ("ray", lambda seen: seen["class"], "RayTaskCollector"),
    "workers": ("1", lambda seen: len(seen["args"][0]), 1),
    "ray_address": ("auto", lambda seen: seen["kwargs"]["ray_init_config"]["address"], "auto"),
    "worker_cpus": ("0.5", lambda seen: seen["kwargs"]["remote_configs"]["num_cpus"], 0.5),
}
COLLECTOR.update({name: (text, None, expected) for name, (text, _, expected) in RAY_FIELDS.items()})


def _ray_collector_arguments(monkeypatch, overrides):
    from equievo import collectors

    seen = {}

    def spy(*args, **kwargs):
        seen.update(args=args, kwargs=kwargs, **{"class": "RayTaskCollector"})

    monkeypatch.setattr(collectors, "RayTaskCollector", spy)
    monkeypatch.setattr(collectors, "Collector", lambda *args, **kwargs: seen.update({"class": "Collector"}))
    monkeypatch.setitem(__import__("sys").modules, "ray", __import__("types").ModuleType("ray"))
    cfg = make_config(BASE + ["collector.kind=ray", "collector.workers=2"] + overrides)
    utils_train.make_collector(cfg, None, torch.nn.Linear(1, 1), 1)
    return seen


@pytest.mark.parametrize("field", sorted(RAY_FIELDS))
def test_ray_field_reaches_the_ray_collector(monkeypatch, field):
    text, get, expected = RAY_FIELDS[field]
    if field == "kind":
        seen = _ray_collector_arguments(monkeypatch, ["collector.kind=local"])
        assert seen["class"] == "Collector"
    else:
        assert get(_ray_collector_arguments(monkeypatch, [])) != expected
    assert get(_ray_collector_arguments(monkeypatch, [f"collector.{field}={text}"])) == expected


@pytest.mark.parametrize("field", sorted(COLLECTOR))
def test_collector_field_reaches_what_it_configures(field):
    text, get, expected = COLLECTOR[field]
    if field == "torch_threads":
        before = torch.get_num_threads()
        try:
            utils_train.configure_torch(make_config(BASE + [f"collector.torch_threads={text}"]))
            assert torch.get_num_threads() == expected
            utils_train.configure_torch(make_config(BASE))
            assert torch.get_num_threads() == 1
        finally:
            torch.set_num_threads(before)
        return
    if field in RAY_FIELDS:
        return  # test_ray_field_reaches_the_ray_collector
    assert get(*_collector_objects([])) != expected
    assert get(*_collector_objects([f"collector.{field}={text}"])) == expected


def test_attribute_log_std_reaches_the_actor():
    cfg = make_config(BASE + ["network.attribute_log_std=-1.5", "network.control_log_std=0.3"])
    env = utils_train.make_env(cfg, cfg.collector.num_envs, 0)
    actor, _ = make_networks(cfg, env)
    torch.testing.assert_close(actor.attribute_log_std.detach(), torch.full_like(actor.attribute_log_std, -1.5))
    torch.testing.assert_close(actor.control_log_std.detach(), torch.full_like(actor.control_log_std, 0.3))
    default, _ = make_networks(make_config(BASE), env)
    torch.testing.assert_close(default.attribute_log_std.detach(), torch.full_like(default.attribute_log_std, -2.3))


@pytest.mark.parametrize("task", ["humanoid_navigation", "ants_sumo"])
def test_design_sigma_of_humanoid_and_sumo_is_the_codes(task):
    """The code's DevPolicy: N(mean, exp(scale_log_std = 0) / 5), sigma 0.2 (Ant keeps -2.3)."""
    import math

    cfg = make_config(BASE + [f"task={task}", "task.max_nodes=18"])
    if task == "ants_sumo":
        env = _sumo_env(["task.max_nodes=18"])
        actor, _ = train_sumo.make_side_networks(cfg, cfg.method, env)
    else:
        actor, _ = train.make_networks(cfg, train.make_env(cfg, cfg.collector.num_envs, 0))
    torch.testing.assert_close(
        actor.attribute_log_std.detach(), torch.full_like(actor.attribute_log_std, math.log(0.2))
    )


@pytest.mark.parametrize("role", [0, 1])
def test_lrf_fields_reach_both_frame_networks(role):
    """network.vector_channels / scalar_channels (their length: the layer count) build the LRFs."""

    def lrf(overrides):
        cfg = make_config(BASE + ["method=equievo"] + overrides)
        env = utils_train.make_env(cfg, cfg.collector.num_envs, 0)
        gnn = make_networks(cfg, env)[role].frame.gnn
        return len(gnn.layers), gnn.layers[0].vector_channels, gnn.layers[0].scalar_channels

    assert lrf([]) != (3, 5, 9)
    assert lrf(["network.vector_channels=[5,5,5]", "network.scalar_channels=[9,9,9]"]) == (3, 5, 9)
    with pytest.raises(ValueError, match="channels"):
        lrf(["network.vector_channels=[5,6,7]", "network.scalar_channels=[9,9,9]"])


# field: (override text, getter of the built (actor, critic), expected value read back)
NETWORK = {
    "structure_hidden": ("[6,7,8]", lambda a, c: len(a.structure_gnn.layers), 3),
    "attribute_hidden": ("[6,7,5,4]", lambda a, c: len(a.attribute_gnn.layers), 4),
    "control_hidden": ("[6,7,9]", lambda a, c: a.control_gnn.out_features, 9),
    "value_hidden": ("[6,11]", lambda a, c: c.gnn.out_features, 11),
    "value_mlp": ("[13]", lambda a, c: c.mlp[0].out_features, 13),
    "control_log_std": ("0.7", lambda a, c: float(a.control_log_std.detach()[0]), 0.7),
}
COVERED_ELSEWHERE_PARITY = {"parity"}  # test_parity_reaches_both_networks
COVERED_ELSEWHERE = {"attribute_log_std", "vector_channels", "scalar_channels"}  # tests above
COVERED_ELSEWHERE |= {"plain_network"}  # tests/examples/test_plain_network.py


def test_every_network_field_is_covered():
    from equievo.configs import NetworkConfig

    assert {f.name for f in dataclasses.fields(NetworkConfig)} == set(
        NETWORK
    ) | COVERED_ELSEWHERE | COVERED_ELSEWHERE_PARITY


@pytest.mark.parametrize("method", [["method=equievo"], ["method=evo", "method.frame=goal"]])
def test_parity_reaches_both_networks(method):
    """network.parity: 'physical' (default) gives the actor, the critic and their frames the
    observation's pseudo channels; 'paper' gives none."""

    def pseudo(overrides):
        cfg = make_config(BASE + method + overrides)
        env = utils_train.make_env(cfg, cfg.collector.num_envs, 0)
        actor, critic = make_networks(cfg, env)
        return [m.pseudo is not None for m in (actor, actor.frame, critic, critic.frame)]

    assert pseudo([]) == [True, True, True, True]
    assert pseudo(["network.parity=paper"]) == [False, False, False, False]
    with pytest.raises(ConfigError, match="parity"):
        pseudo(["network.parity=formal"])


@pytest.mark.parametrize("field", sorted(NETWORK))
def test_network_field_reaches_the_modules(field):
    text, get, expected = NETWORK[field]

    def built(overrides):
        cfg = make_config(BASE + overrides)
        env = utils_train.make_env(cfg, cfg.collector.num_envs, 0)
        return get(*make_networks(cfg, env))

    assert built([]) != pytest.approx(expected)
    assert built([f"network.{field}={text}"]) == pytest.approx(expected)


@pytest.mark.parametrize("draw, per_episode", [("episode", True), ("iteration", False)])
def test_opponent_draw_reaches_the_policy(monkeypatch, tmp_path, draw, per_episode):
    seen = []

    class Stop(Exception):
        pass

    def policy(*args, pool=None):
        seen.append(pool is not None)
        raise Stop

    monkeypatch.setattr(train_sumo, "SelfPlayPolicy", policy)
    with pytest.raises(Stop):
        train_sumo.main(BASE + ["task=ants_sumo", f"selfplay.opponent_draw={draw}", f"logging.output_dir={tmp_path}"])
    assert seen == [per_episode]
