"""Publication figures of grouped runs: one panel per task, PNG and PDF.

Each panel is one task; each group a line, the mean over seeds, with a shaded band of
one sample standard deviation over seeds (:data:`equievo.analysis.aggregate.AGGREGATE`,
labelled in the legend; no band for a single seed). The legend sits below its panel,
the axes carry the metric's and the x axis's names (:mod:`equievo.analysis.names`), a
method keeps its colour in every panel and figure.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402

from equievo.analysis.curves import group_curve  # noqa: E402
from equievo.analysis.grouping import RunGroup  # noqa: E402
from equievo.analysis.names import AXIS_LABELS, metric_label, task_label  # noqa: E402
from equievo.analysis.runs import AXES, Axis  # noqa: E402
from equievo.methods import METHOD_LABELS, METHOD_NAMES  # noqa: E402

#: Fixed colours of the four methods (their other variants take the remaining ones).
METHOD_COLORS = dict(
    zip((METHOD_LABELS[m] for m in METHOD_NAMES), ("tab:gray", "tab:blue", "tab:orange", "tab:red"), strict=True)
)
_OTHER_COLORS = ("tab:green", "tab:purple", "tab:brown", "tab:pink", "tab:olive", "tab:cyan")
_STYLES = ("-", "--", ":", "-.")
#: Formats every figure is written in.
FORMATS: tuple[str, ...] = ("png", "pdf")


def line_styles(labels: Sequence[str]) -> dict[str, tuple[str, str]]:
    """Label -> ``(colour, linestyle)``: the methods' own colours, then the others in order."""
    styles, k = {}, 0
    for label in sorted(set(labels)):
        if label in METHOD_COLORS:
            styles[label] = (METHOD_COLORS[label], "-")
        else:
            styles[label] = (
                _OTHER_COLORS[k % len(_OTHER_COLORS)],
                _STYLES[(k // len(_OTHER_COLORS) + 1) % len(_STYLES)],
            )
            k += 1
    return styles


def output_paths(out: str | Path) -> list[Path]:
    """``out`` with each suffix of :data:`FORMATS` (``x.png`` -> ``x.png``, ``x.pdf``)."""
    out = Path(out)
    stem = out.with_suffix("") if out.suffix.lstrip(".") in FORMATS else out
    return [stem.with_name(f"{stem.name}.{fmt}") for fmt in FORMATS]


def plot_groups(
    groups: Sequence[RunGroup],
    metric: str,
    out: str | Path,
    *,
    axis: Axis = "frames",
    window: int = 0,
    title: str = "",
) -> list[Path]:
    """Draws ``metric`` of every group, one panel per task, and writes PNG and PDF.

    Args:
        groups: the groups (:func:`equievo.analysis.grouping.group_runs`).
        metric: the logged metric, e.g. ``train/episode_return``.
        out: the figure's path (its suffix is replaced by each of :data:`FORMATS`).
        axis: ``frames``, ``wall`` (drawn in minutes) or ``iteration``.
        window: smoothing window in iterations (:func:`equievo.analysis.curves.smooth`;
            0: raw values), said in the figure.
        title: the figure's title (above the panels).

    Returns:
        The written files.

    Raises:
        ValueError: on an unknown axis, or if no group logged ``metric``.
    """
    if axis not in AXES:
        raise ValueError(f"axis: expected one of {AXES}, got {axis!r}.")
    curves = [(g, c) for g in groups if (c := group_curve(g.runs, metric, axis, window)) is not None]
    if not curves:
        raise ValueError(f"plot_groups: no group logged {metric!r}.")
    tasks = sorted({g.task for g, _ in curves})
    styles = line_styles([g.label for g, _ in curves])
    rows = max(sum(g.task == t for g, _ in curves) for t in tasks)
    fig, axes = plt.subplots(1, len(tasks), figsize=(5.2 * len(tasks), 3.6 + 0.22 * rows), squeeze=False)
    scale = 60.0 if axis == "wall" else 1.0
    for ax, task in zip(axes[0], tasks, strict=True):
        banded = False
        for group, (grid, mean, std, n) in curves:
            if group.task != task:
                continue
            colour, style = styles[group.label]
            x = grid / scale
            ax.plot(x, mean, color=colour, linestyle=style, linewidth=1.6, label=f"{group.label} (n={n})")
            if n >= 2:
                ax.fill_between(x, mean - std, mean + std, color=colour, alpha=0.18, linewidth=0)
                banded = True
        ax.set_title(task_label(task))
        ax.set_xlabel(AXIS_LABELS[axis])
        ax.set_ylabel(metric_label(metric))
        ax.grid(alpha=0.3)
        if axis == "frames":
            ax.ticklabel_format(axis="x", style="sci", scilimits=(0, 3))
        handles, labels = ax.get_legend_handles_labels()
        if banded:
            handles.append(Patch(color="0.6", alpha=0.35, linewidth=0))
            labels.append("shaded: ± 1 sample std over seeds")
        ax.legend(handles, labels, loc="upper center", bbox_to_anchor=(0.5, -0.2), ncol=2, fontsize=8, frameon=False)
    notes = [
        f"mean over seeds (n per line); smoothed: trailing mean of {window} iterations"
        if window > 1
        else "mean over seeds (n per line)"
    ]
    fig.suptitle(f"{title}\n{notes[0]}" if title else notes[0], fontsize=10)
    fig.tight_layout()
    paths = output_paths(out)
    paths[0].parent.mkdir(parents=True, exist_ok=True)
    for path in paths:
        fig.savefig(path, dpi=200, bbox_inches="tight")
    plt.close(fig)
    return paths
