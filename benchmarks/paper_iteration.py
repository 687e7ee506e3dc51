"""One real paper-scale training iteration, timed end to end, per method.

Usage::

    python benchmarks/paper_iteration.py                    # 50,000 frames, equievo and plain
    python benchmarks/paper_iteration.py --frames 400 --envs 4 --epochs 1   # smoke size

Builds each method as ``examples/train.py`` does with ``preset=paper`` (Ant Navigation,
40 envs (T = 1250 >= 1000 control + 6 design steps, as ``preset=paper``), 1000 control steps
per episode, minibatch 2048, 10 epochs), then runs one
iteration: collect ``--frames`` frames with the method's own policy, GAE, ``--epochs``
epochs of PPO minibatches, and the normaliser updates. Prints the wall time of each
part, the equievo iteration's ratio to the paper code's iteration on this machine
(``PAPER_CODE_S``, about 690 s: float64, 1 thread, see issue 9) and to plain's
iteration in the same run.

Also prints what each method's batch held, since the collection times compare different
work: the episodes that ended in it, their mean control length, and the share of frames
in the design stages (every new episode of an evolving method designs and compiles a new
body; with untrained policies equievo's bodies fall several times sooner than plain's ant).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import torch

from equievo import keys
from equievo.episode import Stage

sys.path.insert(0, str(Path(__file__).resolve().parent))

from train_throughput import Pipeline  # noqa: E402

#: Seconds of one paper-scale Ant Navigation iteration of the paper's own code here.
PAPER_CODE_S = 690.0


def episode_structure(batch) -> dict[str, float]:
    """What a collected ``[B, T]`` batch held: ``episodes`` ended in it, their ``mean_length``
    (control steps; NaN if none ended) and ``design_share``, the fraction of its frames in a
    design stage."""
    done = batch["next", "done"].reshape(-1)
    lengths = batch["next", *keys.CONTROL_STEPS].reshape(-1)[done].double()
    design = batch[keys.STAGE].reshape(-1) != int(Stage.CONTROL)
    return {
        "episodes": float(done.sum()),
        "mean_length": float(lengths.mean()) if lengths.numel() else float("nan"),
        "design_share": float(design.double().mean()),
    }


def run_iteration(method: str, args: argparse.Namespace) -> dict[str, float]:
    """Builds one method's pipeline and times one iteration; returns seconds per part."""
    steps = args.frames // args.envs
    pipe = Pipeline(method, args.envs, steps, args.minibatch, args.max_steps, args.threads, ("preset=paper",))
    try:
        start = time.perf_counter()
        batch, collect_s = pipe.collect(args.collect_threads)
        gae_s = pipe.advantage(batch, args.update_threads)
        update_s = pipe.update(batch, args.epochs, args.update_threads, critic_thread=args.critic_thread)
        flat = batch.reshape(-1)
        with torch.no_grad():
            pipe.actor.update_normalizer(flat)
            pipe.critic.update_normalizer(flat)
        total_s = time.perf_counter() - start
    finally:
        pipe.close()
    return {
        **episode_structure(batch),
        "frames": float(batch.numel()),
        "collect_s": collect_s,
        "gae_s": gae_s,
        "update_s": update_s,
        "iteration_s": total_s,
    }


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=50_000, help="frames collected (a multiple of --envs)")
    parser.add_argument("--envs", type=int, default=40, help="envs (preset=paper: 40, whole episodes per batch)")
    parser.add_argument("--max-steps", type=int, default=None, help="control steps per episode (default: paper's)")
    parser.add_argument("--minibatch", type=int, default=2048)
    parser.add_argument("--epochs", type=int, default=10)
    parser.add_argument("--threads", type=int, default=2, help="physics threads")
    parser.add_argument("--collect-threads", type=int, default=1, help="torch threads during collection")
    parser.add_argument("--update-threads", type=int, default=2, help="torch threads of GAE and the update")
    parser.add_argument("--methods", nargs="+", default=["equievo", "plain"], choices=["plain", "equievo"])
    parser.add_argument(
        "--critic-thread",
        action="store_true",
        help="update with ppo_update(critic_thread=True): the critic's term in a worker thread",
    )
    args = parser.parse_args(argv)
    if args.frames % args.envs:
        parser.error(f"--frames: expected a multiple of --envs ({args.envs}), got {args.frames}")
    return args


def main(argv: list[str] | None = None) -> dict[str, dict[str, float]]:
    """Runs the iterations and prints the table; returns ``{method: seconds per part}``."""
    args = parse_args(argv)
    threads_before = torch.get_num_threads()
    try:
        results = {m: run_iteration(m, args) for m in args.methods}
    finally:
        torch.set_num_threads(threads_before)
    print(
        f"one iteration: {args.frames} frames ({args.envs} envs), GAE, {args.epochs} epochs of minibatch "
        f"{min(args.minibatch, args.frames)}; physics {args.threads} threads, collection "
        f"{args.collect_threads} / update {args.update_threads} torch thread(s)"
        + ("; the critic's term in a worker thread" if args.critic_thread else "")
    )
    print(f"{'method':10s} {'collect s':>10s} {'fps':>7s} {'GAE s':>7s} {'update s':>9s} {'iteration s':>12s}")
    for m, r in results.items():
        print(
            f"{m:10s} {r['collect_s']:10.1f} {r['frames'] / r['collect_s']:7.0f} {r['gae_s']:7.1f}"
            f" {r['update_s']:9.1f} {r['iteration_s']:12.1f}"
        )
    print(f"{'method':10s} {'episodes ended':>15s} {'mean control steps':>19s} {'design frames':>14s}")
    for m, r in results.items():
        print(f"{m:10s} {r['episodes']:15.0f} {r['mean_length']:19.1f} {r['design_share']:13.1%}")
    if "equievo" in results:
        eq = results["equievo"]["iteration_s"]
        scale = 50_000 / args.frames
        print(
            f"equievo / paper code ({PAPER_CODE_S:.0f} s): {eq / PAPER_CODE_S:.3f}x"
            + ("" if scale == 1 else f" (this run has {args.frames} frames, not 50,000)")
        )
        if "plain" in results:
            print(f"equievo / plain: {eq / results['plain']['iteration_s']:.2f}x")
    return results


if __name__ == "__main__":
    main()
