"""Training throughput of each method: collection, GAE, PPO epochs, whole iteration.

Usage::

    python benchmarks/train_throughput.py            # B=64 envs, T=64 steps, minibatch 2048, 10 epochs
    python benchmarks/train_throughput.py --quick    # smoke size

For every method (default: plain and equievo) it builds the env and networks exactly as
``examples/train.py`` does, then, interleaving the methods over ``--rounds`` rounds
(medians reported), times one training iteration the way training runs it:

- collect: one TorchRL ``Collector`` batch of ``B x T`` frames (policy sampling
  included) on ``--collect-threads`` torch threads (the physics keeps its own
  ``--threads`` threads);
- GAE: one critic pass over the batch and its ``"next"`` observations (once per
  iteration, as in training);
- update: ``--epochs`` epochs of minibatches through ``ppo_update`` (loss, backward,
  two optimiser steps);
- iteration: collect + GAE + update.

GAE and the update are timed once per count in ``--update-threads`` (torch intra-op
threads, set after collection), so the thread split is measured, not assumed; the
iteration is reported for each. Ratios are against ``plain`` in the same run.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "examples"))
sys.path.insert(0, str(ROOT / "benchmarks"))

import env_throughput  # noqa: E402
import train  # noqa: E402

from equievo.configs import make_config  # noqa: E402
from equievo.objectives import ppo_update  # noqa: E402
from equievo.utils.allocator import keep_freed_memory  # noqa: E402

METHODS = ("plain", "equi", "evo", "equievo")


class Pipeline:
    """One method's env, networks, loss, GAE and collector, built as in ``examples/train.py``.

    Args:
        method: config method name.
        num_envs: ``B``. steps: ``T`` per env and batch.
        minibatch: PPO minibatch size. max_steps: control steps per episode (``None``:
        the config's). physics_threads: MuJoCo threads of the env. extra: config
        overrides applied first (e.g. a preset).
    """

    def __init__(
        self,
        method: str,
        num_envs: int,
        steps: int,
        minibatch: int,
        max_steps: int | None,
        physics_threads: int,
        extra: tuple[str, ...] = (),
    ):
        frames = num_envs * steps
        overrides = [
            *extra,
            f"method={method}",
            f"collector.num_envs={num_envs}",
            f"collector.frames_per_batch={frames}",
            f"ppo.minibatch_size={min(minibatch, frames)}",
            f"collector.num_threads={physics_threads}",
        ]
        if max_steps is not None:
            overrides.append(f"task.max_control_steps={max_steps}")
        self.cfg = make_config(overrides)
        # Seeded as the training scripts seed (utils_train.configure_torch): the same networks and
        # samples every run, so the episodes, and with them the design stages, repeat too.
        torch.manual_seed(self.cfg.seed)
        if self.cfg.ppo.keep_freed_memory:  # as the training scripts do
            keep_freed_memory()
        self.env = train.make_env(self.cfg, num_envs, seed=0)
        self.actor, self.critic = train.make_networks(self.cfg, self.env)
        self.loss, self.gae, self.optimizers = train.make_objective(self.cfg, self.actor, self.critic)
        self.collector = train.make_collector(self.cfg, self.env, self.actor, iterations=1_000_000)
        self.iterator = iter(self.collector)
        self.minibatch = self.cfg.ppo.minibatch_size

    def collect(self, torch_threads: int):
        """One collector batch; returns ``(batch, seconds)``."""
        torch.set_num_threads(torch_threads)
        start = time.perf_counter()
        batch = next(self.iterator)
        return batch, time.perf_counter() - start

    def advantage(self, batch, torch_threads: int) -> float:
        """GAE over the batch (writes the advantage); returns seconds."""
        torch.set_num_threads(torch_threads)
        start = time.perf_counter()
        with torch.no_grad():
            self.gae(batch)
        return time.perf_counter() - start

    def update(self, batch, epochs: int, torch_threads: int, critic_thread: bool = False) -> float:
        """``epochs`` epochs of PPO minibatches on a batch with advantages; returns seconds
        (``critic_thread``: ``ppo_update``'s critic term in a worker thread)."""
        torch.set_num_threads(torch_threads)
        start = time.perf_counter()
        flat = batch.reshape(-1)
        for _ in range(epochs):
            for idx in torch.randperm(flat.numel()).split(self.minibatch):
                ppo_update(
                    self.loss, flat[idx], self.optimizers, self.cfg.ppo.max_grad_norm, critic_thread=critic_thread
                )
        return time.perf_counter() - start

    def close(self):
        self.collector.shutdown()
        self.env.close()


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--batch", type=int, default=64, help="envs stepped together (B)")
    parser.add_argument("--steps", type=int, default=64, help="time steps per env and batch (T)")
    parser.add_argument("--max-steps", type=int, default=200, help="control steps per episode")
    parser.add_argument("--minibatch", type=int, default=2048)
    parser.add_argument("--epochs", type=int, default=10, help="PPO epochs per iteration")
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--threads", type=int, default=2, help="physics threads")
    parser.add_argument("--collect-threads", type=int, default=1, help="torch threads during collection")
    parser.add_argument(
        "--update-threads",
        type=int,
        nargs="+",
        default=[1, 2],
        help="torch thread counts GAE and the update are timed with",
    )
    parser.add_argument("--methods", nargs="+", default=["plain", "equievo"], choices=METHODS)
    parser.add_argument("--quick", action="store_true", help="tiny sizes (smoke test)")
    args = parser.parse_args(argv)
    if args.quick:
        args.batch, args.steps, args.max_steps, args.minibatch, args.rounds, args.epochs = 2, 8, 10, 8, 1, 2
    return args


def main(argv: list[str] | None = None) -> dict[str, dict[str, float]]:
    """Runs the benchmark and prints the table.

    Returns:
        ``{method: {"collect_s", "collect_fps", "gae_s@t", "update_s@t", "iteration_s@t",
        "update_sps@t", "iteration_s", ...}}`` (``t`` each update thread count;
        ``iteration_s`` for the fastest), ``"raw_fps"`` (raw MuJoCo stepping) and
        ``"threads"`` (the split used).
    """
    args = parse_args(argv)
    threads_before = torch.get_num_threads()
    pipelines = {
        m: Pipeline(m, args.batch, args.steps, args.minibatch, args.max_steps, args.threads) for m in args.methods
    }
    frames = args.batch * args.steps
    times = {m: {} for m in args.methods}
    for p in pipelines.values():  # warm-up
        batch, _ = p.collect(args.collect_threads)
        p.advantage(batch, args.update_threads[0])
        p.update(batch, 1, args.update_threads[0])
    for _ in range(args.rounds):
        for m, p in pipelines.items():
            batch, collect_s = p.collect(args.collect_threads)
            times[m].setdefault("collect_s", []).append(collect_s)
            for t in args.update_threads:
                times[m].setdefault(f"gae_s@{t}", []).append(p.advantage(batch, t))
                times[m].setdefault(f"update_s@{t}", []).append(p.update(batch, args.epochs, t))
    torch.set_num_threads(threads_before)
    for p in pipelines.values():
        p.close()
    raw_env = train.make_env(
        make_config(
            [
                "method=plain",
                f"collector.num_envs={args.batch}",
                f"collector.frames_per_batch={args.batch}",
                "ppo.minibatch_size=1",
            ]
        ),
        args.batch,
        0,
    )
    raw_fps = env_throughput.measure_raw(raw_env.base_env, max(args.steps, 20), 5)
    raw_env.close()

    results: dict[str, dict[str, float]] = {}
    for m in args.methods:
        r = {k: statistics.median(v) for k, v in times[m].items()}
        r["collect_fps"] = frames / r["collect_s"]
        r["collect_vs_raw"] = r["collect_fps"] / raw_fps
        for t in args.update_threads:
            r[f"iteration_s@{t}"] = r["collect_s"] + r[f"gae_s@{t}"] + r[f"update_s@{t}"]
            r[f"update_sps@{t}"] = args.epochs * frames / r[f"update_s@{t}"]
        r["iteration_s"] = min(r[f"iteration_s@{t}"] for t in args.update_threads)
        results[m] = r
    base = results.get("plain")
    print(
        f"B={args.batch}, T={args.steps} ({frames} frames), minibatch {min(args.minibatch, frames)}, "
        f"{args.epochs} epochs, median of {args.rounds} rounds; raw physics {raw_fps:.0f} control steps/s"
    )
    print(
        f"thread split: physics {args.threads} threads, collection {args.collect_threads} torch thread(s), "
        f"GAE + update {' / '.join(map(str, args.update_threads))} torch thread(s) (each timed)"
    )
    header = (
        f"{'method':10s} {'upd thr':>7s} {'collect s':>10s} {'fps':>7s} {'GAE s':>7s} {'update s':>9s}"
        f" {'samples/s':>10s} {'iteration s':>12s} {'iter/plain':>11s}"
    )
    print(header)
    for m, r in results.items():
        for t in args.update_threads:
            ratio = r[f"iteration_s@{t}"] / base[f"iteration_s@{t}"] if base else float("nan")
            print(
                f"{m:10s} {t:7d} {r['collect_s']:10.2f} {r['collect_fps']:7.0f} {r[f'gae_s@{t}']:7.2f}"
                f" {r[f'update_s@{t}']:9.2f} {r[f'update_sps@{t}']:10.0f} {r[f'iteration_s@{t}']:12.2f}"
                f" {ratio:10.2f}x"
            )
    if base:
        for m, r in results.items():
            if m != "plain":
                print(f"{m}/plain, best thread count each: {r['iteration_s'] / base['iteration_s']:.2f}x")
    results["raw_fps"] = {"control_steps_per_s": raw_fps}
    results["threads"] = {"physics": args.threads, "collect": args.collect_threads, "update": list(args.update_threads)}
    return results


if __name__ == "__main__":
    main()
