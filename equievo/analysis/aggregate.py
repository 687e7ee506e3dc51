"""The one aggregate over seeds: mean and sample standard deviation (``ddof=1``)."""

from __future__ import annotations

import numpy as np

#: What ``mean ± x`` means in every table, figure and document of the project.
AGGREGATE = "mean ± sample standard deviation over seeds (ddof=1)"


def mean_std(values: np.ndarray | list[float], axis: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Mean and sample standard deviation (``ddof=1``) along ``axis``.

    The same numbers as :meth:`equievo.configs.experiments.Summary.of` (the suite's
    tables and verdicts), for arrays: one row per seed.

    Args:
        values: ``[n_seeds, ...]`` values (``axis`` is the seed axis).
        axis: the seed axis.

    Returns:
        ``(mean, std)``; ``std`` is ``nan`` where there are fewer than 2 seeds.

    Raises:
        ValueError: if there is no value along ``axis``.
    """
    array = np.asarray(values, dtype=float)
    n = array.shape[axis] if array.ndim else 0
    if n == 0:
        raise ValueError(f"mean_std: expected at least one value along axis {axis}, got shape {array.shape}.")
    mean = array.mean(axis=axis)
    std = array.std(axis=axis, ddof=1) if n >= 2 else np.full_like(mean, np.nan)
    return mean, std


def format_mean_std(values: list[float] | np.ndarray, digits: int = 1) -> str:
    """``"m ± s"`` (sample std) for 2 seeds or more, ``"m"`` for one."""
    mean, std = mean_std(np.asarray(values, dtype=float))
    if np.isnan(std):
        return f"{float(mean):.{digits}f}"
    return f"{float(mean):.{digits}f} ± {float(std):.{digits}f}"
