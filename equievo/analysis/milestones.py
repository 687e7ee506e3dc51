"""When a run first did something: the first iteration at which a logged metric passed a level.

Issue 20 asks, for every run, for the first frame and the first second of training at which
a training episode reached a goal. ``train/goals_reached`` is the mean number of goals over
the training episodes that ended in an iteration, so it is above 0 exactly in the
iterations in which at least one training episode reached a goal; :func:`first_above`
finds the first such iteration and reads its frame count (``time/frames``) and its
training wall-clock time (the running sum of ``time/collect_s + time/update_s``, the
``wall`` axis of :func:`equievo.analysis.runs.run_series`), and, where the run logged
``time/cpu_s``, its CPU seconds of training (the ``cpu`` axis, which other processes on a
shared machine do not stretch).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

from equievo.analysis.runs import Run, run_series

#: The metric and level of "a training episode reached a goal".
GOAL_METRIC = "train/goals_reached"


@dataclasses.dataclass(frozen=True)
class Milestone:
    """The first iteration at which a metric passed its level.

    Attributes:
        iteration: the iteration (the CSV log's step).
        frames: frames collected by the end of that iteration.
        wall_s: seconds of training (collection + update) by the end of that iteration.
        value: the metric's value there.
        cpu_s: CPU seconds of training by the end of that iteration (``None`` for runs
            that did not log ``time/cpu_s``).
    """

    iteration: int
    frames: float
    wall_s: float
    value: float
    cpu_s: float | None = None


def _cpu_series(run: Run, metric: str):
    """``run_series(run, metric, "cpu")``, or ``None`` for a run without ``time/cpu_s``."""
    try:
        return run_series(run, metric, "cpu")
    except ValueError:
        return None


def first_above(run: Run, metric: str = GOAL_METRIC, level: float = 0.0) -> Milestone | None:
    """The first iteration whose ``metric`` is strictly above ``level``.

    Args:
        run: the run.
        metric: the logged metric (``scalars/<metric>.csv``).
        level: the level to pass (NaN values never pass).

    Returns:
        The milestone, or ``None`` when no iteration passed (or the run did not log ``metric``).

    Raises:
        ValueError: if the run logged ``metric`` but lacks ``time/frames`` or the wall-clock
            series for one of its iterations (from :func:`run_series`).
    """
    by_iteration = run_series(run, metric, "iteration")
    if by_iteration is None:
        return None
    iterations, values = by_iteration
    frames, _ = run_series(run, metric, "frames")
    wall, _ = run_series(run, metric, "wall")
    cpu = _cpu_series(run, metric)
    for i, value in enumerate(values):
        if not math.isnan(value) and value > level:
            cpu_s = None if cpu is None else float(cpu[0][i])
            return Milestone(int(iterations[i]), float(frames[i]), float(wall[i]), float(value), cpu_s)
    return None


def run_record(run: Run) -> dict[str, Any]:
    """One run's line of a results table: its final evaluation, its size and its first goal.

    Returns:
        ``run`` (directory name), ``seed``, ``finished``, the final deterministic
        evaluation's ``return``, ``goals``, ``length`` and ``nodes`` (means over its
        episodes; ``None`` until ``eval.json`` exists, or where an older ``eval.json``
        lacks one), ``frames``, ``wall_s`` and ``cpu_s`` (``None`` without
        ``time/cpu_s``) of training so far, and ``first_goal``
        (a :class:`Milestone` as a dict, or ``None``).
    """
    result = run.result()
    frames = run_series(run, "time/frames", "iteration")
    wall = run_series(run, "time/frames", "wall")
    cpu = _cpu_series(run, "time/frames")
    nodes = (result or {}).get("nodes")
    goal = first_above(run)
    return {
        "run": run.path.name,
        "seed": run.seed,
        "finished": result is not None,
        "return": (result or {}).get("return_mean"),
        "goals": (result or {}).get("goals_mean"),
        "length": (result or {}).get("length_mean"),
        "nodes": sum(nodes) / len(nodes) if nodes else None,
        "frames": float(frames[1][-1]) if frames is not None and len(frames[1]) else 0.0,
        "wall_s": float(wall[0][-1]) if wall is not None and len(wall[0]) else 0.0,
        "cpu_s": float(cpu[0][-1]) if cpu is not None and len(cpu[0]) else None,
        "first_goal": None if goal is None else dataclasses.asdict(goal),
    }


__all__ = ["GOAL_METRIC", "Milestone", "first_above", "run_record"]
