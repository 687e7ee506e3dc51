"""Plot training curves of a run store: one panel per task, mean and sample std over seeds.

Run it as::

    python examples/plot.py root=outputs metric=train/episode_return out=curves.png
    python examples/plot.py root=docs/runs/standard,docs/runs/standard_equievo x=wall smooth=3

Runs are grouped by task and every config value that differs between them except the
seed (``equievo.analysis.grouping``: two presets are two groups; a seed found twice is
counted once and reported); each group's seeds are interpolated onto one shared axis
(frames, or the wall-clock time of training) and drawn as the mean with a band of one
sample standard deviation over seeds. The figure is written as PNG and PDF.
``python examples/plot.py --help`` lists the keys.
"""

from __future__ import annotations

import logging
import sys
from pathlib import Path

from equievo.analysis import group_runs, load_runs
from equievo.analysis.figures import plot_groups
from equievo.analysis.runs import AXES
from equievo.utils.cli import help_text, parse_key_values, wants_help

ARGUMENTS = {
    "root": ("outputs", "run store(s): a directory of run directories, or several separated by commas"),
    "metric": ("train/episode_return", "the logged metric (scalars/<metric>.csv) to draw"),
    "x": ("frames", f"x axis, one of {list(AXES)} (wall: training wall-clock time, collect + update)"),
    "smooth": ("0", "trailing moving average over this many iterations before averaging seeds (0: off)"),
    "title": ("", "figure title"),
    "out": ("", "figure path; .png and .pdf are written (default <first root>/<metric>.png)"),
}
USAGE = "usage: plot.py [key=value ...]"


def roots(text: str) -> list[Path]:
    """The comma-separated run stores."""
    return [Path(r) for r in text.split(",") if r]


def main(argv: list[str]) -> list[Path]:
    if wants_help(argv):
        print(help_text(USAGE, ARGUMENTS, __doc__))
        raise SystemExit(0)
    args = parse_key_values(argv, ARGUMENTS, "plot.py")
    if args["x"] not in AXES:
        raise SystemExit(f"plot.py: x: expected one of {list(AXES)}, got {args['x']!r}")
    stores = roots(args["root"])
    groups = group_runs(load_runs(stores))
    out = Path(args["out"]) if args["out"] else stores[0] / (args["metric"].replace("/", "_") + ".png")
    try:
        return plot_groups(groups, args["metric"], out, axis=args["x"], window=int(args["smooth"]), title=args["title"])
    except ValueError as error:
        raise SystemExit(f"plot.py: {error} (root={args['root']})") from None


if __name__ == "__main__":
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    print("\n".join(map(str, main(sys.argv[1:]))))
