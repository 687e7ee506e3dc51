"""Configs of the training scripts: Hydra structured configs (dataclasses) and their groups.

- :mod:`~equievo.configs.schema` and :mod:`~equievo.configs.task`: the dataclasses, one
  per section (``task``, ``method``, ``network``, ``ppo``, ``collector``, ``selfplay``,
  ``logging``; the ``task`` section one class per task family), each field with its
  declared range (:mod:`~equievo.configs.fields`).
- :mod:`~equievo.configs.groups`: the ``task`` / ``method`` / ``preset`` /
  ``opponent_method`` groups and the primary configs ``train`` and ``train_sumo``,
  registered in Hydra's ConfigStore.
- :mod:`~equievo.configs.build`: :func:`make_config` (Hydra's compose API), reading a
  checkpoint's dict and resuming it with overrides, ``resume=auto`` (:func:`auto_resume`).
- :mod:`~equievo.configs.experiments`: the paper's experiments as data (variants, seeds,
  claims) and the verdict rule; ``variant=<name>`` is a group.

``docs/design.md`` ("Configuration") shows the command lines and sweeps.
"""

from equievo.configs.build import (
    auto_resume,
    check_task_overrides,
    config_from_dict,
    finished_run,
    make_config,
    read_hydra_run,
    read_run,
    resume_config,
    run_directory,
    run_state,
    to_config,
)
from equievo.configs.fields import ConfigError
from equievo.configs.groups import PRESETS, TASKS, register_configs
from equievo.configs.schema import (
    CollectorConfig,
    Config,
    LoggingConfig,
    MethodConfig,
    NetworkConfig,
    PPOConfig,
    SelfPlayConfig,
)
from equievo.configs.task import (
    ATTRIBUTE_ONLY_TASKS,
    STARTS,
    TASK_CONFIGS,
    TWO_PLAYER_TASKS,
    AntsSumoConfig,
    HumanoidNavigationConfig,
    NavigationConfig,
    TaskConfig,
)
from equievo.methods import METHODS

__all__ = [
    "ATTRIBUTE_ONLY_TASKS",
    "METHODS",
    "PRESETS",
    "STARTS",
    "TASKS",
    "TASK_CONFIGS",
    "TWO_PLAYER_TASKS",
    "AntsSumoConfig",
    "CollectorConfig",
    "Config",
    "ConfigError",
    "HumanoidNavigationConfig",
    "LoggingConfig",
    "MethodConfig",
    "NavigationConfig",
    "NetworkConfig",
    "PPOConfig",
    "SelfPlayConfig",
    "TaskConfig",
    "auto_resume",
    "check_task_overrides",
    "config_from_dict",
    "finished_run",
    "make_config",
    "read_hydra_run",
    "read_run",
    "register_configs",
    "resume_config",
    "run_directory",
    "run_state",
    "to_config",
]
