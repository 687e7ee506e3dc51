"""The Hydra groups resolve every task x method x preset to the values the pre-Hydra
``make_config`` produced (``data/resolved_configs.json``, written by that code at main's
commit 4eda595, the last before it was removed), checkpoints of the old layout still load, and the
resolved task-dependent rules (structure rules, control start) are unchanged."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from equievo.configs import METHODS, PRESETS, TASKS, config_from_dict, make_config

EXPECTED = json.loads((Path(__file__).parent / "data" / "resolved_configs.json").read_text())
# a run of docs/runs still in progress (its checkpoint predates network.parity and Hydra)
_RUNS = sorted((Path(__file__).resolve().parents[2] / "docs" / "runs" / "standard_equievo").glob("*/checkpoints/last.pt"))
RUN = _RUNS[0].parents[1] if _RUNS else Path("/nonexistent")
#: Fields added after the fixture was written: (section or None, field) -> default value.
NEW_FIELDS = {(None, "resume"): "", (None, "chunk"): 0, ("ppo", "update_threads"): 2, (None, "device"): "cpu",
              ("collector", "kind"): "local", ("collector", "workers"): 2, ("collector", "ray_address"): "",
              ("collector", "worker_cpus"): 1.0, ("logging", "wandb_group"): "", ("logging", "wandb_tags"): [],
              ("logging", "wandb_entity"): "", ("logging", "eval_every"): 0, ("logging", "log_video"): False}
#: Fields whose stored form changed since: (section, field) -> the old value's new form.
CHANGED_FIELDS = {("logging", "backend"): lambda old: [old] if isinstance(old, str) else old}
#: Fields the fixture has and the schema dropped since (read back without them).
REMOVED_FIELDS = {("collector", "device")}


def _without_removed(config: dict) -> dict:
    config = {k: dict(v) if isinstance(v, dict) else v for k, v in config.items()}
    for section, field in REMOVED_FIELDS:
        config[section].pop(field, None)
    for (section, field), convert in CHANGED_FIELDS.items():
        config[section][field] = convert(config[section][field])
    return config


def test_the_fixture_covers_every_combination():
    assert set(EXPECTED) == {f"{t}/{m}/{p}" for t in TASKS for m in METHODS for p in PRESETS}


@pytest.mark.parametrize("combination", sorted(EXPECTED))
def test_resolved_config_equals_the_old_one(combination):
    task, method, preset = combination.split("/")
    cfg = make_config([f"task={task}", f"method={method}", f"preset={preset}"])
    expected = EXPECTED[combination]
    data = cfg.to_dict()
    for (section, field), default in NEW_FIELDS.items():
        assert (data[section] if section else data).pop(field) == default, f"{section}.{field}"
    assert data == _without_removed(expected["config"])
    assert cfg.task.structure_rules() == expected["structure_rules"]
    assert cfg.task.start_state() == expected["start_state"]
    assert cfg.run_name == expected["run_name"]
    assert (cfg.collector.frames_per_env, cfg.collector.total_frames) == (expected["frames_per_env"], expected["total_frames"])
    assert (cfg.method.actor_frame, cfg.method.critic_frame) == (expected["actor_frame"], expected["critic_frame"])
    assert [vars(m) for m in cfg.selfplay.side_methods(cfg.method)] == expected["side_methods"]
    assert config_from_dict(expected["config"]) == cfg  # an old-layout dict reads back to the same object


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
        "standard", "ant_navigation", "equievo", RUN.name)
    assert cfg.collector.iterations == 45 and cfg.logging.output_dir == "outputs/standard_equievo"
    data = cfg.to_dict()
    for section, field in NEW_FIELDS:  # written before these fields: the defaults
        (data[section] if section else data).pop(field)
    assert data["network"].pop("parity") == "paper"  # written before network.parity: what it ran with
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
    actor, critic = utils_train.make_networks(cfg, env)
    actor.load_state_dict(checkpoint["actor"])
    critic.load_state_dict(checkpoint["critic"])
    # negative control: the default (physical) networks read fewer frame inputs and refuse them
    cfg.network.parity = "physical"
    physical_actor, _ = utils_train.make_networks(cfg, env)
    with pytest.raises(RuntimeError, match="size mismatch"):
        physical_actor.load_state_dict(checkpoint["actor"])
    env.close()
