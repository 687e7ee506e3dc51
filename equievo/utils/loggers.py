"""TorchRL loggers for training runs: the CSV log always, W&B and TensorBoard beside it."""

from __future__ import annotations

import importlib.util
import json
import logging
import os
from collections.abc import Mapping, Sequence
from typing import Any

from torchrl.record.loggers import Logger
from torchrl.record.loggers.csv import CSVLogger
from torchrl.record.loggers.tensorboard import TensorboardLogger
from torchrl.record.loggers.wandb import WandbLogger

from equievo.utils.fanout_logger import FanoutLogger

logger = logging.getLogger(__name__)

#: Backends :func:`make_logger` knows (``csv`` is always written).
BACKENDS: tuple[str, ...] = ("csv", "wandb", "tensorboard")


def _flatten(config: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    flat = {}
    for key, value in config.items():
        if isinstance(value, Mapping):
            flat.update(_flatten(value, f"{prefix}{key}."))
        else:
            flat[f"{prefix}{key}"] = value
    return flat


def _installed(package: str) -> bool:
    return importlib.util.find_spec(package) is not None


def _require(package: str, backend: str) -> None:
    if not _installed(package):
        raise ImportError(
            f"logging.backend={backend!r} needs the {package!r} package, which is not installed "
            f"(pip install {package}); expected it importable, got no module named {package!r}."
        )


def make_logger(
    backend: str | Sequence[str],
    exp_name: str,
    log_dir: str | os.PathLike,
    *,
    project: str = "equievo",
    offline: bool = True,
    config: Mapping[str, Any] | None = None,
    group: str = "",
    tags: Sequence[str] = (),
    entity: str = "",
) -> Logger:
    """Builds the run's loggers: TorchRL's CSV logger, and W&B and TensorBoard when asked.

    Everything goes to the run directory ``<log_dir>/<exp_name>``: the CSV logs
    (``scalars/<metric>.csv``, rows ``step,value``; a metric ``train/x`` is
    ``scalars/train/x.csv``), the config (``config.json``, always), W&B's files
    (``wandb/``, offline unless ``offline=False``; sync later with ``wandb sync``) and
    TensorBoard's event files (``tensorboard/``).

    Args:
        backend: one name or several of :data:`BACKENDS`; ``csv`` is implied.
        exp_name: the run name.
        log_dir: the root directory of runs.
        project: the W&B project.
        offline: keep W&B offline.
        config: the run's config as a nested dict (``Config.to_dict()``): written to
            ``config.json``, logged as flattened ``section.field`` hyper-parameters (CSV,
            TensorBoard) and as the W&B run's config.
        group: the W&B run group (empty: none).
        tags: the W&B run tags.
        entity: the W&B entity (empty: the account's default).

    Returns:
        A :class:`~equievo.utils.fanout_logger.FanoutLogger` over the backends (a TorchRL
        ``Logger``; log a whole iteration with :func:`log_metrics`).

    Raises:
        ValueError: on an unknown backend.
        ImportError: naming the package a backend needs when it is not installed
            (``wandb``, ``tensorboard``).
    """
    names = [backend] if isinstance(backend, str) else list(backend)
    unknown = [n for n in names if n not in BACKENDS]
    if unknown:
        raise ValueError(f"backend: expected names of {list(BACKENDS)}, got {unknown} in {names!r}.")
    extra = list(dict.fromkeys(n for n in names if n != "csv"))
    for name in extra:
        _require(name, name)
    log_dir = os.fspath(log_dir)
    run_dir = os.path.join(log_dir, exp_name)
    sinks: list[Logger] = [CSVLogger(exp_name=exp_name, log_dir=log_dir)]
    if config is not None:
        os.makedirs(run_dir, exist_ok=True)
        with open(os.path.join(run_dir, "config.json"), "w") as f:
            json.dump(dict(config), f, indent=2, sort_keys=True)
    for name in extra:
        if name == "wandb":
            options = {"group": group or None, "tags": list(tags) or None, "entity": entity or None}
            sinks.append(
                WandbLogger(
                    exp_name=exp_name,
                    offline=offline,
                    save_dir=run_dir,
                    project=project,
                    config=dict(config) if config is not None else None,
                    **{k: v for k, v in options.items() if v is not None},
                )
            )
        else:
            sinks.append(TensorboardLogger(exp_name="tensorboard", log_dir=run_dir))
    result = FanoutLogger(sinks, exp_name, run_dir)
    if config is not None:
        flat = _flatten(config)
        for sink in sinks:
            if isinstance(sink, TensorboardLogger):  # hparams of int, float, str, bool only
                sink.log_hparams({k: v if isinstance(v, (int, float, str, bool)) else str(v) for k, v in flat.items()})
            elif not isinstance(sink, WandbLogger):  # W&B has it as the run's config
                sink.log_hparams(flat)
    logger.info("logging to %s (%s)", run_dir, ", ".join(["csv", *extra]))
    return result


def log_metrics(sink: Logger, metrics: Mapping[str, float], step: int) -> None:
    """Logs one iteration's scalars in one call per backend (one W&B step).

    Args:
        sink: a TorchRL logger (:func:`make_logger`'s).
        metrics: name -> value (floats or 0-d tensors).
        step: the step (the iteration).
    """
    sink.log_metrics({name: float(value) for name, value in metrics.items()}, step=step)
