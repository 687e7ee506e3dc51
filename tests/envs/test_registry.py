"""The task registry: every task by name, refusal of an unknown name or a non-env class."""

from __future__ import annotations

import pytest

from equievo.collectors import make_task_env
from equievo.configs import make_config
from equievo.configs.task import TASK_NAMES
from equievo.envs import (
    AntNavigation,
    AntsSumo,
    HumanoidNavigation,
    environment_class,
    environment_names,
    register_environment,
)
from equievo.envs.stages.sumo_attribute import SumoAttributeStage


def test_every_config_task_is_registered():
    assert sorted(TASK_NAMES) == environment_names()
    assert environment_class("ant_navigation") is AntNavigation
    assert environment_class("humanoid_navigation") is HumanoidNavigation
    assert environment_class("ants_sumo") is AntsSumo


def test_unknown_name_lists_the_registered_ones():
    with pytest.raises(ValueError, match=r"task.name: no environment for 'walker'; choose one of \['ant_navigation'"):
        environment_class("walker")


def test_register_refuses_a_non_env_class():
    with pytest.raises(TypeError, match="expected an EnvBase subclass"):
        register_environment("not_an_env", dict)


def test_make_task_env_builds_sumo_through_the_registry():
    cfg = make_config(["preset=tiny", "task=ants_sumo", "collector.num_threads=1"])
    env = make_task_env(cfg, 2, 0)
    assert isinstance(env.base_env, AntsSumo)
    assert [type(t) for t in env.transform] == [SumoAttributeStage]
    assert len(make_task_env(cfg, 2, 0, evolve=False).transform) == 0
