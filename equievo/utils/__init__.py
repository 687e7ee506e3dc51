"""Pipeline utilities: checkpoints, loggers and per-iteration metrics (the config, from
:mod:`equievo.configs`, is re-exported here)."""

from equievo.utils.checkpoint import (
    check_weights_only_safe,
    get_rng_states,
    load_checkpoint,
    save_checkpoint,
    set_rng_states,
)
from equievo.configs import (
    ConfigError,
    METHODS,
    PRESETS,
    TASKS,
    CollectorConfig,
    Config,
    LoggingConfig,
    MethodConfig,
    NetworkConfig,
    PPOConfig,
    TaskConfig,
    make_config,
)
from equievo.utils.loggers import log_metrics, make_logger
from equievo.utils.metrics import EpisodeStatistics, time_metrics

__all__ = [
    "METHODS",
    "PRESETS",
    "TASKS",
    "CollectorConfig",
    "Config",
    "ConfigError",
    "EpisodeStatistics",
    "LoggingConfig",
    "MethodConfig",
    "NetworkConfig",
    "PPOConfig",
    "TaskConfig",
    "check_weights_only_safe",
    "get_rng_states",
    "load_checkpoint",
    "log_metrics",
    "make_config",
    "make_logger",
    "save_checkpoint",
    "set_rng_states",
    "time_metrics",
]
