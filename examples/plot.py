"""Plot training curves, mean and standard deviation across seeds, from the CSV logs.

Run it as::

    python examples/plot.py root=outputs metric=train/episode_return out=curves.png

Arguments (``key=value``):
    root: directory holding run directories written by ``train.py``. Default ``outputs``.
    metric: the logged metric to plot (``scalars/<metric>.csv``). Default
        ``train/episode_return``.
    out: the PNG to write. Default ``<root>/<metric with / as _>.png``.

Runs are grouped by ``<task>/<method>`` plus any ablation switch that differs from
the method's default (read from each run's ``config.json``); each group's seeds are
aligned on the iteration index and drawn as mean +- standard deviation against the
frames collected.
"""

from __future__ import annotations

import csv
import json
import sys
from collections import defaultdict
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

DEFAULTS = {"root": "outputs", "metric": "train/episode_return", "out": ""}


def read_series(path: Path) -> dict[int, float]:
    """``step -> value`` from a torchrl CSV log (the last value wins for a repeated step)."""
    series: dict[int, float] = {}
    with path.open() as f:
        for row in csv.reader(f):
            if len(row) >= 2:
                series[int(float(row[0]))] = float(row[1])
    return series


def group_name(config: dict) -> str:
    """``task/method`` plus the ablation switches that are on."""
    m = config["method"]
    tags = [f"frame={m['frame']}"] if m["frame"] not in ("learned", "none") else []
    tags += [k for k in ("equi_actor_only", "equi_critic_only", "jsmlp") if m.get(k)]
    if config["task"].get("forward_reward_weight"):
        tags.append("forward")
    return f"{config['task']['name']}/{m['name']}" + (f" ({', '.join(tags)})" if tags else "")


def run_curve(run: Path, metric: str) -> tuple[np.ndarray, np.ndarray] | None:
    """``(frames, values)`` of one run directory's ``metric``; ``None`` if it did not log it."""
    values_path = run / "scalars" / f"{metric}.csv"
    frames_path = run / "scalars" / "time" / "frames.csv"
    if not values_path.exists():
        return None
    values = read_series(values_path)
    frames = read_series(frames_path) if frames_path.exists() else {}
    steps = sorted(values)
    x = np.array([frames.get(s, s) for s in steps], dtype=float)
    return x, np.array([values[s] for s in steps])


def collect(root: Path, metric: str) -> dict[str, list[tuple[np.ndarray, np.ndarray]]]:
    """Group name -> one ``(frames, values)`` pair per run that logged ``metric``."""
    groups: dict[str, list] = defaultdict(list)
    for config_path in sorted(root.glob("*/config.json")):
        curve = run_curve(config_path.parent, metric)
        if curve is not None:
            groups[group_name(json.loads(config_path.read_text()))].append(curve)
    return groups


def plot(groups: dict, metric: str, out: Path, title: str = "") -> Path:
    """Draws mean +- std per group (runs truncated to the shortest) and saves a PNG."""
    fig, ax = plt.subplots(figsize=(7, 4.5))
    if title:
        ax.set_title(title)
    for name, runs in groups.items():
        length = min(len(v) for _, v in runs)
        x = runs[0][0][:length]
        ys = np.stack([v[:length] for _, v in runs])
        mean, std = ys.mean(0), ys.std(0)
        ax.plot(x, mean, label=f"{name} (n={len(runs)})")
        ax.fill_between(x, mean - std, mean + std, alpha=0.25)
    ax.set_xlabel("frames")
    ax.set_ylabel(metric)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out


def parse_key_values(argv: list[str], defaults: dict[str, str], script: str) -> dict[str, str]:
    """``key=value`` arguments over ``defaults``; an unknown key or a bare word exits naming it."""
    args = dict(defaults)
    for item in argv:
        key, sep, value = item.partition("=")
        if not sep or key not in defaults:
            raise SystemExit(f"{script}: unknown argument {item!r}; expected key=value with key in {sorted(defaults)}")
        args[key] = value
    return args


def main(argv: list[str]) -> Path:
    args = parse_key_values(argv, DEFAULTS, "plot.py")
    root = Path(args["root"])
    groups = collect(root, args["metric"])
    if not groups:
        raise SystemExit(f"plot.py: no run under {root} logged {args['metric']!r}")
    out = Path(args["out"]) if args["out"] else root / (args["metric"].replace("/", "_") + ".png")
    return plot(groups, args["metric"], out)


if __name__ == "__main__":
    print(main(sys.argv[1:]))
