"""Control steps per second of HumanoidNavigation beside raw MuJoCo stepping of the same models.

Usage::

    python benchmarks/humanoid_env_throughput.py                  # B=16 and B=64, 200 control steps
    python benchmarks/humanoid_env_throughput.py --batch-sizes 64 --no-terminate
    python benchmarks/humanoid_env_throughput.py --quick          # smoke size

``env`` steps the env through ``step_and_maybe_reset`` (the collector path) with
random actions in ``[-1, 1]``; ``raw`` steps the very models of the env's elements with
the same thread pool and ``mj_step(m, d, nstep=frame_skip)``, controls only (the
``env_throughput.py`` measurements, shared). ``contact`` is the time of the contact
term's ``mj_rnePostConstraint`` pass over all elements, as a share of one env step.
Env and raw runs alternate ``--repeats`` times; medians are reported. With random
actions the humanoid falls after about 20-55 control steps (median 29 at B=32), so the
env also pays for resets; ``--no-terminate`` widens the height bounds to time steady
stepping instead.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

from equievo.envs import HumanoidNavigation

sys.path.insert(0, str(Path(__file__).resolve().parent))
from env_throughput import measure_env, measure_raw  # noqa: E402


def measure_contact(env: HumanoidNavigation, repeats: int = 20) -> float:
    """Seconds per call of ``external_forces`` over the whole batch (the contact term's extra work)."""
    env.external_forces()
    start = time.perf_counter()
    for _ in range(repeats):
        env.external_forces()
    return (time.perf_counter() - start) / repeats


def run(batch_size: int, args: argparse.Namespace) -> dict[str, float]:
    """Env, raw and contact figures at one batch size."""
    bounds = (-100.0, 100.0) if args.no_terminate else (1.0, 2.0)
    env = HumanoidNavigation(batch_size=[batch_size], num_threads=args.num_threads, healthy_z=bounds, seed=0)
    env_rates, raw_rates = [], []
    for _ in range(args.repeats):
        env_rates.append(measure_env(env, args.steps, args.warmup))
        raw_rates.append(measure_raw(env, args.steps, args.warmup))
    contact = measure_contact(env)
    result = {"env": float(np.median(env_rates)), "raw": float(np.median(raw_rates))}
    result["ratio"] = result["env"] / result["raw"]
    result["contact_share"] = contact / (batch_size / result["env"])
    print(
        f"HumanoidNavigation B={batch_size} threads={env._physics.num_threads} "
        f"terminate={not args.no_terminate}: env {result['env']:.0f} control steps/s, raw MuJoCo "
        f"{result['raw']:.0f}, ratio {result['ratio']:.2f} (runs env {[round(r) for r in env_rates]}, "
        f"raw {[round(r) for r in raw_rates]}); contact forces {contact * 1e3:.3f} ms per step "
        f"= {100 * result['contact_share']:.1f}% of an env step"
    )
    env.close()
    return result


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch-sizes", type=int, nargs="+", default=[16, 64])
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--warmup", type=int, default=20)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--num-threads", type=int, default=None)
    parser.add_argument("--no-terminate", action="store_true", help="height bounds (-100, 100): no resets")
    parser.add_argument("--quick", action="store_true", help="tiny run for smoke tests")
    args = parser.parse_args(argv)
    if args.quick:
        args.batch_sizes, args.steps, args.warmup, args.repeats = [2], 5, 1, 1
    return args


def main(argv: list[str] | None = None) -> dict[int, dict[str, float]]:
    """Runs every batch size; returns ``{B: {"env", "raw", "ratio", "contact_share"}}``."""
    args = parse_args(argv)
    torch.set_num_threads(1)
    return {b: run(b, args) for b in args.batch_sizes}


if __name__ == "__main__":
    main(sys.argv[1:])
