"""Frames per second of the local collector and of Ray with 1, 2 and 4 workers.

Usage::

    python benchmarks/ray_scaling.py                       # 8 envs x 64 steps, 3 timed batches
    python benchmarks/ray_scaling.py --workers 1 2 4 --batches 5 --figure docs/figures/ray_scaling.png
    python benchmarks/ray_scaling.py --quick               # smoke size

Every setup collects the same batch (``--num-envs`` scenes x ``--steps`` steps, Ant
Navigation, EquiEvo with the design stages) as ``examples/train.py`` would
(``equievo.collectors.make_collector``): ``local`` in this process, ``ray-W`` with W
workers of ``num_envs / W`` scenes each (1 CPU each, one physics thread, one torch
thread everywhere). Two policies per setup: the EquiEvo actor of the ``quick`` preset's
sizes, and a random policy (uniform actions from the env's spec: the env's own cost).
One collector per setup serves both: the policy is a switch whose buffer says which
runs, and flipping it goes to the workers through the collector's weight push, as
training's updates do.

Per setup and policy: one warm-up batch, then ``--batches`` timed ones; the median
batch time gives frames/s, printed with its ratio to local. Also printed: the weight
push (``update_policy_weights_``), the start-up of each Ray collector, the overhead per
batch of Ray against local (``ray-1`` minus ``local``: the same work in one worker
process, plus transport and merging), and the single-process PPO update's samples/s
on the same batch (``ppo.epochs`` of the preset), which bounds a cluster (docs/scaling.md).
The machine is shared: compare ratios within one run only.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import torch
from torch import nn

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples"))

import train  # noqa: E402

from equievo import collectors  # noqa: E402
from equievo.configs import make_config  # noqa: E402
from equievo.utils.threads import intra_op_threads  # noqa: E402


class PolicyOrRandom(nn.Module):
    """The actor, or uniform random actions when the ``random`` buffer is set (the
    buffer travels with the weights, so one collector measures both)."""

    def __init__(self, actor: nn.Module, action_spec) -> None:
        super().__init__()
        self.actor = actor
        self.action_spec = action_spec  # one env's spec (unbatched)
        self.register_buffer("random", torch.zeros((), dtype=torch.bool))

    def forward(self, tensordict):
        if bool(self.random):
            return tensordict.update(self.action_spec.rand(tensordict.batch_size))
        return self.actor(tensordict)


def config(args: argparse.Namespace, kind: str, workers: int):
    return make_config(
        [
            "preset=quick",
            "method=equievo",
            f"collector.num_envs={args.num_envs}",
            f"collector.frames_per_batch={args.num_envs * args.steps}",
            "collector.num_threads=1",
            "collector.torch_threads=1",
            f"collector.kind={kind}",
            f"collector.workers={workers}",
            f"ppo.minibatch_size={min(2048, args.num_envs * args.steps)}",
        ]
    )


def measure(collector, policy: PolicyOrRandom, args: argparse.Namespace) -> dict:
    """Median batch time of each policy, and of the weight push."""
    out, it = {}, iter(collector)
    for mode in ("equievo", "random"):
        policy.random.fill_(mode == "random")
        pushes, batches = [], []
        for i in range(args.batches + 1):
            t0 = time.perf_counter()
            collector.update_policy_weights_()
            t1 = time.perf_counter()
            batch = next(it)
            t2 = time.perf_counter()
            if i:  # the first batch of a mode warms up
                pushes.append(t1 - t0)
                batches.append(t2 - t1)
        frames = batch.numel()
        out[mode] = {
            "batch_s": statistics.median(batches),
            "fps": frames / statistics.median(batches),
            "push_s": statistics.median(pushes),
            "frames": frames,
        }
    return out


def update_rate(cfg, actor, critic, batch) -> float:
    """Samples/s of the single-process update (GAE + ``ppo.epochs`` on ``ppo.update_threads``)."""
    loss_module, advantage, optimizers = train.make_objective(cfg, actor, critic)
    t0 = time.perf_counter()
    with intra_op_threads(cfg.ppo.update_threads):
        with torch.no_grad():
            advantage(batch)
        train.optimise(cfg, loss_module, optimizers, batch.reshape(-1))
    return batch.numel() / (time.perf_counter() - t0)


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--workers", type=int, nargs="+", default=[1, 2, 4])
    p.add_argument("--num-envs", type=int, default=8)
    p.add_argument("--steps", type=int, default=64, help="steps per env per batch (T)")
    p.add_argument("--batches", type=int, default=3)
    p.add_argument("--figure", type=Path, default=None)
    p.add_argument("--json", type=Path, default=None)
    p.add_argument("--quick", action="store_true", help="smoke size: 4 envs x 16 steps, 1 batch, 1-2 workers")
    p.add_argument("--plot-json", type=Path, default=None, help="only redraw --figure from a saved --json")
    args = p.parse_args(argv)
    if args.plot_json:
        results = json.loads(args.plot_json.read_text())
        plot(results, args.figure)
        return results
    if args.quick:
        args.num_envs, args.steps, args.batches, args.workers = 4, 16, 1, [1, 2]
    import ray

    torch.set_num_threads(1)
    torch.manual_seed(0)
    results = {"setups": {}}
    cfg = config(args, "local", 1)
    env = train.make_env(cfg, cfg.collector.num_envs, cfg.seed)
    actor, critic = train.make_networks(cfg, env)
    policy = PolicyOrRandom(actor, env.full_action_spec[0].clone())
    plain = collectors.make_collector(cfg, env, actor, 1)  # the actor's own keys
    results["update_samples_per_s"] = update_rate(cfg, actor, critic, next(iter(plain)))
    plain.shutdown()
    print(f"single-process update: {results['update_samples_per_s']:.0f} samples/s (ppo.epochs={cfg.ppo.epochs})")
    try:
        for kind, workers in [("local", 1)] + [("ray", w) for w in args.workers]:
            if kind == "ray" and not ray.is_initialized():  # after local: Ray's idle workers start with it
                t0 = time.perf_counter()
                ray.init(
                    num_cpus=max(args.workers), include_dashboard=False, log_to_driver=False, configure_logging=False
                )
                results["ray_init_s"] = time.perf_counter() - t0
            name = "local" if kind == "local" else f"ray-{workers}"
            cfg = config(args, kind, workers)
            t0 = time.perf_counter()
            collector = collectors.make_collector(cfg, env, policy, 10_000)
            start = time.perf_counter() - t0
            r = measure(collector, policy, args)
            collector.shutdown()
            r["startup_s"] = start
            results["setups"][name] = r
            print(
                f"{name:8s} start {start:6.1f} s | "
                + " | ".join(
                    f"{m}: {r[m]['fps']:7.0f} frames/s ({r[m]['batch_s']:.3f} s/batch, "
                    f"push {r[m]['push_s'] * 1e3:.0f} ms)"
                    for m in ("equievo", "random")
                ),
                flush=True,
            )
            if args.json:  # kept after every setup
                args.json.write_text(json.dumps(results, indent=2))
    finally:
        ray.shutdown()
    local = results["setups"]["local"]
    print("\nratios to local (frames/s):")
    for name, r in results["setups"].items():
        print(
            f"  {name:8s} equievo {r['equievo']['fps'] / local['equievo']['fps']:.2f}x   "
            f"random {r['random']['fps'] / local['random']['fps']:.2f}x"
        )
    if "ray-1" in results["setups"]:
        one = results["setups"]["ray-1"]
        results["overhead_s"] = {
            m: one[m]["batch_s"] + one[m]["push_s"] - local[m]["batch_s"] - local[m]["push_s"]
            for m in ("equievo", "random")
        }
        print(
            "overhead per batch, ray-1 vs local (batch + push): "
            + ", ".join(
                f"{m} {v * 1e3:+.0f} ms ({v / (local[m]['batch_s'] + local[m]['push_s']) * 100:+.0f}%)"
                for m, v in results["overhead_s"].items()
            )
        )
    print(f"Ray init {results.get('ray_init_s', float('nan')):.1f} s")
    if args.figure:
        plot(results, args.figure)
    if args.json:
        args.json.write_text(json.dumps(results, indent=2))
    env.close()
    return results


def plot(results: dict, path: Path) -> None:
    """Frames/s per setup and policy, with the ratio to local over each bar."""
    if path is None:
        raise SystemExit("ray_scaling: --plot-json needs --figure")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(results["setups"])
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4))
    for ax, mode in zip(axes, ("equievo", "random"), strict=True):
        fps = [results["setups"][n][mode]["fps"] for n in names]
        bars = ax.bar(names, fps, color=["0.5"] + ["C0"] * (len(names) - 1))
        for bar, value in zip(bars, fps, strict=True):
            ax.annotate(f"{value / fps[0]:.2f}x", (bar.get_x() + bar.get_width() / 2, value), ha="center", va="bottom")
        ax.set_title(f"{mode} policy")
        ax.set_ylabel("frames / s")
        ax.margins(y=0.15)
    title = "Collection on this 2-core machine: local vs Ray workers (same batch)"
    fig.suptitle(title + (f"\n{results['note']}" if results.get("note") else ""))
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    main()
