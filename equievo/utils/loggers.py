"""TorchRL loggers for training runs: CSV by default, wandb (offline) when asked."""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Mapping
from typing import Any, Literal

from torchrl.record.loggers import Logger
from torchrl.record.loggers.csv import CSVLogger

logger = logging.getLogger(__name__)


def _flatten(config: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    flat = {}
    for key, value in config.items():
        if isinstance(value, Mapping):
            flat.update(_flatten(value, f"{prefix}{key}."))
        else:
            flat[f"{prefix}{key}"] = value
    return flat


def make_logger(
    backend: Literal["csv", "wandb"],
    exp_name: str,
    log_dir: str | os.PathLike,
    *,
    project: str = "equievo",
    offline: bool = True,
    config: Mapping[str, Any] | None = None,
) -> Logger:
    """Builds a TorchRL logger and records the run's config as hyper-parameters.

    CSV logs go to ``<log_dir>/<exp_name>/scalars/<metric>.csv`` (a metric named
    ``train/x`` becomes ``scalars/train/x.csv``, rows ``step,value``) and the config
    to ``<log_dir>/<exp_name>/config.json``; wandb runs are written under
    ``<log_dir>/<exp_name>/wandb`` and stay offline unless ``offline=False``
    (sync later with ``wandb sync``).

    Args:
        backend: ``"csv"`` or ``"wandb"``.
        exp_name: the run name.
        log_dir: the root directory of runs.
        project: the wandb project.
        offline: keep wandb offline.
        config: the run's config as a nested dict (``Config.to_dict()``); logged as
            flattened ``section.field`` hyper-parameters.

    Returns:
        A :class:`torchrl.record.loggers.Logger`.

    Raises:
        ValueError: on an unknown backend.
        ImportError: if ``backend="wandb"`` and wandb is not installed.
    """
    log_dir = os.fspath(log_dir)
    if backend == "csv":
        result: Logger = CSVLogger(exp_name=exp_name, log_dir=log_dir)
    elif backend == "wandb":
        try:
            from torchrl.record.loggers.wandb import WandbLogger
        except ImportError as err:  # pragma: no cover - wandb is a declared dependency
            raise ImportError("logging.backend='wandb' needs the wandb package.") from err
        save_dir = os.path.join(log_dir, exp_name)
        result = WandbLogger(
            exp_name=exp_name,
            offline=offline,
            save_dir=save_dir,
            project=project,
            config=dict(config) if config is not None else None,
        )
    else:
        raise ValueError(f"backend: expected 'csv' or 'wandb', got {backend!r}.")
    if config is not None and backend == "csv":
        result.log_hparams(_flatten(config))
        run_dir = os.path.join(log_dir, exp_name)
        with open(os.path.join(run_dir, "config.json"), "w") as f:
            json.dump(dict(config), f, indent=2, sort_keys=True)
    logger.info("logging to %s (%s)", log_dir, backend)
    return result


def log_metrics(sink: Logger, metrics: Mapping[str, float], step: int) -> None:
    """Logs a dict of scalars at one step.

    Args:
        sink: a TorchRL logger.
        metrics: name -> value (floats or 0-d tensors).
        step: the step (e.g. collected frames or the iteration).
    """
    for name, value in metrics.items():
        sink.log_scalar(name, float(value), step=step)
