"""One vocabulary: every env constructor takes the config's field names, so building an env
from a config (``equievo.collectors.task_env_kwargs``) renames nothing."""

from __future__ import annotations

import dataclasses
import inspect

import pytest

from equievo.collectors import task_env_kwargs
from equievo.configs import TASK_CONFIGS, AntsSumoConfig, make_config
from equievo.envs.registry import environment_class
from equievo.envs.tasks.sumo.outcome import SumoRewardWeights


def _parameters(cls: type) -> set[str]:
    """The keyword arguments ``cls(...)`` takes, through the ``**kwargs`` its ``__init__`` passes up."""
    names = set()
    for klass in cls.__mro__:
        if "__init__" in vars(klass):
            names |= {
                p.name
                for p in inspect.signature(klass.__init__).parameters.values()
                if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)
            }
    return names - {"self"}


@pytest.mark.parametrize("task", sorted(TASK_CONFIGS))
def test_the_env_takes_the_config_field_names(task):
    fields = {f.name for f in dataclasses.fields(TASK_CONFIGS[task])}
    env_fields = set(TASK_CONFIGS[task].ENV_FIELDS)
    assert env_fields <= fields
    assert env_fields <= _parameters(environment_class(task)), env_fields - _parameters(environment_class(task))


def test_the_sumo_reward_weights_are_the_config_fields():
    assert [f.name for f in dataclasses.fields(SumoRewardWeights)] == list(AntsSumoConfig.REWARD_FIELDS)


@pytest.mark.parametrize("task", sorted(TASK_CONFIGS))
def test_building_an_env_from_a_config_renames_nothing(task):
    cfg = make_config(["preset=tiny", f"task={task}"])
    kwargs = task_env_kwargs(cfg, 2, 0, evolve=True)
    start = cfg.task.start_state()
    for name in cfg.task.ENV_FIELDS:
        assert kwargs[name] == (start[name] if name in start else getattr(cfg.task, name)), name
    assert set(kwargs) - set(cfg.task.ENV_FIELDS) <= {"batch_size", "morphology", "num_threads", "seed", "weights"}
    if task == "ants_sumo":
        assert dataclasses.asdict(kwargs["weights"]) == cfg.task.reward_weights()
