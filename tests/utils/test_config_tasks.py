"""Per-task config groups: ``task=<name>`` picks the task's class, a field the task does not
have is refused naming the task and its fields, and the configs saved with the one old
``TaskConfig`` (every task's fields) still load."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest

from equievo.configs import (
    TASK_CONFIGS,
    AntsSumoConfig,
    ConfigError,
    HumanoidNavigationConfig,
    NavigationConfig,
    config_from_dict,
    make_config,
    resume_config,
)
from equievo.configs.build import LEGACY_TASK_DEFAULTS
from equievo.configs.task import task_fields

ROOT = Path(__file__).resolve().parents[2]
#: config.json of the runs in docs/runs, written with the one 50-field TaskConfig.
SAVED = sorted((ROOT / "docs" / "runs").glob("**/config.json"))
TINY = ["preset=tiny"]


def _plain(value):
    return tuple(value) if isinstance(value, list) else value


@pytest.mark.parametrize(
    ("task", "cls"),
    [
        ("ant_navigation", NavigationConfig),
        ("humanoid_navigation", HumanoidNavigationConfig),
        ("ants_sumo", AntsSumoConfig),
    ],
)
def test_the_task_group_picks_its_class(task, cls):
    cfg = make_config([*TINY, f"task={task}"])
    assert type(cfg.task) is cls and TASK_CONFIGS[task] is cls
    assert set(cfg.to_dict()["task"]) == set(task_fields(task))
    assert config_from_dict(cfg.to_dict()) == cfg


def test_each_task_takes_only_its_own_fields():
    ant, humanoid, sumo = (set(task_fields(t)) for t in ("ant_navigation", "humanoid_navigation", "ants_sumo"))
    assert ant < humanoid and {"contact_cost_weight", "time_base", "frozen_nodes"} <= humanoid - ant
    assert {"arena_radius", "win_reward", "dense_anneal_iterations"} <= sumo - ant
    assert not {"goal_radius", "healthy_z", "success_reward"} & sumo and not {"arena_radius"} & humanoid


@pytest.mark.parametrize(
    ("overrides", "field", "task"),
    [
        (["task.contact_cost_weight=1e-6"], "contact_cost_weight", "ant_navigation"),
        (["task=ants_sumo", "task.goal_radius=0.3"], "goal_radius", "ants_sumo"),
        (["task=humanoid_navigation", "task.arena_radius=[2,3]"], "arena_radius", "humanoid_navigation"),
        (["task=ants_sumo", "task.healthy_z=[0.2,0.9]"], "healthy_z", "ants_sumo"),
        (["task.bogus=1"], "bogus", "ant_navigation"),
    ],
)
def test_a_field_the_task_lacks_is_refused_naming_task_and_fields(overrides, field, task):
    with pytest.raises(ConfigError, match=rf"task\.{field}: task '{task}' has no such field") as error:
        make_config([*TINY, *overrides])
    assert str(list(task_fields(task))) in str(error.value)


def test_the_sumo_primary_config_checks_against_sumo():
    with pytest.raises(ConfigError, match=r"task\.goal_radius: task 'ants_sumo'"):
        make_config([*TINY, "task.goal_radius=0.3"], "train_sumo")
    assert make_config([*TINY, "task.arena_radius=[2,3]"], "train_sumo").task.arena_radius == (2.0, 3.0)


def test_a_resumed_run_refuses_a_field_its_task_lacks():
    saved = make_config([*TINY, "task=ants_sumo"]).to_dict()
    with pytest.raises(ConfigError, match=r"task\.goal_radius: task 'ants_sumo' has no such field"):
        resume_config(saved, ["task.goal_radius=0.3"])
    assert resume_config(saved, ["task.win_reward=5"]).task.win_reward == 5.0


def test_saved_configs_exist():
    assert len(SAVED) > 10 and any('"ants_sumo"' in p.read_text() for p in SAVED)


@pytest.mark.parametrize("path", SAVED, ids=[str(p.relative_to(ROOT / "docs" / "runs")) for p in SAVED])
def test_an_old_config_with_every_task_field_loads(path):
    """A config.json of docs/runs (the one old TaskConfig: 50 fields) loads: its task's fields
    kept, the other tasks' (at their old defaults) dropped."""
    saved = json.loads(path.read_text())
    task = saved["task"]
    assert set(LEGACY_TASK_DEFAULTS) <= set(task) or len(task) < 50  # older runs lack the newest fields
    cfg = config_from_dict(saved)
    assert type(cfg.task) is TASK_CONFIGS[task["name"]]
    loaded = cfg.to_dict()["task"]
    for field, value in task.items():
        if field in loaded:
            assert _plain(loaded[field]) == _plain(value), field
        else:
            assert _plain(value) == LEGACY_TASK_DEFAULTS[field], field


def _old_dict(task: str) -> dict:
    """A config dict in the old layout: the task's own fields and every other field of the old TaskConfig."""
    data = make_config([*TINY, f"task={task}"]).to_dict()
    others = {k: list(v) if isinstance(v, tuple) else v for k, v in LEGACY_TASK_DEFAULTS.items()}
    data["task"] = {**others, **data["task"]}
    return data


@pytest.mark.parametrize("task", sorted(TASK_CONFIGS))
def test_another_tasks_field_at_its_old_default_is_dropped(task, caplog):
    data = _old_dict(task)
    with caplog.at_level("DEBUG", logger="equievo.configs.build"):
        cfg = config_from_dict(data)
    assert cfg == make_config([*TINY, f"task={task}"])
    dropped = set(LEGACY_TASK_DEFAULTS) - set(task_fields(task))
    assert dropped and all(any(f"task.{f}:" in r.getMessage() for r in caplog.records) for f in dropped)


@pytest.mark.parametrize(
    ("task", "field", "value"),
    [
        ("ants_sumo", "goal_radius", 0.3),
        ("ant_navigation", "contact_cost_weight", 1e-6),
        ("humanoid_navigation", "win_reward", 5.0),
        ("ant_navigation", "time_base", "timestep"),
    ],
)
def test_another_tasks_field_at_another_value_is_refused(task, field, value):
    data = _old_dict(task)
    data["task"][field] = value
    with pytest.raises(
        ConfigError,
        match=rf"task\.{field}: the saved config's task '{task}' does not take it.*"
        rf"got {value!r}",
    ):
        config_from_dict(data)
    with pytest.raises(ConfigError, match=rf"task\.{field}"):
        resume_config(data, ["collector.iterations=3"])


def test_a_task_section_of_the_wrong_class_is_refused():
    with pytest.raises(ConfigError, match="task.name: task 'humanoid_navigation' takes HumanoidNavigationConfig"):
        NavigationConfig(name="humanoid_navigation")
    assert dataclasses.fields(AntsSumoConfig)[0].default == "ants_sumo"
