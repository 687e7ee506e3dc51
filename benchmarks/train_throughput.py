"""Training throughput of each method: collection, PPO update, whole iteration.

Usage::

    python benchmarks/train_throughput.py            # B=64 envs, 64 steps per env, ant navigation
    python benchmarks/train_throughput.py --quick    # smoke size

For every method (plain, equi, evo, equievo) it builds the env and networks exactly as
``examples/train.py`` does, then measures, interleaving the methods over ``--rounds``
rounds and reporting medians:

- collection: frames per second of a TorchRL ``Collector`` batch (``B x T`` frames,
  policy sampling included);
- update: PPO samples per second (GAE, then one epoch of minibatches through
  ``ppo_update``: loss, backward, two optimiser steps);
- iteration: seconds for one collect-and-update iteration with the config's epochs.

Ratios are printed against the ``plain`` method and, for collection, against raw MuJoCo
stepping of the same fixed-ant models (``env_throughput.measure_raw``).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import torch
from torchrl.collectors import Collector

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "examples"))
sys.path.insert(0, str(ROOT / "benchmarks"))

import env_throughput  # noqa: E402
import train  # noqa: E402

from equievo.objectives import CoEvolutionPPOLoss, make_advantage_module, make_optimizers, ppo_update  # noqa: E402
from equievo.utils.config import make_config  # noqa: E402

METHODS = ("plain", "equi", "evo", "equievo")


class Pipeline:
    """One method's env, networks, loss and collector, as in ``examples/train.py``."""

    def __init__(self, method: str, args: argparse.Namespace):
        overrides = [f"method={method}", f"collector.num_envs={args.batch}",
                     f"collector.frames_per_batch={args.batch * args.steps}",
                     f"ppo.minibatch_size={min(args.minibatch, args.batch * args.steps)}",
                     f"task.max_control_steps={args.max_steps}", f"collector.num_threads={args.threads}"]
        self.cfg = make_config(overrides)
        self.env = train.make_env(self.cfg, args.batch, seed=0)
        self.actor, self.critic = train.make_networks(self.cfg, self.env)
        self.loss = CoEvolutionPPOLoss(self.actor, self.critic)
        self.gae = make_advantage_module(self.critic)
        self.optimizers = make_optimizers(self.actor, self.critic)
        self.collector = Collector(self.env, self.actor, frames_per_batch=args.batch * args.steps,
                                   total_frames=-1, reset_at_each_iter=True, auto_register_policy_transforms=False)
        self.iterator = iter(self.collector)
        self.minibatch = self.cfg.ppo.minibatch_size

    def collect(self):
        start = time.perf_counter()
        batch = next(self.iterator)
        return batch, time.perf_counter() - start

    def update(self, batch) -> float:
        start = time.perf_counter()
        with torch.no_grad():
            self.gae(batch)
        flat = batch.reshape(-1)
        for idx in torch.randperm(flat.numel()).split(self.minibatch):
            ppo_update(self.loss, flat[idx], self.optimizers)
        return time.perf_counter() - start

    def close(self):
        self.collector.shutdown()
        self.env.close()


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--batch", type=int, default=64, help="envs stepped together")
    parser.add_argument("--steps", type=int, default=64, help="time steps per env and batch")
    parser.add_argument("--max-steps", type=int, default=200, help="control steps per episode")
    parser.add_argument("--minibatch", type=int, default=2048)
    parser.add_argument("--epochs", type=int, default=10, help="epochs of the 'whole iteration' figure")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--threads", type=int, default=2, help="physics threads")
    parser.add_argument("--torch-threads", type=int, default=1)
    parser.add_argument("--methods", nargs="+", default=list(METHODS), choices=METHODS)
    parser.add_argument("--quick", action="store_true", help="tiny sizes (smoke test)")
    args = parser.parse_args(argv)
    if args.quick:
        args.batch, args.steps, args.max_steps, args.minibatch, args.rounds = 2, 8, 10, 8, 1
    return args


def main(argv: list[str] | None = None) -> dict[str, dict[str, float]]:
    args = parse_args(argv)
    torch.set_num_threads(args.torch_threads)
    pipelines = {m: Pipeline(m, args) for m in args.methods}
    times = {m: {"collect": [], "update": []} for m in args.methods}
    for m, p in pipelines.items():  # warm-up
        p.update(p.collect()[0])
    for _ in range(args.rounds):
        for m, p in pipelines.items():
            batch, collect_s = p.collect()
            times[m]["collect"].append(collect_s)
            times[m]["update"].append(p.update(batch))
    raw_env = train.make_env(make_config(["method=plain", f"collector.num_envs={args.batch}"]), args.batch, 0)
    raw_fps = env_throughput.measure_raw(raw_env.base_env, max(args.steps, 20), 5)
    raw_env.close()

    frames = args.batch * args.steps
    results = {}
    for m in args.methods:
        collect_s = statistics.median(times[m]["collect"])
        update_s = statistics.median(times[m]["update"])
        results[m] = {
            "collect_fps": frames / collect_s,
            "update_sps": frames / update_s,
            "iteration_s": collect_s + args.epochs * update_s,
        }
        pipelines[m].close()
    base = results.get("plain")
    print(f"B={args.batch}, T={args.steps}, minibatch {args.minibatch}, {args.threads} physics / "
          f"{args.torch_threads} torch threads, "
          f"median of {args.rounds} rounds; raw physics {raw_fps:.0f} control steps/s")
    print(f"{'method':10s} {'collect fps':>12s} {'/raw':>6s} {'update sps':>11s} {'iteration s':>12s}"
          f" {'collect/plain':>14s} {'update/plain':>13s} {'iter/plain':>11s}")
    for m, r in results.items():
        rel = (base["collect_fps"] / r["collect_fps"], base["update_sps"] / r["update_sps"],
               r["iteration_s"] / base["iteration_s"]) if base else (float("nan"),) * 3
        print(f"{m:10s} {r['collect_fps']:12.0f} {r['collect_fps'] / raw_fps:6.2f} {r['update_sps']:11.0f}"
              f" {r['iteration_s']:12.2f} {rel[0]:13.2f}x {rel[1]:12.2f}x {rel[2]:10.2f}x")
    results["raw_fps"] = {"control_steps_per_s": raw_fps}
    return results


if __name__ == "__main__":
    main()
