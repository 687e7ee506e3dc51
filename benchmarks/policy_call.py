"""The collector's policy call and collection fps, with the actor's graph cache on and off, in one process.

Usage::

    python benchmarks/policy_call.py                      # B=40 and 64, preset=paper Ant Navigation
    python benchmarks/policy_call.py --quick              # smoke size

For each ``--batch`` size it builds plain and equievo as ``examples/train.py`` does
(``preset=paper``), collects ``--steps`` steps with each method's own policy, and times,
interleaved call by call on the same control-stage observations (time step
``--at``), one policy call in ``torch.inference_mode`` (as the collector calls it):
equievo "before" (``StageHeads.graph_cache`` size 0: every call builds the packed graph
and plans; the frame's torch ops instead of ``native.orthonormal_frame``; ``direct_sampling``
off: tensordict's sampling module; the code before all three), then with each added in
turn, and plain. It reports the median wall time and the median CPU time of the calling thread
(``time.thread_time``, less sensitive to other processes on a shared machine), and
the largest output difference between "before" and the fast variant, sampled from the
same seed (expected 0).

With ``--collect-rounds R`` it then times ``R`` interleaved rounds of one collector batch
at the first batch size: each equievo variant and plain (frames per second, medians), on
``--collect-threads`` torch threads and ``--threads`` physics threads.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from train_throughput import Pipeline  # noqa: E402

from equievo import keys  # noqa: E402
from equievo.modules import native  # noqa: E402
from equievo.modules.actor import CoEvolutionActor  # noqa: E402

#: The variants timed: (graph cache size, direct sampling, frame kernel). "before" is the code before all three.
VARIANTS = {
    "equievo, before": (0, False, False),
    "equievo, graph cache": (4, False, False),
    "equievo, + frame kernel": (4, False, True),
    "equievo, + direct": (4, True, True),
}
_FRAME_KERNEL = native.orthonormal_frame


def set_variant(actor, cache_size: int, direct: bool, frame_kernel: bool) -> None:
    """Sets the actor's graph cache size (0: off; emptied), direct sampling and the frame kernel
    (``native.orthonormal_frame``, process-wide; off: the torch ops). No-op for actors without them."""
    if not isinstance(actor, CoEvolutionActor) or "direct_sampling" not in actor.__dict__:
        return
    cache = actor.networks.graph_cache
    cache.size = cache_size
    cache.clear()
    actor.direct_sampling = direct
    native.orthonormal_frame = _FRAME_KERNEL if frame_kernel else (lambda *args: None)


def observations(batch, at: int):
    """The root observations of time step ``at`` (no ``"next"`` entries), as the collector passes them."""
    step = batch[:, at]
    return step.select(*[k for k in step.keys(True, True) if not (isinstance(k, tuple) and k[0] == "next")])


def time_calls(cases: dict, repeats: int) -> dict[str, dict[str, float]]:
    """Median wall and thread-CPU milliseconds of each ``(setup, call)`` case, interleaved call by call."""
    wall: dict[str, list[float]] = {name: [] for name in cases}
    cpu: dict[str, list[float]] = {name: [] for name in cases}
    for setup, call in cases.values():  # warm-up
        setup()
        call()
        call()
    for _ in range(repeats):
        for name, (setup, call) in cases.items():
            setup()
            call()  # the call before the timed one: the cache holds this body, as in a control step
            w, c = time.perf_counter(), time.thread_time()
            call()
            cpu[name].append(time.thread_time() - c)
            wall[name].append(time.perf_counter() - w)
    return {
        name: {"wall_ms": 1e3 * statistics.median(wall[name]), "cpu_ms": 1e3 * statistics.median(cpu[name])}
        for name in cases
    }


def measure_calls(batch_size: int, args: argparse.Namespace) -> dict:
    pipes = {
        m: Pipeline(m, batch_size, args.steps, 2048, None, args.threads, ("preset=paper",))
        for m in ("equievo", "plain")
    }
    try:
        obs = {}
        for m, p in pipes.items():
            batch, _ = p.collect(1)
            obs[m] = observations(batch, min(args.at, args.steps - 1))
        stage = obs["equievo"].get(keys.STAGE, None)
        control = "all control" if stage is None or bool((stage == 2).all()) else "mixed stages"
        equi, plain = pipes["equievo"].actor, pipes["plain"].actor

        def call(actor, td):
            def run():
                with torch.inference_mode():
                    return actor(td.clone(False))

            return run

        with torch.inference_mode():
            set_variant(equi, *VARIANTS["equievo, before"])
            torch.manual_seed(0)
            off = call(equi, obs["equievo"])()
            set_variant(equi, *VARIANTS["equievo, + direct"])
            call(equi, obs["equievo"])()
            torch.manual_seed(0)
            on = call(equi, obs["equievo"])()
        diff = max(
            (off.get(k).double() - on.get(k).double()).abs().max().item()
            for k in off.keys(True, True)
            if off.get(k).is_floating_point()
        )
        torch.set_num_threads(1)
        cases = {
            name: (lambda v=variant: set_variant(equi, *v), call(equi, obs["equievo"]))
            for name, variant in VARIANTS.items()
        }
        cases["plain"] = (lambda: None, call(plain, obs["plain"]))
        times = time_calls(cases, args.repeats)
        set_variant(equi, *VARIANTS["equievo, + direct"])
        return {"times": times, "diff": diff, "stages": control}
    finally:
        for p in pipes.values():
            p.close()


def measure_collection(batch_size: int, args: argparse.Namespace) -> dict[str, float]:
    pipes = {
        m: Pipeline(m, batch_size, args.steps, 2048, None, args.threads, ("preset=paper",))
        for m in ("equievo", "plain")
    }
    fps: dict[str, list[float]] = {name: [] for name in (*VARIANTS, "plain")}
    try:
        for p in pipes.values():
            p.collect(args.collect_threads)  # warm-up
        frames = batch_size * args.steps
        for _ in range(args.collect_rounds):
            for name in fps:
                pipe = pipes["plain" if name == "plain" else "equievo"]
                set_variant(pipe.actor, *VARIANTS.get(name, VARIANTS["equievo, + direct"]))
                _, seconds = pipe.collect(args.collect_threads)
                fps[name].append(frames / seconds)
        set_variant(pipes["equievo"].actor, *VARIANTS["equievo, + direct"])
    finally:
        for p in pipes.values():
            p.close()
    return {name: statistics.median(values) for name, values in fps.items()}


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--batch", type=int, nargs="+", default=[40, 64], help="envs (B) of the policy calls")
    parser.add_argument("--steps", type=int, default=24, help="steps collected per env (T)")
    parser.add_argument("--at", type=int, default=16, help="time step whose observations are timed")
    parser.add_argument("--repeats", type=int, default=100, help="timed calls per case")
    parser.add_argument("--threads", type=int, default=2, help="physics threads")
    parser.add_argument("--collect-rounds", type=int, default=0, help="interleaved collection rounds (0: none)")
    parser.add_argument("--collect-threads", type=int, default=1, help="torch threads during collection")
    parser.add_argument("--quick", action="store_true", help="tiny sizes (smoke test)")
    args = parser.parse_args(argv)
    if args.quick:
        args.batch, args.steps, args.at, args.repeats = [2], 10, 8, 3
        args.collect_rounds = min(args.collect_rounds, 1)
    threads = torch.get_num_threads()
    results: dict = {}
    try:
        for b in args.batch:
            r = measure_calls(b, args)
            results[f"calls@{b}"] = r
            print(f"policy call, B={b} ({r['stages']}), 1 torch thread, median of {args.repeats} interleaved:")
            base = r["times"]["equievo, before"]
            for name, t in r["times"].items():
                print(
                    f"  {name:24s} wall {t['wall_ms']:7.2f} ms   thread CPU {t['cpu_ms']:7.2f} ms"
                    f"   ({t['cpu_ms'] / base['cpu_ms']:.2f}x before)"
                )
            print(f"  largest output difference, before vs + direct (same seed): {r['diff']:.3g}")
        if args.collect_rounds:
            b = args.batch[0]
            fps = measure_collection(b, args)
            results[f"collect@{b}"] = fps
            print(f"collection, B={b} x T={args.steps}, median of {args.collect_rounds} interleaved rounds:")
            for name, value in fps.items():
                print(f"  {name:24s} {value:7.0f} fps   ({value / fps['plain']:.2f}x plain)")
    finally:
        torch.set_num_threads(threads)
    return results


if __name__ == "__main__":
    main()
