"""Control steps per second of AntNavigation beside raw MuJoCo stepping of the same models.

Usage::

    python benchmarks/env_throughput.py             # B=64, 300 control steps
    python benchmarks/env_throughput.py --quick     # smoke size

Each measurement is one function returning control steps per second (batch elements
times control steps, per wall-clock second), so further sections (e.g. design stages)
can be added beside them. Beside the wall-clock rates the script prints the CPU time
(all threads of this process) per batch step of both loops: on a machine shared with
other work their ratio moves much less than the wall-clock one. ``raw`` steps the very models
of the env's elements with the
same integrator, timestep, frame_skip, thread count and batching method (thread pool
over ``mj_step(m, d, nstep=frame_skip)``), setting controls only: no kinematics
refresh, no gather, no observation, no TensorDict.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch
from torchrl.envs import Compose, TransformedEnv

from equievo import keys
from equievo.envs import AntNavigation, AttributeStage, StructureStage
from equievo.envs.scene.physics import BatchedPhysics


def _actions(steps: int, batch: int, max_nodes: int, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.rand(steps, batch, max_nodes, 3, generator=g) * 2 - 1


def make_env(args: argparse.Namespace) -> AntNavigation:
    """The environment under test."""
    return AntNavigation(
        batch_size=[args.batch_size],
        morphology=args.morphology,
        num_threads=args.num_threads,
        frame_skip=args.frame_skip,
        timestep=args.timestep,
        seed=0,
    )


def measure_env(env: AntNavigation, steps: int, warmup: int) -> float:
    """Control steps per second of the env through ``step_and_maybe_reset`` (random actions)."""
    return timed_env(env, steps, warmup)[0]


def measure_raw(env: AntNavigation, steps: int, warmup: int) -> float:
    """Control steps per second of raw stepping of the env's models (see ``timed_raw``)."""
    return timed_raw(env, steps, warmup)[0]


def timed_env(env: AntNavigation, steps: int, warmup: int) -> tuple[float, float, float]:
    """Steps the env through ``step_and_maybe_reset`` (the collector path) with random actions.

    Returns:
        Control steps per second, CPU seconds (all threads) and CPU seconds of the
        calling thread (the env's Python; physics runs on pool threads) per batch step.
    """
    b = env.batch_size[0]
    actions = _actions(steps + warmup, b, env.max_nodes)
    td = env.reset()
    for t in range(warmup):
        td.set(keys.ACTION, actions[t])
        _, td = env.step_and_maybe_reset(td)
    start, cpu, main = time.perf_counter(), time.process_time(), time.thread_time()
    for t in range(warmup, warmup + steps):
        td.set(keys.ACTION, actions[t])
        _, td = env.step_and_maybe_reset(td)
    main = (time.thread_time() - main) / steps
    return b * steps / (time.perf_counter() - start), (time.process_time() - cpu) / steps, main


def timed_raw(env: AntNavigation, steps: int, warmup: int) -> tuple[float, float, float]:
    """Steps copies of the env's models with the same batching method, controls only.

    Returns:
        As ``timed_env``.
    """
    b = env.batch_size[0]
    physics = BatchedPhysics(b, env.max_nodes, env.frame_skip, env._physics.num_threads)
    for i in range(b):
        physics.set_element(i, env._physics.models[i], env._physics.indices[i])
        data = physics.datas[i]
        data.qpos[:] = env._physics.datas[i].qpos
        data.qvel[:] = env._physics.datas[i].qvel
    physics.forward(range(b))
    actions = _actions(steps + warmup, b, env.max_nodes).flatten(2).double().numpy()
    active = np.ones(b, dtype=bool)
    for t in range(warmup):
        physics.set_control(actions[t])
        physics.step(active, copy_out=False)
    start, cpu, main = time.perf_counter(), time.process_time(), time.thread_time()
    for t in range(warmup, warmup + steps):
        physics.set_control(actions[t])
        physics.step(active, copy_out=False)
    rate = b * steps / (time.perf_counter() - start)
    cpu, main = (time.process_time() - cpu) / steps, (time.thread_time() - main) / steps
    physics.close()
    return rate, cpu, main


def measure_interleaved(env: AntNavigation, chunks: int, steps: int, warmup: int) -> dict[str, float]:
    """Env and raw stepping alternated in ``chunks`` pairs of ``steps`` steps each.

    Both loops keep their state between chunks; each pair of adjacent chunks gives one
    env / raw ratio, so load that changes on a scale of seconds (a shared machine)
    affects both sides of a ratio alike. Returns the medians of the env and raw rates
    and of the per-pair ratios.
    """
    b = env.batch_size[0]
    physics = BatchedPhysics(b, env.max_nodes, env.frame_skip, env._physics.num_threads)
    for i in range(b):
        physics.set_element(i, env._physics.models[i], env._physics.indices[i])
        physics.datas[i].qpos[:] = env._physics.datas[i].qpos
        physics.datas[i].qvel[:] = env._physics.datas[i].qvel
    physics.forward(range(b))
    total = warmup + chunks * steps
    actions = _actions(total, b, env.max_nodes)
    raw_actions = actions.flatten(2).double().numpy()
    active = np.ones(b, dtype=bool)
    td = env.reset()
    for t in range(warmup):
        td.set(keys.ACTION, actions[t])
        _, td = env.step_and_maybe_reset(td)
        physics.set_control(raw_actions[t])
        physics.step(active, copy_out=False)
    env_rates, raw_rates = [], []
    for c in range(chunks):
        window = range(warmup + c * steps, warmup + (c + 1) * steps)
        start = time.perf_counter()
        for t in window:
            td.set(keys.ACTION, actions[t])
            _, td = env.step_and_maybe_reset(td)
        env_rates.append(b * steps / (time.perf_counter() - start))
        start = time.perf_counter()
        for t in window:
            physics.set_control(raw_actions[t])
            physics.step(active, copy_out=False)
        raw_rates.append(b * steps / (time.perf_counter() - start))
    physics.close()
    ratios = [e / r for e, r in zip(env_rates, raw_rates, strict=True)]
    return {
        "env": float(np.median(env_rates)),
        "raw": float(np.median(raw_rates)),
        "ratio": float(np.median(ratios)),
        "ratio_quartiles": [float(q) for q in np.quantile(ratios, [0.25, 0.75])],
    }


def measure_coevo(args: argparse.Namespace) -> dict[str, float]:
    """Co-evolution env (both stages, from the torso) beside the fixed ant, same batch.

    Episodes last ``--episode-steps`` control steps (terminations off) so that design
    steps and model rebuilds recur during the timed steps; both envs are stepped with
    random actions through ``step_and_maybe_reset``, interleaved over ``--repeats``.
    The rate counts control steps only, so design steps and rebuilds are pure cost.
    """
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from coevo_throughput import measure

    common = dict(
        batch_size=[args.batch_size],
        max_control_steps=args.episode_steps,
        healthy_z=(-100.0, 100.0),
        num_threads=args.num_threads,
        frame_skip=args.frame_skip,
        timestep=args.timestep,
        seed=0,
    )
    fixed = AntNavigation(morphology="ant", **common)
    coevo = TransformedEnv(AntNavigation(morphology="atomic", **common), Compose(StructureStage(5), AttributeStage(1)))
    rates = {"fixed": [], "coevo": []}
    frames = {"fixed": [], "coevo": []}
    state = {"fixed": None, "coevo": None}
    for _ in range(args.repeats):
        for name, env in (("fixed", fixed), ("coevo", coevo)):
            figures, state[name] = measure(env, args.steps, warmup=args.warmup, td=state[name])
            rates[name].append(figures["control_steps_per_s"])
            frames[name].append(figures["env_steps_per_s"])
    fixed.close()
    coevo.close()
    out = {name: float(np.median(r)) for name, r in rates.items()}
    out["ratio"] = float(np.median([c / f for c, f in zip(rates["coevo"], rates["fixed"], strict=True)]))
    out["coevo_frames"] = float(np.median(frames["coevo"]))
    return out


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch-size", type=int, default=64)
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--warmup", type=int, default=20)
    parser.add_argument("--repeats", type=int, default=3, help="alternating env/raw runs; medians reported")
    parser.add_argument(
        "--chunks",
        type=int,
        default=0,
        help="also alternate env and raw in this many pairs of --chunk-steps steps (median pair ratio)",
    )
    parser.add_argument("--chunk-steps", type=int, default=20)
    parser.add_argument("--num-threads", type=int, default=None)
    parser.add_argument("--frame-skip", type=int, default=5)
    parser.add_argument("--timestep", type=float, default=0.003)
    parser.add_argument("--morphology", default="ant")
    parser.add_argument("--episode-steps", type=int, default=100, help="control steps per co-evolution episode")
    parser.add_argument("--no-coevo", action="store_true", help="skip the co-evolution section")
    parser.add_argument("--quick", action="store_true", help="tiny run for smoke tests")
    args = parser.parse_args(argv)
    if args.quick:
        args.batch_size, args.steps, args.warmup, args.repeats, args.episode_steps = 4, 10, 2, 1, 3
    return args


def main(argv: list[str] | None = None) -> dict[str, float]:
    """Runs the measurements, prints them and returns ``{"env", "raw", "ratio", "cpu_ratio", ...}``."""
    args = parse_args(argv)
    torch.set_num_threads(1)
    env = make_env(args)
    env_rates, raw_rates, env_cpu, raw_cpu, env_main, raw_main = [], [], [], [], [], []
    for _ in range(args.repeats):
        rate, cpu, main_cpu = timed_env(env, args.steps, args.warmup)
        env_rates.append(rate)
        env_cpu.append(cpu)
        env_main.append(main_cpu)
        rate, cpu, main_cpu = timed_raw(env, args.steps, args.warmup)
        raw_rates.append(rate)
        raw_cpu.append(cpu)
        raw_main.append(main_cpu)
    interleaved = measure_interleaved(env, args.chunks, args.chunk_steps, args.warmup) if args.chunks else None
    env.close()
    result = {"env": float(np.median(env_rates)), "raw": float(np.median(raw_rates))}
    result["ratio"] = result["env"] / result["raw"]
    result["env_cpu_ms"], result["raw_cpu_ms"] = float(np.median(env_cpu)) * 1e3, float(np.median(raw_cpu)) * 1e3
    result["cpu_ratio"] = result["raw_cpu_ms"] / result["env_cpu_ms"]
    # The calling thread runs all of the env's Python; the pool threads run the physics.
    result["env_python_ms"] = float(np.median(env_main) - np.median(raw_main)) * 1e3
    result["env_physics_cpu_ms"] = float(np.median(np.subtract(env_cpu, env_main))) * 1e3
    result["raw_physics_cpu_ms"] = float(np.median(np.subtract(raw_cpu, raw_main))) * 1e3
    threads = env._physics.num_threads
    print(
        f"AntNavigation B={args.batch_size} frame_skip={args.frame_skip} timestep={args.timestep} "
        f"threads={threads}: env {result['env']:.0f} control steps/s, raw MuJoCo {result['raw']:.0f}, "
        f"ratio {result['ratio']:.2f} (runs env {[round(r) for r in env_rates]}, raw {[round(r) for r in raw_rates]})"
    )
    print(
        f"CPU time per batch step (all threads): env {result['env_cpu_ms']:.2f} ms, raw {result['raw_cpu_ms']:.2f} ms, "
        f"raw / env {result['cpu_ratio']:.2f}; env's own Python (calling thread, beyond raw's) "
        f"{result['env_python_ms']:.2f} ms, physics threads env {result['env_physics_cpu_ms']:.2f} ms "
        f"vs raw {result['raw_physics_cpu_ms']:.2f} ms"
    )
    if interleaved is not None:
        result["interleaved_ratio"] = interleaved["ratio"]
        q1, q3 = interleaved["ratio_quartiles"]
        print(
            f"interleaved ({args.chunks} pairs of {args.chunk_steps} steps): env {interleaved['env']:.0f}, "
            f"raw {interleaved['raw']:.0f} control steps/s, median pair ratio {interleaved['ratio']:.2f} "
            f"(quartiles {q1:.2f}-{q3:.2f})"
        )
    if not args.no_coevo:
        coevo = measure_coevo(args)
        result.update(
            {
                "coevo": coevo["coevo"],
                "fixed": coevo["fixed"],
                "coevo_ratio": coevo["ratio"],
                "coevo_frames": coevo["coevo_frames"],
            }
        )
        print(
            f"co-evolution (5 structure + 1 attribute steps, {args.episode_steps}-step episodes, rebuilds included): "
            f"{coevo['coevo']:.0f} control steps/s ({coevo['coevo_frames']:.0f} frames/s with design steps) "
            f"vs fixed ant {coevo['fixed']:.0f}, ratio {coevo['ratio']:.2f}"
        )
    return result


if __name__ == "__main__":
    main(sys.argv[1:])
