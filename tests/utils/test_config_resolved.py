"""The Hydra groups resolve every task x method x preset to the values the pre-Hydra
``make_config`` produced (``data/resolved_configs.json``, written by that code at main's
commit 4eda595, the last before it was removed), checkpoints of the old layout still load, and the
resolved task-dependent rules (structure rules, control start) are unchanged."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from equievo.configs import METHODS, PRESETS, TASKS, config_from_dict, make_config
from equievo.configs.build import LEGACY_TASK_DEFAULTS
from equievo.configs.task import task_fields
from equievo.policy_loading import make_networks

EXPECTED = json.loads((Path(__file__).parent / "data" / "resolved_configs.json").read_text())
# a run of docs/runs still in progress (its checkpoint predates network.parity and Hydra)
_RUNS = sorted(
    (Path(__file__).resolve().parents[2] / "docs" / "runs" / "standard_equievo").glob("*/checkpoints/last.pt")
)
RUN = _RUNS[0].parents[1] if _RUNS else Path("/nonexistent")
#: Fields added after the fixture was written: (section or None, field) -> default value.
NEW_FIELDS = {
    (None, "resume"): "",
    (None, "chunk"): 0,
    ("ppo", "update_threads"): 2,
    ("ppo", "critic_thread"): None,
    ("ppo", "keep_freed_memory"): True,
    (None, "device"): "cpu",
    ("collector", "kind"): "local",
    ("collector", "workers"): 2,
    ("collector", "ray_address"): "",
    ("collector", "worker_cpus"): 1.0,
    ("logging", "wandb_group"): "",
    ("logging", "wandb_tags"): [],
    ("logging", "wandb_entity"): "",
    ("task", "friction_cone"): "pyramidal",
    ("network", "plain_network"): "mlp",
    ("selfplay", "side_samples"): "full",
    ("selfplay", "opponent_draw"): "episode",
    ("ppo", "advantage_scope"): "batch",
    ("logging", "eval_every"): 0,
    ("logging", "log_video"): False,
}
#: Fields whose stored form changed since: (section, field) -> the old value's new form.
CHANGED_FIELDS = {("logging", "backend"): lambda old: [old] if isinstance(old, str) else old}
#: Task fields added by issue 18 (Humanoid Navigation's own settings, the first-child rule) with the
#: value every other task keeps.
NEW_TASK_FIELDS = {
    "frozen_nodes": [],
    "time_base": "control",
    "ctrl_range": None,
    "joint_damping": 1.0,
    "joint_armature": 1.0,
    "freeze_first_child": None,
    "mask_structure_choices": False,
}
#: Issue 18: values changed on purpose to follow the paper's code (docs/design.md), per task.
HUMANOID_18 = {
    "initial_morphology": "gym_humanoid",
    "fixed_morphology": "gym_humanoid",
    "gear_scale": 0.15,
    "frozen_nodes": [13, 14, 16, 17],
    "time_base": "timestep",
    "ctrl_range": 0.4,
    "joint_damping": 5.0,
    "joint_armature": 0.01,
    "start": "paper_code_humanoid",
}


def _issue_18(task: str, preset: str, expected: dict) -> dict:
    """The fixture with issue 18's deliberate changes applied."""
    config = json.loads(json.dumps(expected["config"]))
    config["network"]["attribute_log_std"] = None  # now the task's, resolved by Config.attribute_log_std()
    if task == "humanoid_navigation":
        config["task"].update(HUMANOID_18)
        if preset == "paper":
            config["collector"]["iterations"] = 2000
    rules = dict(expected["structure_rules"])
    rules["freeze_first_child"] = config["task"]["initial_morphology"] == "four_leg"
    start = dict(expected["start_state"])
    if task == "humanoid_navigation":
        start = {"start_height": 1.4, "start_height_noise": 0.0, "init_noise": 0.0}
    if task == "ants_sumo":  # torsos dropped from z 1.5, as the code
        config["task"]["start"] = "paper_code_sumo"
        start = {"start_height": 1.5, "start_height_noise": 0.0, "init_noise": 0.1}
    return {"config": config, "structure_rules": rules, "start_state": start}


#: Fields the fixture has and the schema dropped since (read back without them).
REMOVED_FIELDS = {("collector", "device")}


def _without_removed(config: dict) -> dict:
    config = {k: dict(v) if isinstance(v, dict) else v for k, v in config.items()}
    for section, field in REMOVED_FIELDS:
        config[section].pop(field, None)
    for (section, field), convert in CHANGED_FIELDS.items():
        config[section][field] = convert(config[section][field])
    return {**config, "task": _own_task_fields(config["task"])}


def _own_task_fields(task: dict) -> dict:
    """An old task section without the fields its task does not take (checked at their old defaults)."""
    own = task_fields(task["name"])
    for field in set(task) - set(own):
        old = task[field]
        assert (tuple(old) if isinstance(old, list) else old) == LEGACY_TASK_DEFAULTS[field], f"task.{field}"
    return {field: value for field, value in task.items() if field in own}


def test_the_fixture_covers_every_combination():
    assert set(EXPECTED) == {f"{t}/{m}/{p}" for t in TASKS for m in METHODS for p in PRESETS}


@pytest.mark.parametrize("combination", sorted(EXPECTED))
def test_resolved_config_equals_the_old_one(combination):
    task, method, preset = combination.split("/")
    cfg = make_config([f"task={task}", f"method={method}", f"preset={preset}"])
    expected = EXPECTED[combination]
    changed = _issue_18(task, preset, expected)
    data = cfg.to_dict()
    for (section, field), default in NEW_FIELDS.items():
        assert (data[section] if section else data).pop(field) == default, f"{section}.{field}"
    for field, default in NEW_TASK_FIELDS.items():
        old = changed["config"]["task"].pop(field, default)
        if field in data["task"]:
            assert data["task"].pop(field) == old, f"task.{field}"
    assert data == _without_removed(changed["config"])
    assert cfg.task.structure_rules() == changed["structure_rules"]
    assert cfg.task.start_state() == changed["start_state"]
    assert cfg.run_name == expected["run_name"]
    iterations = changed["config"]["collector"]["iterations"] / expected["config"]["collector"]["iterations"]
    assert (cfg.collector.frames_per_env, cfg.collector.total_frames) == (
        expected["frames_per_env"],
        expected["total_frames"] * iterations,
    )
    assert (cfg.method.actor_frame, cfg.method.critic_frame) == (expected["actor_frame"], expected["critic_frame"])
    assert [vars(m) for m in cfg.selfplay.side_methods(cfg.method)] == expected["side_methods"]
    old = config_from_dict(expected["config"])  # an old-layout dict reads back (an old run keeps its values)
    if task == "ant_navigation":  # old humanoid and sumo runs keep the task they ran with
        assert old.network.attribute_log_std == -2.3  # an old run keeps its sigma 0.1 (issue 18: sumo's is now 0.2)
        old.network.attribute_log_std = None
        assert old.task.freeze_first_child is False  # an old run keeps the design space it ran with
        old.task.freeze_first_child = None
        assert old.task.mask_structure_choices is True  # ... and its masked structure choices
        old.task.mask_structure_choices = False
        assert old.network.plain_network == "gnn"  # ... and its plain GNN
        old.network.plain_network = "mlp"
        old.selfplay.side_samples, old.selfplay.opponent_draw = "full", "episode"
        old.ppo.advantage_scope = "batch"
        assert old == cfg


def test_a_checkpoint_of_the_running_experiments_loads():
    """docs/runs' EquiEvo checkpoint (old dict layout) loads into the new Config, read-only."""
    from equievo.utils.checkpoint import load_checkpoint

    path = RUN / "checkpoints" / "last.pt"
    if not path.exists():
        pytest.skip("docs/runs checkpoint not in this checkout")
    checkpoint = load_checkpoint(path)
    assert "resume" not in checkpoint["config"]
    cfg = config_from_dict(checkpoint["config"])
    assert (cfg.preset, cfg.task.name, cfg.method.name, cfg.run_name) == (
        "standard",
        "ant_navigation",
        "equievo",
        RUN.name,
    )
    assert cfg.collector.iterations == 45 and cfg.logging.output_dir == "outputs/standard_equievo"
    data = cfg.to_dict()
    assert data["network"].pop("plain_network") == "gnn"  # written before the plain MLP: what it ran with
    assert data["selfplay"].pop("side_samples") == "half"  # ... and before whole batches per sumo side
    assert data["selfplay"].pop("opponent_draw") == "iteration"  # ... and one opponent per iteration
    assert data["ppo"].pop("advantage_scope") == "minibatch"  # ... and advantages standardised per minibatch
    for section, field in NEW_FIELDS:  # written before these fields: the defaults
        (data[section] if section else data).pop(field, None)
    assert data["network"].pop("parity") == "paper"  # written before network.parity: what it ran with
    assert data["task"].pop("freeze_first_child") is False  # written before the first-child rule: it ran without
    assert data["task"].pop("mask_structure_choices") is True  # ... and with masked structure choices
    for field, default in NEW_TASK_FIELDS.items():
        if field in data["task"]:
            assert data["task"].pop(field) == default, f"task.{field}"
    assert data == _without_removed(checkpoint["config"])


def test_resuming_a_checkpoint_of_the_running_experiments_takes_field_overrides():
    from equievo.configs import ConfigError, resume_config
    from equievo.utils.checkpoint import load_checkpoint

    path = RUN / "checkpoints" / "last.pt"
    if not path.exists():
        pytest.skip("docs/runs checkpoint not in this checkout")
    saved = load_checkpoint(path)["config"]
    cfg = resume_config(saved, ["collector.iterations=60", "logging.progress_bar=true"], str(path))
    assert (cfg.collector.iterations, cfg.logging.progress_bar, cfg.resume) == (60, True, str(path))
    assert cfg.ppo == config_from_dict(saved).ppo and cfg.run_name == RUN.name
    with pytest.raises(ConfigError, match="collector.iterations: expected a number >= 1"):
        resume_config(saved, ["collector.iterations=0"])


def test_a_checkpoint_of_the_running_experiments_loads_into_its_networks():
    """The weights of a pre-parity checkpoint fit the networks its config builds (parity=paper)."""
    import sys

    examples = str(Path(__file__).resolve().parents[2] / "examples")
    if examples not in sys.path:
        sys.path.insert(0, examples)
    import utils_train

    from equievo.utils.checkpoint import load_checkpoint

    path = RUN / "checkpoints" / "last.pt"
    if not path.exists():
        pytest.skip("docs/runs checkpoint not in this checkout")
    checkpoint = load_checkpoint(path)
    cfg = config_from_dict(checkpoint["config"])
    assert cfg.network.parity == "paper"
    env = utils_train.make_env(cfg, 2, 0)
    actor, critic = make_networks(cfg, env)
    actor.load_state_dict(checkpoint["actor"])
    critic.load_state_dict(checkpoint["critic"])
    # negative control: the default (physical) networks read fewer frame inputs and refuse them
    cfg.network.parity = "physical"
    physical_actor, _ = make_networks(cfg, env)
    with pytest.raises(RuntimeError, match="size mismatch"):
        physical_actor.load_state_dict(checkpoint["actor"])
    env.close()
