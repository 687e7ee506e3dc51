"""Regenerate every figure of docs/results.md (and the claims table) from the logs in docs/runs/.

Run it as::

    python examples/figures.py                       # or: make figures
    python examples/figures.py root=docs/runs out=docs/figures smooth=0

Draws each figure of :data:`FIGURES` from its run stores with ``equievo.analysis`` (the
grouping, axis and aggregate of ``plot.py``: mean and sample std over seeds, PNG and PDF),
the Ants Sumo tournament heat-map from its ``tournament.json``, and runs
``experiments.py report all`` on the suite's store (its tables, ``claims.md`` and curves).
Not redrawn, because docs/runs/ does not hold what they need: ``fig10_morphology.png``
(the runs' checkpoints) and ``ray_scaling.png`` (a benchmark, not a training log).
"""

from __future__ import annotations

import json
import logging
import sys
from pathlib import Path

from equievo.analysis import group_runs, load_runs
from equievo.analysis.figures import output_paths, plot_groups
from equievo.tournament import heatmap
from equievo.utils.cli import help_text, parse_key_values, wants_help

#: figure name -> (run stores under root, metric, x axis, title).
FIGURES = {
    "standard_episode_return": (["standard"], "train/episode_return", "frames", "standard preset, 737,280 frames"),
    "standard_episode_length": (["standard"], "train/episode_length", "frames", "standard preset, 737,280 frames"),
    "standard_both_episode_return": (
        ["standard", "standard_equievo"],
        "train/episode_return",
        "frames",
        "standard preset, 737,280 frames",
    ),
    "standard_both_episode_length": (
        ["standard", "standard_equievo"],
        "train/episode_length",
        "frames",
        "standard preset, 737,280 frames",
    ),
    "standard_both_episode_return_wall": (
        ["standard", "standard_equievo"],
        "train/episode_return",
        "wall",
        "standard preset, against training time (shared 2-core machine)",
    ),
    "humanoid_quick_episode_length": (["quick_humanoid"], "train/episode_length", "frames", "quick preset"),
}
#: The experiment suite's store, under root.
SUITE_STORE = "experiments_quick"
#: The tournament drawn as ``sumo_quick_tournament``.
TOURNAMENT = "quick_sumo/tournament.json"
ARGUMENTS = {
    "root": ("docs/runs", "the directory holding the run stores named in FIGURES"),
    "out": ("docs/figures", "where the figures go (PNG and PDF)"),
    "smooth": ("0", "trailing moving average over this many iterations (0: off)"),
}


def main(argv: list[str]) -> list[Path]:
    if wants_help(argv):
        print(help_text("usage: figures.py [key=value ...]", ARGUMENTS, __doc__))
        raise SystemExit(0)
    args = parse_key_values(argv, ARGUMENTS, "figures.py")
    root, out = Path(args["root"]), Path(args["out"])
    written = []
    for name, (stores, metric, axis, title) in FIGURES.items():
        groups = group_runs(load_runs([root / s for s in stores]))
        written += plot_groups(groups, metric, out / f"{name}.png", axis=axis, window=int(args["smooth"]), title=title)
    tournament = json.loads((root / TOURNAMENT).read_text())
    written.append(heatmap(tournament, output_paths(out / "sumo_quick_tournament.png")[0]))
    import experiments  # examples/experiments.py

    report = experiments.main(
        ["report", "all", f"store={root / SUITE_STORE}", f"out={out}", f"smooth={args['smooth']}"]
    )
    return written + [Path(line) for line in report.splitlines() if ": " not in line]


if __name__ == "__main__":
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    print("\n".join(map(str, main(sys.argv[1:]))))
