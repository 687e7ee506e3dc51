"""Evaluate a checkpoint: returns as JSON, a video, pictures and the MJCF of the evolved body.

Run it as::

    python examples/evaluate.py checkpoint=outputs/<run>/checkpoints/last.pt
    python examples/evaluate.py checkpoint=... episodes=10 video=false

Arguments (``key=value``):
    checkpoint: the checkpoint written by ``train.py`` (required). An Ants Sumo
        checkpoint (``train_sumo.py``) is handed to ``tournament.py``: its side 0 and
        side 1 play each other (win / lose / draw table, heat-map, video).
    episodes: deterministic (mean-action) evaluation episodes. Default 10.
    seed: seed of the evaluation envs. Default 12345.
    video: also film one episode (design stages, then control). Default true.
    out: output directory. Default: ``<run dir>/eval`` next to the checkpoints.
    hold_frames: video frames each design step is shown for. Default 15 (0.5 s at 30 fps).
    view: the video's control view: ``both`` (the tracking camera beside a camera that
        keeps body and goal in view), ``goal`` or ``track``. Default both.

Writes into ``out``: ``eval.json`` (mean and standard deviation of return and goals
reached, and every episode), ``episode.mp4`` (or ``.gif`` without an MP4 writer),
``design_step_XX.png`` (the body after each design step), ``morphology.png`` (the body
that was controlled) and ``morphology.xml`` (its MJCF, loadable in plain MuJoCo).
"""

from __future__ import annotations

import json
import logging
import sys
from pathlib import Path

import imageio.v2 as imageio
from tournament import main as tournament
from utils_train import make_env

from equievo import keys
from equievo.configs import config_from_dict
from equievo.envs import Morphology
from equievo.evaluation import DESIGN_HOLD_FRAMES, evaluate_policy, record_episode, save_video
from equievo.policy_loading import load_policy
from equievo.utils.checkpoint import load_checkpoint
from equievo.utils.cli import help_text, parse_key_values, wants_help

log = logging.getLogger("equievo.evaluate")

#: key -> (default, one-line help); ``--help`` lists them.
ARGUMENTS = {
    "checkpoint": ("", "the checkpoint written by train.py (required; a train_sumo.py one plays its two sides)"),
    "episodes": ("10", "deterministic (mean-action) evaluation episodes"),
    "seed": ("12345", "seed of the evaluation envs"),
    "video": ("true", "also film one episode (design stages, then control)"),
    "out": ("", "output directory (default <run dir>/eval, next to the checkpoints)"),
    "hold_frames": (str(DESIGN_HOLD_FRAMES), "video frames each design step is shown for (at 30 fps)"),
    "view": ("both", "control view of the video: both (tracking | body and goal), goal or track"),
}
DEFAULTS = {k: d for k, (d, _) in ARGUMENTS.items()}
USAGE = "usage: evaluate.py checkpoint=<path> [key=value ...]"


def parse(argv: list[str]) -> dict[str, str]:
    """``key=value`` arguments over :data:`DEFAULTS`; unknown keys are an error; ``--help``
    prints every key and exits."""
    if wants_help(argv):
        print(help_text(USAGE, ARGUMENTS, __doc__))
        raise SystemExit(0)
    args = parse_key_values(argv, ARGUMENTS, "evaluate.py")
    if not args["checkpoint"]:
        raise SystemExit("evaluate.py: checkpoint=<path> is required")
    return args


def main(argv: list[str]) -> dict:
    args = parse(argv)
    ckpt_path = Path(args["checkpoint"])
    checkpoint = load_checkpoint(ckpt_path, required=("config", "iteration"))
    cfg = config_from_dict(checkpoint["config"])
    out = Path(args["out"]) if args["out"] else ckpt_path.parent.parent / "eval"
    out.mkdir(parents=True, exist_ok=True)
    if "actors" in checkpoint:  # a train_sumo.py checkpoint: its two sides play (examples/tournament.py)
        return tournament(
            [
                f"checkpoints={ckpt_path},{ckpt_path}:1",
                f"episodes={args['episodes']}",
                f"seed={args['seed']}",
                f"video={args['video']}",
                f"out={out}",
            ]
        )

    # ---- the trained actor, rebuilt from the checkpoint's config (equievo.load_policy) --------
    env = make_env(cfg, int(args["episodes"]), int(args["seed"]))
    actor = load_policy(checkpoint, env=env).actor

    # ---- deterministic returns -------------------------------------------------------
    result = evaluate_policy(env, actor)
    result.update(checkpoint=str(ckpt_path), iteration=checkpoint["iteration"], run=cfg.run_name)
    (out / "eval.json").write_text(json.dumps(result, indent=2))
    log.info("return %.1f +- %.1f over %d episodes", result["return_mean"], result["return_std"], result["episodes"])
    env.close()

    # ---- one filmed episode: design steps grow the body, then control ------------------
    if args["video"].lower() in ("1", "true", "yes"):
        film_env = make_env(cfg, 1, int(args["seed"]))
        base = film_env.base_env

        def picture(td, step):
            image = base.render_morphology(td[keys.MORPHOLOGY][0], width=480, height=360)
            imageio.imwrite(out / f"design_step_{step:02d}.png", image)

        frames, last = record_episode(
            film_env, actor, on_design_step=picture, hold_frames=int(args["hold_frames"]), view=args["view"]
        )
        result["video"] = str(save_video(frames, out / "episode.mp4", fps=30))
        body = Morphology.from_tensordict(last[keys.MORPHOLOGY][0])
        imageio.imwrite(out / "morphology.png", base.render_morphology(body, width=480, height=360))
        (out / "morphology.xml").write_text(base.morphology_to_mjcf(0))
        result["morphology_nodes"] = body.num_nodes
        result["morphology_hinges"] = body.num_hinges
        film_env.close()
    (out / "eval.json").write_text(json.dumps(result, indent=2))
    return result


if __name__ == "__main__":
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    sys.path.insert(0, str(Path(__file__).parent))
    summary = main(sys.argv[1:])
    print(json.dumps({k: v for k, v in summary.items() if not isinstance(v, list)}, indent=2))
