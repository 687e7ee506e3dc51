"""Curves of several seeds on one shared axis, and optional smoothing.

Seeds of a group are not cut to the first run's axis: each seed's curve is interpolated
(linearly, :func:`numpy.interp`) onto one grid, the sorted union of every seed's x values
inside the range all seeds cover (from the latest first point to the earliest last
point). Seeds logged at the same frames keep their values exactly; on the wall-clock
axis, where every seed has its own times, the grid holds every seed's times.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from equievo.analysis.aggregate import mean_std
from equievo.analysis.runs import Axis, Run, run_series


def smooth(values: np.ndarray, window: int) -> np.ndarray:
    """Trailing moving average over ``window`` points (fewer at the start); 0 or 1: off.

    Raises:
        ValueError: if ``window`` is negative.
    """
    if window < 0:
        raise ValueError(f"smooth: expected a window >= 0 (0 or 1: off), got {window}.")
    values = np.asarray(values, dtype=float)
    if window <= 1 or values.size == 0:
        return values
    sums = np.cumsum(np.insert(values, 0, 0.0))
    index = np.arange(1, values.size + 1)
    start = np.maximum(index - window, 0)
    return (sums[index] - sums[start]) / (index - start)


def common_axis(curves: Sequence[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    """Interpolates every seed's ``(x, y)`` onto one shared grid.

    Args:
        curves: one ``(x, y)`` per seed, ``x`` increasing.

    Returns:
        ``(grid, values)``: ``grid`` ``[P]`` and ``values`` ``[n_seeds, P]``.

    Raises:
        ValueError: without curves, on an x axis that is not increasing, or when the
            seeds' ranges do not overlap.
    """
    if not curves:
        raise ValueError("common_axis: expected at least one curve, got none.")
    for i, (x, y) in enumerate(curves):
        if len(x) != len(y) or len(x) == 0:
            raise ValueError(f"common_axis: curve {i} has {len(x)} x values and {len(y)} values, expected equal, > 0.")
        if np.any(np.diff(x) <= 0):
            raise ValueError(f"common_axis: curve {i}'s x values are not increasing: {np.asarray(x)[:8]}...")
    low = max(float(x[0]) for x, _ in curves)
    high = min(float(x[-1]) for x, _ in curves)
    if low > high:
        raise ValueError(f"common_axis: the curves do not overlap (latest start {low}, earliest end {high}).")
    grid = np.unique(np.concatenate([np.asarray(x, dtype=float) for x, _ in curves]))
    grid = grid[(grid >= low) & (grid <= high)]
    return grid, np.stack([np.interp(grid, x, y) for x, y in curves])


def group_curve(
    runs: Sequence[Run], metric: str, axis: Axis = "frames", window: int = 0
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int] | None:
    """One group's curve: every seed smoothed (``window``), put on the common axis, then
    the mean and sample std over seeds (:func:`equievo.analysis.aggregate.mean_std`).

    Args:
        runs: the group's runs, one per seed.
        metric: the logged metric.
        axis: ``frames``, ``wall`` (seconds) or ``iteration``.
        window: :func:`smooth`'s window (0: raw values).

    Returns:
        ``(grid, mean, std, n_seeds)`` over the seeds that logged ``metric``; ``None`` if
        none did.
    """
    curves = [c for run in runs if (c := run_series(run, metric, axis)) is not None]
    if not curves:
        return None
    grid, values = common_axis([(x, smooth(y, window)) for x, y in curves])
    mean, std = mean_std(values)
    return grid, mean, std, len(curves)
