"""Pipeline utilities: checkpoints, loggers and per-iteration metrics (the config is :mod:`equievo.configs`)."""

from equievo.utils.checkpoint import (
    check_weights_only_safe,
    get_rng_states,
    load_checkpoint,
    save_checkpoint,
    set_rng_states,
)
from equievo.utils.loggers import log_metrics, make_logger
from equievo.utils.metrics import EpisodeStatistics, time_metrics

__all__ = [
    "EpisodeStatistics",
    "check_weights_only_safe",
    "get_rng_states",
    "load_checkpoint",
    "log_metrics",
    "make_logger",
    "save_checkpoint",
    "set_rng_states",
    "time_metrics",
]
