"""Run directories as records: config, seed, and the logged CSV series.

A run directory (written by ``examples/train.py`` or ``examples/train_sumo.py``) holds
``config.json`` and ``scalars/<metric>.csv`` (TorchRL's CSV logger, rows ``step,value``,
the step being the iteration). Two series give the x axes: ``time/frames`` (frames
collected by the end of the iteration) and ``time/collect_s`` + ``time/update_s`` (the
iteration's wall-clock seconds, summed into the run's training time; the final
evaluation is not counted); ``time/cpu_s`` the iteration's CPU seconds of the training
process, all threads (the same sum, immune to other processes on a shared machine).
"""

from __future__ import annotations

import csv
import dataclasses
import json
import logging
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any, Literal

import numpy as np

log = logging.getLogger(__name__)

#: The x axes a curve can be drawn against.
Axis = Literal["frames", "wall", "cpu", "iteration"]
AXES: tuple[str, ...] = ("frames", "wall", "cpu", "iteration")
#: Axis -> the per-iteration series summed into it.
_SUMMED = {"wall": ("time/collect_s", "time/update_s"), "cpu": ("time/cpu_s",)}


def flatten(config: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """``{"a": {"b": 1}}`` -> ``{"a.b": 1}`` (lists become tuples, so values are hashable)."""
    flat: dict[str, Any] = {}
    for key, value in config.items():
        if isinstance(value, Mapping):
            flat.update(flatten(value, f"{prefix}{key}."))
        else:
            flat[f"{prefix}{key}"] = tuple(value) if isinstance(value, list) else value
    return flat


@dataclasses.dataclass(frozen=True)
class Run:
    """One run directory.

    Attributes:
        path: the run directory.
        config: its ``config.json`` (nested).
        flat: the config flattened to ``section.field`` keys.
    """

    path: Path
    config: Mapping[str, Any]
    flat: Mapping[str, Any]

    @classmethod
    def read(cls, path: str | Path) -> Run:
        """Reads ``<path>/config.json``.

        Raises:
            FileNotFoundError: naming the missing ``config.json``.
        """
        path = Path(path)
        config_path = path / "config.json"
        if not config_path.exists():
            raise FileNotFoundError(f"run {path}: expected {config_path}, which does not exist.")
        config = json.loads(config_path.read_text())
        return cls(path, config, flatten(config))

    @property
    def task(self) -> str:
        """``task.name``."""
        return str(self.flat.get("task.name", "?"))

    @property
    def seed(self) -> int:
        """``seed``."""
        return int(self.flat.get("seed", 0))

    def result(self) -> dict[str, Any] | None:
        """The final evaluation (``eval.json``), ``None`` if the run did not finish."""
        path = self.path / "eval.json"
        return json.loads(path.read_text()) if path.exists() else None


def load_runs(roots: str | Path | Iterable[str | Path]) -> list[Run]:
    """Every run directory (one holding ``config.json``) directly under each root.

    Args:
        roots: a directory or several (their runs are pooled, as one store).

    Returns:
        The runs, root by root in the order given, each root's sorted by path.

    Raises:
        FileNotFoundError: naming a root that is not a directory.
    """
    roots = [roots] if isinstance(roots, (str, Path)) else list(roots)
    runs = []
    for root in map(Path, roots):
        if not root.is_dir():
            raise FileNotFoundError(f"root: expected a directory of runs, {root} is not one.")
        runs += [Run.read(p.parent) for p in sorted(root.glob("*/config.json"))]
    return runs


def read_series(path: str | Path) -> dict[int, float]:
    """``step -> value`` of a TorchRL CSV log (the last value wins for a repeated step)."""
    series: dict[int, float] = {}
    with Path(path).open() as f:
        for row in csv.reader(f):
            if len(row) >= 2:
                series[int(float(row[0]))] = float(row[1])
    return series


def _scalars(run: Run, metric: str) -> Path:
    return run.path / "scalars" / f"{metric}.csv"


def run_series(run: Run, metric: str, axis: Axis = "frames") -> tuple[np.ndarray, np.ndarray] | None:
    """``(x, values)`` of one run's ``metric`` against ``axis``, sorted by iteration.

    Args:
        run: the run.
        metric: the logged metric (``scalars/<metric>.csv``), e.g. ``train/episode_return``.
        axis: ``frames`` (``time/frames``), ``wall`` (seconds of training: the running sum
            of ``time/collect_s + time/update_s``), ``cpu`` (CPU seconds of training:
            the running sum of ``time/cpu_s``) or ``iteration``.

    Returns:
        The two arrays, or ``None`` if the run did not log ``metric``.

    Raises:
        ValueError: on an unknown axis, or if the run lacks the series of the axis.
    """
    if axis not in AXES:
        raise ValueError(f"axis: expected one of {AXES}, got {axis!r}.")
    path = _scalars(run, metric)
    if not path.exists():
        return None
    values = read_series(path)
    steps = sorted(values)
    y = np.array([values[s] for s in steps], dtype=float)
    if axis == "iteration":
        return np.array(steps, dtype=float), y
    if axis == "frames":
        frames_path = _scalars(run, "time/frames")
        if not frames_path.exists():
            raise ValueError(f"run {run.path}: axis 'frames' needs {frames_path}, which does not exist.")
        frames = read_series(frames_path)
        missing = [s for s in steps if s not in frames]
        if missing:
            raise ValueError(f"run {run.path}: {metric} has iterations {missing[:5]} without time/frames.")
        return np.array([frames[s] for s in steps], dtype=float), y
    seconds: dict[int, float] = {}
    for part in _SUMMED[axis]:
        part_path = _scalars(run, part)
        if not part_path.exists():
            raise ValueError(f"run {run.path}: axis {axis!r} needs {part_path}, which does not exist.")
        for step, value in read_series(part_path).items():
            seconds[step] = seconds.get(step, 0.0) + value
    elapsed = dict(zip(sorted(seconds), np.cumsum([seconds[s] for s in sorted(seconds)]), strict=True))
    missing = [s for s in steps if s not in elapsed]
    if missing:
        raise ValueError(f"run {run.path}: {metric} has iterations {missing[:5]} without {_SUMMED[axis][0]}.")
    return np.array([elapsed[s] for s in steps], dtype=float), y
