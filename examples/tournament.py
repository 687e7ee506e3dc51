"""Ants Sumo tournament: every checkpoint (side) against every other, a table, a heat-map, a video.

Run it as::

    python examples/tournament.py checkpoints=a.pt,b.pt,c.pt:1 episodes=20 out=outputs/tournament
    python examples/tournament.py checkpoints=a.pt,b.pt episodes=10 out=outputs/t video=true

``checkpoints=`` lists ``examples/train_sumo.py`` checkpoints; ``path`` plays that run's
side 0, ``path:1`` its side 1 (e.g. the ``plain`` side of an ``equievo`` vs ``plain``
run). Every ordered pair plays ``episodes`` matches with mean actions
(``equievo.matches.play_matches``; the row player is agent 0), so two checkpoints give
the win / lose / draw rates of one against the other. Written into ``out``:
``tournament.json`` (matrices of win, lose, draw rates and mean lengths),
``tournament.md`` (the table) and ``tournament.png`` (heat-map of win - lose), and with
``video=true`` ``match.mp4`` (or ``.gif``): the first two players' first match
(``record_match``; needs a working MuJoCo GL backend, e.g. ``MUJOCO_GL=egl``).
The arena (task fields, seed ``seed=``, default 12345) is the first checkpoint's config.
"""

from __future__ import annotations

import json
import logging
import sys
from pathlib import Path

import torch
from utils_train import make_env

from equievo.configs import config_from_dict
from equievo.evaluation import save_video
from equievo.matches import record_match
from equievo.tournament import fixed_design, load_player, run_tournament, write_results
from equievo.utils.cli import help_text, parse_key_values, wants_help

log = logging.getLogger("equievo.tournament")

USAGE = "usage: tournament.py checkpoints=a.pt,b.pt[:1],... [episodes=N] [out=DIR] [video=true] [seed=S] [envs=B]"


#: key -> (default, one-line help); ``--help`` lists them.
ARGUMENTS = {
    "checkpoints": ("", "comma-separated train_sumo.py checkpoints (required); path:1 plays that run's side 1"),
    "episodes": ("10", "matches per ordered pair (mean actions; the row player is agent 0)"),
    "out": ("outputs/tournament", "output directory (tournament.json, .md, .png, match video)"),
    "video": ("false", "film the first two players' first match (needs a MuJoCo GL backend)"),
    "seed": ("12345", "seed of the arena"),
    "envs": ("0", "arenas stepped at once per pair (0: min(episodes, 16))"),
}


def parse_args(argv: list[str]) -> dict:
    """``key=value`` arguments with their defaults; ``--help`` prints every key and exits."""
    if wants_help(argv):
        print(help_text(USAGE, ARGUMENTS, __doc__))
        raise SystemExit(0)
    args = parse_key_values(argv, ARGUMENTS, "tournament.py")
    if not args["checkpoints"]:
        raise SystemExit(USAGE)
    return args


def main(argv: list[str]) -> dict:
    args = parse_args(argv)
    specs = [s for s in args["checkpoints"].split(",") if s]
    episodes, seed = int(args["episodes"]), int(args["seed"])
    players = [load_player(spec) for spec in specs]  # equievo.load_policy: the checkpoint's own sizes
    cfg = config_from_dict(players[0].config)
    torch.set_num_threads(cfg.collector.torch_threads)  # as in training: small tensors, 1 thread is fastest
    num_envs = int(args["envs"]) or min(episodes, 16)

    def arena(evolve: bool):
        return make_env(cfg, num_envs, seed, evolve)

    result = run_tournament(players, arena, episodes)
    paths = {k: str(v) for k, v in write_results(result, args["out"]).items()}
    if args["video"].lower() in ("1", "true", "yes"):
        a, b = players[0], players[1 % len(players)]
        evolve = a.evolves or b.evolves
        env = make_env(cfg, 1, seed, evolve)
        try:
            frames, match = record_match(
                env, fixed_design(a.actor, a.evolves or not evolve), fixed_design(b.actor, b.evolves or not evolve)
            )
            paths["video"] = str(save_video(frames, Path(args["out"]) / "match.mp4"))
            paths["video_outcome"] = match
        except Exception as error:  # rendering needs a GL backend; the tables stand without it
            log.warning("no video: rendering failed (%s: %s); set MUJOCO_GL=egl or osmesa", type(error).__name__, error)
        finally:
            env.close()
    log.info("tournament written: %s", paths)
    return {"result": result, "paths": paths}


if __name__ == "__main__":
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    out = main(sys.argv[1:])
    print(Path(out["paths"]["markdown"]).read_text())
    print(json.dumps(out["paths"], indent=2))
