"""The training config, kept importable from its old place: it now lives in :mod:`equievo.configs`
(Hydra structured configs and their task / method / preset groups)."""

from equievo.configs import (
    METHODS,
    PRESETS,
    TASKS,
    CollectorConfig,
    Config,
    ConfigError,
    LoggingConfig,
    MethodConfig,
    NetworkConfig,
    PPOConfig,
    SelfPlayConfig,
    TaskConfig,
    make_config,
)

__all__ = [
    "METHODS",
    "PRESETS",
    "TASKS",
    "CollectorConfig",
    "Config",
    "ConfigError",
    "LoggingConfig",
    "MethodConfig",
    "NetworkConfig",
    "PPOConfig",
    "SelfPlayConfig",
    "TaskConfig",
    "make_config",
]
