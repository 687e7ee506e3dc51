"""FLOPs and the fraction of the machine's GEMM peak of a PPO step and a policy call.

Usage::

    python benchmarks/roofline.py                   # B=64 envs x T=32 steps, minibatch 2048, equievo and plain
    python benchmarks/roofline.py --quick           # smoke size

For each method it collects one real batch with the method's own policy (built as
``examples/train.py`` builds it: Ant Navigation, with the design stages for equievo, a
fixed body for plain), runs GAE, then on one minibatch of ``--minibatch`` samples of it

- counts the FLOPs (``torch.utils.flop_counter.FlopCounterMode``) of one PPO step:
  the real ``CoEvolutionPPOLoss`` forward and the backward of the summed losses (no
  optimiser step), and of one policy call on the ``B`` observations of one collected
  time step (``torch.inference_mode``, as the collector calls it);
- times both (median wall time of ``--repeats`` calls) on each thread count of
  ``--threads``;
- times the same step and call with the C kernels of ``equievo.modules.native`` off
  (the plain torch ops), alternating with the calls with them on, for the speed-up
  within one run (plain uses no kernel: its two columns show the noise);
- times, on 2 or more threads, the same step as ``ppo_update`` runs it with
  ``critic_thread=True`` (the critic's term forward and backward in a worker thread beside
  the actor's, one torch thread each), alternating with the plain step
  (``ppo_update`` with learning rate 0, so the weights stay);
- measures, in the same process and at the same thread count, the fp32 peak of a
  ``2048 x 2048`` GEMM (``torch.mm``, median of ``--gemm-repeats``),

FLOPs are counted with the C kernels of ``equievo.modules.native`` switched off (the
same arithmetic as torch ops, which the counter sees); times are taken with them on
(``--no-native``: off, the plain torch path).

and prints the achieved GFLOP/s and its fraction of that peak. Figures from a shared
machine are noisy: compare the fractions of one run.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections import defaultdict
from pathlib import Path

import torch
from torch.utils.flop_counter import FlopCounterMode

sys.path.insert(0, str(Path(__file__).resolve().parent))

from train_throughput import Pipeline  # noqa: E402

from equievo.modules import native  # noqa: E402
from equievo.objectives import ppo_update  # noqa: E402


def median_seconds(fn, repeats: int, warmup: int = 1) -> float:
    """Median wall time of ``repeats`` calls of ``fn`` after ``warmup`` calls."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def interleaved_medians(fn, repeats: int) -> tuple[float, float]:
    """Median wall times of ``fn`` with the C kernels on and off, alternating call by call."""
    times: dict[bool, list[float]] = {True: [], False: []}
    for on in (True, False):  # warm-up
        native.set_enabled(on)
        fn()
    try:
        for _ in range(repeats):
            for on in (True, False):
                native.set_enabled(on)
                start = time.perf_counter()
                fn()
                times[on].append(time.perf_counter() - start)
    finally:
        native.set_enabled(True)
    return statistics.median(times[True]), statistics.median(times[False])


def alternated_medians(fns: dict, repeats: int) -> dict[str, float]:
    """Median wall times of each of ``fns``, called in turn ``repeats`` times (after one warm-up each)."""
    times: dict[str, list[float]] = {name: [] for name in fns}
    for fn in fns.values():
        fn()
    for _ in range(repeats):
        for name, fn in fns.items():
            start = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - start)
    return {name: statistics.median(t) for name, t in times.items()}


def gemm_peak(size: int, repeats: int) -> float:
    """fp32 ``size x size`` GEMM throughput in GFLOP/s at the current thread count."""
    gen = torch.Generator().manual_seed(0)
    a, b = torch.randn(size, size, generator=gen), torch.randn(size, size, generator=gen)
    out = torch.empty(size, size)
    seconds = median_seconds(lambda: torch.mm(a, b, out=out), repeats, warmup=2)
    return 2.0 * size**3 / seconds / 1e9


def count_flops(fn) -> tuple[float, dict[str, float]]:
    """FLOPs of one call of ``fn`` and their split by operator (both in GFLOP)."""
    with FlopCounterMode(display=False) as counter:
        fn()
    by_op: dict[str, float] = defaultdict(float)
    for op, flops in counter.get_flop_counts().get("Global", {}).items():
        by_op[str(op).split(".")[-1]] += flops / 1e9
    return counter.get_total_flops() / 1e9, dict(by_op)


def build(method: str, args: argparse.Namespace):
    """Collects a batch with ``method``'s policy; returns ``(pipeline, minibatch, observation)``."""
    torch.manual_seed(args.seed)
    pipe = Pipeline(method, args.batch, args.steps, args.minibatch, args.max_steps, args.physics_threads)
    try:
        batch, _ = pipe.collect(1)
        pipe.advantage(batch, 1)
    finally:
        pipe.close()
    flat = batch.reshape(-1)
    gen = torch.Generator().manual_seed(0)
    minibatch = flat[torch.randperm(flat.numel(), generator=gen)[: args.minibatch]]
    observation = batch[:, -1].exclude("next").clone()
    return pipe, minibatch, observation


def measure(method: str, args: argparse.Namespace) -> dict[str, float]:
    """FLOPs, times and the GEMM peak for one method; returns a flat dict of figures."""
    pipe, minibatch, observation = build(method, args)
    loss, actor = pipe.loss, pipe.actor

    def step():
        out = loss(minibatch)
        sum(v for k, v in out.items() if k.startswith("loss_")).backward()
        for p in loss.parameters():
            p.grad = None

    def policy():
        with torch.inference_mode():
            actor(observation.clone(False))

    res: dict[str, float] = {"samples": float(minibatch.numel()), "policy_batch": float(observation.numel())}
    step()  # any lazy set-up (the C kernels' build) before counting
    with native.disabled():  # the same arithmetic as plain torch ops, which the counter sees
        res["step_gflop"], split = count_flops(step)
        res["policy_gflop"], _ = count_flops(policy)
    res.update({f"step_gflop_{op}": v for op, v in split.items()})
    for t in args.threads:
        torch.set_num_threads(t)
        res[f"peak@{t}"] = gemm_peak(args.gemm_size, args.gemm_repeats)
        if native.library() is None:
            res[f"step_s@{t}"] = median_seconds(step, args.repeats)
            res[f"policy_s@{t}"] = median_seconds(policy, args.policy_repeats, warmup=3)
        else:  # the same step on the plain torch ops, interleaved with the kernels' in one run
            res[f"step_s@{t}"], res[f"step_plain_ops_s@{t}"] = interleaved_medians(step, args.repeats)
            res[f"policy_s@{t}"], res[f"policy_plain_ops_s@{t}"] = interleaved_medians(policy, args.policy_repeats)
        if t >= 2 and hasattr(loss, "critic_loss"):
            still = (
                torch.optim.SGD(pipe.actor.parameters(), lr=0.0),
                torch.optim.SGD(pipe.critic.parameters(), lr=0.0),
            )
            split = alternated_medians(
                {
                    "plain": lambda still=still: ppo_update(loss, minibatch, still, None),
                    "critic_thread": lambda still=still: ppo_update(loss, minibatch, still, None, critic_thread=True),
                },
                args.repeats,
            )
            res[f"update_s@{t}"], res[f"update_critic_thread_s@{t}"] = split["plain"], split["critic_thread"]
        res[f"peak_after@{t}"] = gemm_peak(args.gemm_size, args.gemm_repeats)
    return res


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--batch", type=int, default=64, help="envs (B), also the policy call's batch")
    parser.add_argument("--steps", type=int, default=32, help="time steps collected per env (T)")
    parser.add_argument("--max-steps", type=int, default=200, help="control steps per episode")
    parser.add_argument("--minibatch", type=int, default=2048)
    parser.add_argument("--repeats", type=int, default=5, help="timed PPO steps per thread count")
    parser.add_argument("--policy-repeats", type=int, default=30)
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2], help="torch thread counts timed")
    parser.add_argument("--physics-threads", type=int, default=2)
    parser.add_argument("--gemm-size", type=int, default=2048)
    parser.add_argument("--gemm-repeats", type=int, default=10)
    parser.add_argument("--methods", nargs="+", default=["equievo", "plain"], choices=["plain", "equievo"])
    parser.add_argument("--seed", type=int, default=0, help="torch seed of the collection")
    parser.add_argument("--no-native", action="store_true", help="time the plain torch ops (no C kernels)")
    parser.add_argument("--quick", action="store_true", help="tiny sizes (smoke test)")
    args = parser.parse_args(argv)
    if args.quick:
        args.batch, args.steps, args.max_steps, args.minibatch = 4, 8, 10, 16
        args.repeats, args.policy_repeats, args.gemm_size, args.gemm_repeats = 1, 2, 256, 2
    return args


def main(argv: list[str] | None = None) -> dict[str, dict[str, float]]:
    """Runs the measurements and prints the table; returns ``{method: figures}``."""
    args = parse_args(argv)
    threads_before = torch.get_num_threads()
    native.set_enabled(not args.no_native)
    try:
        results = {m: measure(m, args) for m in args.methods}
    finally:
        torch.set_num_threads(threads_before)
        native.set_enabled(True)
    kernels = "C kernels " + ("on" if native.library() is not None else "off (plain torch ops)")
    print(
        f"{kernels}; B={args.batch}, T={args.steps}, minibatch {args.minibatch}; medians of {args.repeats} PPO steps, "
        f"{args.policy_repeats} policy calls; sgemm {args.gemm_size}^2 measured before and after each"
    )
    for m, r in results.items():
        ops = ", ".join(
            f"{k[len('step_gflop_') :]} {v:.2f}" for k, v in sorted(r.items()) if k.startswith("step_gflop_")
        )
        print(
            f"\n{m}: PPO step {r['step_gflop']:.2f} GFLOP ({ops}); policy call (B={r['policy_batch']:.0f}) "
            f"{r['policy_gflop'] * 1e3:.1f} MFLOP"
        )
        print(
            f"{'threads':>7s} {'sgemm GFLOP/s':>14s} {'step ms':>9s} {'GFLOP/s':>8s} {'of peak':>8s}"
            f" {'policy ms':>10s} {'GFLOP/s':>8s} {'of peak':>8s}"
        )
        for t in args.threads:
            peak = max(r[f"peak@{t}"], r[f"peak_after@{t}"])
            step_rate = r["step_gflop"] / r[f"step_s@{t}"]
            pol_rate = r["policy_gflop"] / r[f"policy_s@{t}"]
            r[f"step_fraction@{t}"], r[f"policy_fraction@{t}"] = step_rate / peak, pol_rate / peak
            print(
                f"{t:7d} {peak:14.1f} {r[f'step_s@{t}'] * 1e3:9.1f} {step_rate:8.1f} {step_rate / peak:8.1%}"
                f" {r[f'policy_s@{t}'] * 1e3:10.2f} {pol_rate:8.1f} {pol_rate / peak:8.1%}"
            )
        for t in args.threads:
            if f"step_plain_ops_s@{t}" in r:
                print(
                    f"{t:7d} threads, same run without the C kernels: step {r[f'step_plain_ops_s@{t}'] * 1e3:.1f} ms "
                    f"({r[f'step_plain_ops_s@{t}'] / r[f'step_s@{t}']:.2f}x the time), policy "
                    f"{r[f'policy_plain_ops_s@{t}'] * 1e3:.2f} ms "
                    f"({r[f'policy_plain_ops_s@{t}'] / r[f'policy_s@{t}']:.2f}x)"
                )
        for t in args.threads:
            if f"update_critic_thread_s@{t}" in r:
                print(
                    f"{t:7d} threads, ppo_update step: {r[f'update_s@{t}'] * 1e3:.1f} ms; with the critic in a thread "
                    f"{r[f'update_critic_thread_s@{t}'] * 1e3:.1f} ms "
                    f"({r[f'update_critic_thread_s@{t}'] / r[f'update_s@{t}']:.2f}x the time)"
                )
    return results


if __name__ == "__main__":
    main()
