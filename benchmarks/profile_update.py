"""Where an equievo PPO step and an equievo policy call spend their time.

Usage::

    python benchmarks/profile_update.py                # B=64 envs x T=32 steps, minibatch 2048
    python benchmarks/profile_update.py --quick        # smoke size

Collects one real batch with the equievo policy (as ``examples/train.py`` builds it),
runs GAE, then

1. times one PPO minibatch step (loss forward + backward, no optimiser step) and, on
   the inputs captured from that step, the forward + backward of each LRF network
   alone (the actor's on its control samples, the critic's on all samples), the
   rest being "other";
2. times one policy call on the ``B`` observations of one collected time step, in
   ``torch.inference_mode`` (as the collector calls it), and the actor's LRF alone;
3. prints the ``torch.profiler`` top operators (self CPU time, share of the total)
   of the PPO step, of the LRF forward + backward alone and of the policy call.

All times are medians of ``--repeats`` calls on 1 torch thread, in CPU time of the
process (``time.process_time``, less sensitive than wall time to other processes on a
shared machine); shares are what to compare.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import torch
from torch.profiler import ProfilerActivity, profile

sys.path.insert(0, str(Path(__file__).resolve().parent))

from train_throughput import Pipeline  # noqa: E402


def _median(fn, repeats: int) -> float:
    fn()
    times = []
    for _ in range(repeats):
        start = time.process_time()
        fn()
        times.append(time.process_time() - start)
    return statistics.median(times)


class _Capture:
    """Records the arguments of a module's calls (a forward pre-hook)."""

    def __init__(self, module: torch.nn.Module):
        self.calls: list[tuple[tuple, dict]] = []
        self._handle = module.register_forward_pre_hook(self._hook, with_kwargs=True)

    def _hook(self, module, args, kwargs):
        self.calls.append((args, dict(kwargs)))

    def remove(self):
        self._handle.remove()


def _frame_fwd_bwd(frame: torch.nn.Module, call: tuple[tuple, dict]):
    args, kwargs = call
    out = frame(*args, **kwargs)
    weight = torch.linspace(-1, 1, out.numel(), dtype=out.dtype).reshape(out.shape)
    (out * weight).sum().backward()


def _top_ops(fn, rows: int, title: str) -> None:
    fn()
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        fn()
    events = prof.key_averages()
    total = sum(e.self_cpu_time_total for e in events)
    print(f"\n{title}: top {rows} operators by self CPU time (total {total / 1e3:.1f} ms)")
    print(f"{'operator':44s} {'calls':>6s} {'self ms':>9s} {'share':>7s}")
    for e in sorted(events, key=lambda e: e.self_cpu_time_total, reverse=True)[:rows]:
        print(f"{e.key[:44]:44s} {e.count:6d} {e.self_cpu_time_total / 1e3:9.2f} {e.self_cpu_time_total / total:6.1%}")


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--batch", type=int, default=64, help="envs (B), also the policy call's batch")
    parser.add_argument("--steps", type=int, default=32, help="time steps collected per env")
    parser.add_argument("--max-steps", type=int, default=200, help="control steps per episode")
    parser.add_argument("--minibatch", type=int, default=2048)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--policy-repeats", type=int, default=30)
    parser.add_argument("--rows", type=int, default=15, help="operators listed per profile")
    parser.add_argument("--quick", action="store_true", help="tiny sizes (smoke test)")
    args = parser.parse_args(argv)
    if args.quick:
        args.batch, args.steps, args.max_steps, args.minibatch, args.repeats, args.policy_repeats = 4, 8, 10, 16, 1, 2
    return args


def main(argv: list[str] | None = None) -> dict[str, float]:
    """Runs the profile and prints it; returns the median seconds of each component."""
    args = parse_args(argv)
    threads_before = torch.get_num_threads()
    pipe = Pipeline("equievo", args.batch, args.steps, args.minibatch, args.max_steps, 2)
    try:
        batch, _ = pipe.collect(1)
        pipe.advantage(batch, 1)
    finally:
        pipe.close()
    torch.set_num_threads(1)
    try:
        flat = batch.reshape(-1)
        minibatch = flat[torch.randperm(flat.numel(), generator=torch.Generator().manual_seed(0))[: args.minibatch]]
        loss, actor, critic = pipe.loss, pipe.actor, pipe.critic

        def step():
            out = loss(minibatch)
            sum(v for k, v in out.items() if k.startswith("loss_")).backward()
            for p in loss.parameters():
                p.grad = None

        captures = (_Capture(actor.frame), _Capture(critic.frame))
        step()
        for c in captures:
            c.remove()
        actor_call, critic_call = captures[0].calls[-1], captures[1].calls[-1]
        res = {
            "step": _median(step, args.repeats),
            "actor_lrf": _median(lambda: _frame_fwd_bwd(actor.frame, actor_call), args.repeats),
            "critic_lrf": _median(lambda: _frame_fwd_bwd(critic.frame, critic_call), args.repeats),
        }
        res["other"] = res["step"] - res["actor_lrf"] - res["critic_lrf"]
        observation = batch[:, -1].exclude("next").clone()

        def policy():
            with torch.inference_mode():
                actor(observation.clone(False))

        capture = _Capture(actor.frame)
        policy()
        capture.remove()
        policy_frame = capture.calls[-1] if capture.calls else None

        def policy_lrf():
            with torch.inference_mode():
                actor.frame(*policy_frame[0], **policy_frame[1])

        res["policy"] = _median(policy, args.policy_repeats)
        res["policy_lrf"] = _median(policy_lrf, args.policy_repeats) if policy_frame else 0.0
        n_control = actor_call[0][0].shape[0]
        print(
            f"equievo, minibatch {minibatch.numel()} ({n_control} control samples), 1 torch thread, "
            f"medians of {args.repeats}"
        )
        print(f"{'PPO step component (fwd + bwd)':34s} {'ms':>8s} {'share':>7s}")
        for name in ("actor_lrf", "critic_lrf", "other", "step"):
            print(f"{name:34s} {res[name] * 1e3:8.1f} {res[name] / res['step']:6.1%}")
        print(f"\npolicy call, B={observation.numel()}, inference mode, medians of {args.policy_repeats}")
        print(f"{'policy':34s} {res['policy'] * 1e3:8.2f} ms")
        print(f"{'  of it the LRF':34s} {res['policy_lrf'] * 1e3:8.2f} ms {res['policy_lrf'] / res['policy']:6.1%}")
        _top_ops(step, args.rows, "PPO step (fwd + bwd)")
        _top_ops(lambda: _frame_fwd_bwd(critic.frame, critic_call), args.rows, "critic LRF alone (fwd + bwd)")
        _top_ops(policy, args.rows, f"policy call, B={observation.numel()}")
    finally:
        torch.set_num_threads(threads_before)
    return res


if __name__ == "__main__":
    main()
