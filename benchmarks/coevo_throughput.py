"""Control steps per second of the co-evolution env versus the fixed-morphology env.

The co-evolution env is ``TransformedEnv(AntNavigation(morphology=...),
Compose(StructureStage(5), AttributeStage(1)))`` driven by random actions: its wall time
includes the design steps (no physics) and the model rebuild at every control start.
Only control steps are counted, so the ratio to the plain ``AntNavigation`` (fixed
``ant`` body, same batch and episode length) is the cost of co-evolution per unit of
experience. Terminations are disabled (wide height bounds) so every episode has
``max_control_steps`` control steps in both envs and the comparison is not dominated by random
bodies falling over; pass ``--height-bounds 0.28 0.8`` for the task's own bounds.

A third env, ``fixed_evolved``, runs the bodies the co-evolution env ended with as fixed
morphologies: the ratio ``coevo / fixed_evolved`` isolates the cost of the stages
(design steps, rebuilds, transforms) from the physics cost of different bodies. The
envs are timed in interleaved rounds and the median ratio is reported, which keeps the
figures meaningful on a loaded machine.

With ``--collector T`` the co-evolution env is instead driven by a TorchRL
``Collector`` with its random policy (``policy=None``: uniform over the full action
spec, design actions included), ``T`` steps of the whole batch per collected batch, as
training collects: the figure is frames (every env step, design steps included) per
second, the policy's own cost included.

Usage: ``python benchmarks/coevo_throughput.py [--batch 16] [--max-steps 1000] [--steps 500] [--rounds 3]``
or ``python benchmarks/coevo_throughput.py --batch 64 --max-steps 100 --collector 64 --rounds 3``
"""

from __future__ import annotations

import argparse
import json
import logging
import time

import torch
from torchrl.collectors import Collector
from torchrl.envs import Compose, TransformedEnv

from equievo import keys
from equievo.envs.stages.attribute import AttributeStage
from equievo.envs.stages.structure import StructureStage
from equievo.envs.tasks.navigation.ant import AntNavigation
from equievo.episode import Stage

logger = logging.getLogger("coevo_throughput")


def measure(env, steps: int, warmup: int = 20, td=None):
    """Steps ``env`` with random actions; returns control steps/s and counts.

    Args:
        env: a batched equievo task env, transformed or not.
        steps: env steps (each over the whole batch) to time.
        warmup: untimed steps first, after a reset.
        td: the TensorDict to continue from; ``None``: reset first and warm up.

    Returns:
        The figures (``control_steps_per_s``, ``env_steps_per_s`` over batch elements
        times steps, ``control_fraction``, ``control_starts``, ``seconds``) and the
        TensorDict to continue from.
    """
    fresh = td is None
    td = env.reset() if fresh else td
    for _ in range(warmup if fresh else 0):
        _, td = env.step_and_maybe_reset(env.rand_action(td))
    control = starts = 0
    start = time.perf_counter()
    for _ in range(steps):
        stage = td[keys.STAGE]
        out, td = env.step_and_maybe_reset(env.rand_action(td))
        is_control = stage == int(Stage.CONTROL)
        control += int(is_control.sum())
        starts += int((~is_control & (out["next", keys.STAGE] == int(Stage.CONTROL))).sum())
    seconds = time.perf_counter() - start
    total = steps * env.batch_size[0]
    figures = {
        "control_steps_per_s": control / seconds,
        "env_steps_per_s": total / seconds,
        "control_fraction": control / total,
        "control_starts": starts,
        "seconds": seconds,
    }
    return figures, td


def median_of(values: list[float]) -> float:
    """The median (upper middle value for an even count)."""
    return sorted(values)[len(values) // 2]


def measure_collector(env, steps_per_batch: int, batches: int) -> list[float]:
    """Collects ``batches`` batches of ``steps_per_batch`` steps with the random policy.

    Returns:
        Frames per second of each batch (after one untimed batch).
    """
    frames_per_batch = steps_per_batch * env.batch_size[0]
    collector = Collector(
        env,
        None,
        frames_per_batch=frames_per_batch,
        total_frames=frames_per_batch * (batches + 1),
        auto_register_policy_transforms=False,
    )
    rates = []
    start = None
    for batch in collector:
        now = time.perf_counter()
        if start is not None:
            rates.append(batch.numel() / (now - start))
        start = time.perf_counter()
    collector.shutdown()
    return rates


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=16)
    parser.add_argument("--max-steps", type=int, default=1000, help="control steps per episode")
    parser.add_argument("--steps", type=int, default=500, help="timed env steps per env and round")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--torch-threads", type=int, default=1)
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument("--height-bounds", type=float, nargs=2, default=(-100.0, 100.0))
    parser.add_argument("--start", default="atomic", help="start morphology of the co-evolution env")
    parser.add_argument(
        "--collector",
        type=int,
        default=0,
        metavar="T",
        help="time a Collector with the random policy, T steps per batch, --rounds batches",
    )
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    torch.manual_seed(0)
    torch.set_num_threads(args.torch_threads)
    common = dict(
        batch_size=[args.batch],
        max_control_steps=args.max_steps,
        healthy_z=tuple(args.height_bounds),
        num_threads=args.threads,
        seed=0,
    )
    if args.collector:
        env = TransformedEnv(
            AntNavigation(morphology=args.start, **common), Compose(StructureStage(5), AttributeStage(1))
        )
        rates = measure_collector(env, args.collector, args.rounds)
        logger.info(json.dumps({"collector_frames_per_s": median_of(rates), "rounds": rates, "config": vars(args)}))
        env.close()
        return
    fixed = AntNavigation(morphology="ant", **common)
    base = AntNavigation(morphology=args.start, **common)
    coevo = TransformedEnv(base, Compose(StructureStage(5), AttributeStage(1)))
    _, coevo_td = measure(coevo, 6, warmup=0)  # one design phase: the bodies below
    evolved = AntNavigation(morphology=[base.morphology(i) for i in range(args.batch)], **common)
    envs = {"fixed": fixed, "coevo": coevo, "fixed_evolved": evolved}
    state = {"fixed": None, "coevo": coevo_td, "fixed_evolved": None}
    rounds: dict[str, list[dict[str, float]]] = {name: [] for name in envs}
    for _ in range(args.rounds):
        for name, env in envs.items():
            figures, state[name] = measure(env, args.steps, td=state[name])
            rounds[name].append(figures)

    median = median_of

    def rate(name: str, i: int) -> float:
        return rounds[name][i]["control_steps_per_s"]

    results = {
        name: {"control_steps_per_s": median([rate(name, i) for i in range(args.rounds)]), "rounds": rounds[name]}
        for name in envs
    }
    results["ratio_vs_fixed_ant"] = median([rate("coevo", i) / rate("fixed", i) for i in range(args.rounds)])
    results["ratio_vs_fixed_evolved"] = median(
        [rate("coevo", i) / rate("fixed_evolved", i) for i in range(args.rounds)]
    )
    results["evolved_nodes"] = [base.morphology(i).num_nodes for i in range(args.batch)]
    results["config"] = vars(args)
    logger.info(json.dumps(results, indent=2))
    for env in envs.values():
        env.close()


if __name__ == "__main__":
    main()
