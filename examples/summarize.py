"""Summarise training runs as markdown tables: per-iteration mean +- std across seeds.

Run it as::

    python examples/summarize.py root=outputs/standard every=5

Arguments (``key=value``):
    root: directory holding run directories written by ``train.py``. Default ``outputs``.
    metrics: comma-separated logged metrics (``scalars/<metric>.csv``). Default
        ``train/episode_return,train/episode_length,train/goals_reached,design/node_count``.
    every: print every ``every``-th iteration (the first and last always). Default 5.

Runs are grouped as in ``examples/plot.py`` (``<task>/<method>`` plus ablation tags).
After the per-iteration table of each group comes its final deterministic evaluation
(each run's ``eval.json``: mean return, goals and episode length per seed), when every
run of the group has one. The tables go to standard output.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

import plot  # noqa: E402  (examples/plot.py: run grouping and CSV reading)

DEFAULTS = {
    "root": "outputs",
    "metrics": "train/episode_return,train/episode_length,train/goals_reached,design/node_count",
    "every": "5",
}


def iteration_table(root: Path, metrics: list[str], every: int) -> dict[str, list[str]]:
    """Group name -> markdown lines of the per-iteration table (mean +- std across seeds)."""
    per_metric = {metric: plot.collect(root, metric) for metric in metrics}
    names = sorted(set().union(*(groups.keys() for groups in per_metric.values())))
    tables = {}
    for name in names:
        series = {m: per_metric[m].get(name, []) for m in metrics}
        present = [m for m in metrics if series[m]]
        length = min(len(v) for m in present for _, v in series[m])
        frames = series[present[0]][0][0][:length]
        seeds = len(series[present[0]])
        lines = ["| iteration | frames | " + " | ".join(present) + " |", "|---" * (len(present) + 2) + "|"]
        rows = sorted({0, length - 1, *range(every - 1, length, every)})
        for i in rows:
            cells = []
            for m in present:
                values = np.array([v[i] for _, v in series[m]])
                cells.append(f"{values.mean():.1f} ± {values.std():.1f}")
            lines.append(f"| {i + 1} | {int(frames[i])} | " + " | ".join(cells) + " |")
        tables[f"{name} ({seeds} seeds)"] = lines
    return tables


def evaluation_lines(root: Path) -> dict[str, str]:
    """Group name -> one line of the final evaluations of its runs (``eval.json``)."""
    found: dict[str, list[dict]] = {}
    for config_path in sorted(root.glob("*/config.json")):
        result = config_path.parent / "eval.json"
        if result.exists():
            name = plot.group_name(json.loads(config_path.read_text()))
            found.setdefault(name, []).append(json.loads(result.read_text()))
    lines = {}
    for name, results in found.items():
        if all("win_rate" in r for r in results):  # a train_sumo.py match series, side 0 vs side 1
            rates = {k: [r[k] for r in results] for k in ("win_rate", "lose_rate", "draw_rate")}
            lines[name] = (
                f"final match series ({len(results)} seeds, {results[0]['episodes']} matches each, side 0 "
                f"{results[0].get('methods', ['?'])[0]} vs side 1 {results[0].get('methods', ['?', '?'])[1]}): "
                + "; ".join(f"{k.split('_')[0]} rate per seed {[round(x, 2) for x in v]}, mean {np.mean(v):.2f}"
                            for k, v in rates.items())
            )
            continue
        ret = [r["return_mean"] for r in results]
        goals = [r["goals_mean"] for r in results]
        length = [r.get("length_mean", float("nan")) for r in results]
        lines[name] = (
            f"final evaluation ({len(results)} seeds, {results[0]['episodes']} episodes each): "
            f"return per seed {[round(x, 1) for x in ret]}, mean {np.mean(ret):.1f} ± {np.std(ret):.1f}; "
            f"goals per episode per seed {[round(x, 2) for x in goals]}, mean {np.mean(goals):.2f}; "
            f"episode length per seed {[round(x, 1) for x in length]}"
        )
    return lines


def main(argv: list[str]) -> str:
    args = plot.parse_key_values(argv, DEFAULTS, "summarize.py")
    root, every = Path(args["root"]), int(args["every"])
    if every < 1:
        raise SystemExit(f"summarize.py: every: expected >= 1, got {every}")
    tables = iteration_table(root, args["metrics"].split(","), every)
    if not tables:
        raise SystemExit(f"summarize.py: no run under {root} logged any of {args['metrics']!r}")
    evaluations = evaluation_lines(root)
    out = []
    for name, lines in tables.items():
        out += [f"### {name}", "", *lines, ""]
        group = name.rsplit(" (", 1)[0]
        if group in evaluations:
            out += [evaluations[group], ""]
    return "\n".join(out)


if __name__ == "__main__":
    print(main(sys.argv[1:]))
