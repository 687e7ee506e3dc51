"""Summarise training runs as markdown tables: per iteration, mean ± sample std over seeds.

Run it as::

    python examples/summarize.py root=outputs/standard every=5

Runs are grouped as in ``examples/plot.py`` (``equievo.analysis.grouping``: task and every
config value that differs, not the seed); each group's seeds are put on one frame axis.
"±" is the sample standard deviation over seeds (``ddof=1``; a single seed shows the mean
alone). After each group's per-iteration table comes its final deterministic evaluation
(each run's ``eval.json``: mean return, goals and episode length per seed), when every
run of the group has one. The tables go to standard output.
``python examples/summarize.py --help`` lists the keys.
"""

from __future__ import annotations

import logging
import sys
from pathlib import Path

import numpy as np

from equievo.analysis import AGGREGATE, RunGroup, group_runs, load_runs
from equievo.analysis.aggregate import format_mean_std
from equievo.analysis.curves import group_curve
from equievo.analysis.runs import run_series
from equievo.utils.cli import help_text, parse_key_values, wants_help

ARGUMENTS = {
    "root": ("outputs", "run store(s): a directory of run directories, or several separated by commas"),
    "metrics": (
        "train/episode_return,train/episode_length,train/goals_reached,design/node_count",
        "comma-separated logged metrics (scalars/<metric>.csv)",
    ),
    "every": ("5", "print every every-th iteration (the first and the last always)"),
}
USAGE = "usage: summarize.py [key=value ...]"


def _cell(mean: float, std: float) -> str:
    return f"{mean:.1f}" if np.isnan(std) else f"{mean:.1f} ± {std:.1f}"


def iteration_table(group: RunGroup, metrics: list[str], every: int) -> list[str] | None:
    """Markdown lines of one group's per-iteration table; ``None`` if it logged none of ``metrics``."""
    columns = {}
    for metric in metrics:
        found = group_curve(group.runs, metric, "frames")
        if found is not None:
            grid, mean, std, n = found
            columns[metric] = {float(f): (m, s) for f, m, s in zip(grid, mean, std, strict=True)}
    if not columns:
        return None
    first = next(iter(columns))
    frames = sorted(columns[first])
    x, steps = run_series(group.runs[0], "time/frames", "iteration")[::-1]  # frames -> iteration
    iteration = dict(zip(x.tolist(), steps.astype(int).tolist(), strict=True))
    lines = ["| iteration | frames | " + " | ".join(columns) + " |", "|---" * (len(columns) + 2) + "|"]
    for i in sorted({0, len(frames) - 1, *range(every - 1, len(frames), every)}):
        f = frames[i]
        cells = [_cell(*columns[m][f]) if f in columns[m] else "-" for m in columns]
        lines.append(f"| {iteration.get(f, '?')} | {int(f)} | " + " | ".join(cells) + " |")
    return lines


def evaluation_line(group: RunGroup) -> str | None:
    """One line of the final evaluations of the group's runs (``eval.json``), if all have one."""
    results = [r.result() for r in group.runs]
    if not results or any(r is None for r in results):
        return None
    n = len(results)
    if all("win_rate" in r for r in results):  # a train_sumo.py match series, side 0 vs side 1
        methods = results[0].get("methods", ["?", "?"])
        rates = {k: [r[k] for r in results] for k in ("win_rate", "lose_rate", "draw_rate")}
        return (
            f"final match series ({n} seeds, {results[0]['episodes']} matches each, side 0 {methods[0]} vs "
            f"side 1 {methods[1]}): "
            + "; ".join(
                f"{k.split('_')[0]} rate per seed {[round(x, 2) for x in v]}, mean {format_mean_std(v, 2)}"
                for k, v in rates.items()
            )
        )
    ret = [r["return_mean"] for r in results]
    goals = [r["goals_mean"] for r in results]
    length = [r.get("length_mean", float("nan")) for r in results]
    return (
        f"final evaluation ({n} seeds, {results[0]['episodes']} episodes each): "
        f"return per seed {[round(x, 1) for x in ret]}, mean {format_mean_std(ret, 1)}; "
        f"goals per episode per seed {[round(x, 2) for x in goals]}, mean {format_mean_std(goals, 2)}; "
        f"episode length per seed {[round(x, 1) for x in length]}"
    )


def main(argv: list[str]) -> str:
    if wants_help(argv):
        print(help_text(USAGE, ARGUMENTS, __doc__))
        raise SystemExit(0)
    args = parse_key_values(argv, ARGUMENTS, "summarize.py")
    every = int(args["every"])
    if every < 1:
        raise SystemExit(f"summarize.py: every: expected >= 1, got {every}")
    metrics = args["metrics"].split(",")
    out = [f"(± : {AGGREGATE})", ""]
    for group in group_runs(load_runs([Path(r) for r in args["root"].split(",") if r])):
        lines = iteration_table(group, metrics, every)
        if lines is None:
            continue
        seeds = len(group.runs)
        out += [f"### {group.title} ({seeds} seed{'s' if seeds != 1 else ''}: {group.seeds})", "", *lines, ""]
        for seed, extra in group.duplicates.items():
            out += [
                f"duplicate: seed {seed} also in {', '.join(str(r.path) for r in extra)} (counted once, "
                f"from {next(r.path for r in group.runs if r.seed == seed)})",
                "",
            ]
        line = evaluation_line(group)
        if line:
            out += [line, ""]
    if len(out) == 2:
        raise SystemExit(f"summarize.py: no run under {args['root']} logged any of {args['metrics']!r}")
    return "\n".join(out)


if __name__ == "__main__":
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    print(main(sys.argv[1:]))
