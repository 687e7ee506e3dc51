"""Control steps per second of AntsSumo beside raw MuJoCo stepping of the same scenes.

Usage::

    python benchmarks/sumo_env_throughput.py                     # B=16 and B=64, 200 control steps
    python benchmarks/sumo_env_throughput.py --cone elliptic     # the rotation-invariant friction cone
    python benchmarks/sumo_env_throughput.py --quick             # smoke size

A control step is one step of one scene (two ants). ``env`` steps the env through
``step_and_maybe_reset`` (the collector path) with random actions in ``[-1, 1]``, so it
also pays for the resets of finished matches (random ants fall or leave the ring; the
mean episode length is printed); ``raw`` steps copies of the very models of the env's
scenes (same arena radii) from the same kind of thread pool with
``mj_step(m, d, nstep=frame_skip)``, controls only, no observation, no resets. Env and
raw runs alternate ``--repeats`` times; medians are reported, and the ratio env / raw
is the figure to read (target >= 0.7). Timings are noisy on a shared machine: compare
ratios within one run only; the ratio of steps per CPU second (``time.process_time``,
all threads of the process) is printed beside it as a figure less sensitive to other
processes' load (it counts the env's Python work fully, not overlapped with physics).
"""

from __future__ import annotations

import argparse
import copy
import sys
import time

import numpy as np
import torch

from equievo import keys
from equievo.envs.scene.physics import BatchedPhysics
from equievo.envs.tasks.sumo.env import NUM_AGENTS, AntsSumo, pair_index


def _actions(steps: int, b: int, n: int, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.rand(steps, b, NUM_AGENTS, n, 3, generator=g) * 2 - 1


def measure_env(env: AntsSumo, steps: int, warmup: int) -> tuple[float, float, float]:
    """Control steps/s (wall and CPU) through ``step_and_maybe_reset``, and the mean length of ended episodes."""
    b = env.batch_size[0]
    actions = _actions(steps + warmup, b, env.max_nodes)
    td = env.reset()
    for t in range(warmup):
        td.set(keys.AGENT_ACTION, actions[t])
        _, td = env.step_and_maybe_reset(td)
    lengths = []
    start, cpu = time.perf_counter(), time.process_time()
    for t in range(warmup, warmup + steps):
        td.set(keys.AGENT_ACTION, actions[t])
        out, td = env.step_and_maybe_reset(td)
        done = out["next", keys.DONE].squeeze(-1)
        if bool(done.any()):
            lengths += out["next", keys.AGENT_CONTROL_STEPS][:, 0, 0][done].tolist()
    rate, cpu_rate = b * steps / (time.perf_counter() - start), b * steps / (time.process_time() - cpu)
    return rate, cpu_rate, float(np.mean(lengths)) if lengths else float("nan")


def measure_raw(env: AntsSumo, steps: int, warmup: int) -> tuple[float, float]:
    """Steps copies of the env's scene models with the same batching method, controls only (wall, CPU rates)."""
    b = env.batch_size[0]
    physics = BatchedPhysics(b, NUM_AGENTS * env.max_nodes, env.frame_skip, env._physics.num_threads)
    for i in range(b):
        model, data, scene = env.scene(i)
        physics.set_element(i, copy.copy(model), pair_index(scene))
        physics.datas[i].qpos[:] = data.qpos
        physics.datas[i].qvel[:] = data.qvel
    physics.forward(range(b))
    actions = _actions(steps + warmup, b, env.max_nodes).flatten(2).double().numpy()
    active = np.ones(b, dtype=bool)
    for t in range(warmup):
        physics.set_control(actions[t])
        physics.step(active, copy_out=False)
    start, cpu = time.perf_counter(), time.process_time()
    for t in range(warmup, warmup + steps):
        physics.set_control(actions[t])
        physics.step(active, copy_out=False)
    rate, cpu_rate = b * steps / (time.perf_counter() - start), b * steps / (time.process_time() - cpu)
    physics.close()
    return rate, cpu_rate


def run(batch_size: int, args: argparse.Namespace) -> dict[str, float]:
    """Env and raw figures at one batch size."""
    env = AntsSumo(batch_size=[batch_size], num_threads=args.num_threads, friction_cone=args.cone, seed=0)
    env_rates, raw_rates, env_cpu, raw_cpu, lengths = [], [], [], [], []
    for _ in range(args.repeats):
        rate, cpu_rate, length = measure_env(env, args.steps, args.warmup)
        env_rates.append(rate)
        env_cpu.append(cpu_rate)
        lengths.append(length)
        rate, cpu_rate = measure_raw(env, args.steps, args.warmup)
        raw_rates.append(rate)
        raw_cpu.append(cpu_rate)
    result = {"env": float(np.median(env_rates)), "raw": float(np.median(raw_rates))}
    result["ratio"] = result["env"] / result["raw"]
    result["cpu_ratio"] = float(np.median(env_cpu) / np.median(raw_cpu))
    result["episode_length"] = float(np.nanmean(lengths)) if not all(np.isnan(lengths)) else float("nan")
    print(
        f"AntsSumo B={batch_size} threads={env._physics.num_threads} cone={args.cone}: env "
        f"{result['env']:.0f} control steps/s (scene steps), raw MuJoCo {result['raw']:.0f}, ratio "
        f"{result['ratio']:.2f} (runs env {[round(r) for r in env_rates]}, raw {[round(r) for r in raw_rates]}); "
        f"per CPU second (all threads) ratio {result['cpu_ratio']:.2f}; "
        f"mean episode length with random actions {result['episode_length']:.0f}"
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
    parser.add_argument("--cone", choices=("pyramidal", "elliptic"), default="pyramidal")
    parser.add_argument("--quick", action="store_true", help="tiny run for smoke tests")
    args = parser.parse_args(argv)
    if args.quick:
        args.batch_sizes, args.steps, args.warmup, args.repeats = [2], 5, 1, 1
    return args


def main(argv: list[str] | None = None) -> dict[int, dict[str, float]]:
    """Runs every batch size; returns ``{B: {"env", "raw", "ratio", "cpu_ratio", "episode_length"}}``."""
    args = parse_args(argv)
    torch.set_num_threads(1)
    return {b: run(b, args) for b in args.batch_sizes}


if __name__ == "__main__":
    main(sys.argv[1:])
