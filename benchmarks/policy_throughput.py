"""Forward / backward cost of each method's actor and critic, as ratios to "plain".

Measures (CPU, median over repeats after warm-up):
* actor and critic forward on a batch of 64 scenes of 32 nodes (no grad);
* forward + backward on a 2048-sample minibatch (log-probability of the stored actions
  and entropy of the actor's distribution, ``actor.get_dist``, and the critic value,
  summed and back-propagated), as in one PPO step.

Every scene has ``--real-nodes`` real nodes (default: all ``N``; e.g. 9 for the ant
padded to 32, where the networks' padding trimming pays off) and random stages.

Run ``python benchmarks/policy_throughput.py`` (``--quick`` for a smoke run).
"""

from __future__ import annotations

import argparse
import logging
import statistics
import sys
import time

import torch
from tensordict.nn import set_composite_lp_aggregate

from equievo import keys
from equievo.modules import make_actor, make_critic
from equievo.testing import random_graph_batch

logger = logging.getLogger("policy_throughput")
S, C, A = 26, 8, 5  # the AntNavigation layout (equievo.envs.morphology.observation)
CASES = {
    "plain": dict(
        method="plain", plain_network="gnn"
    ),  # the graph networks without a frame (the baseline of the ratios)
    "evo+goal": dict(method="evo", frame="goal"),
    "evo+heading": dict(method="evo", frame="heading", heading_channel=1),
    "equievo": dict(method="equievo"),
    "equievo+jsmlp": dict(method="equievo", jsmlp=True),
}


def _median_time(fn, repeats: int, warmup: int) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def measure(
    name: str,
    kwargs: dict,
    scenes: int,
    nodes: int,
    minibatch: int,
    repeats: int,
    warmup: int,
    real_nodes: int | None = None,
) -> dict:
    """Times one method's networks.

    Args:
        name: case name. kwargs: factory arguments.
        scenes: batch of the forward pass. nodes: ``N``.
        minibatch: batch of the forward + backward pass.
        repeats: timed repeats. warmup: untimed calls first.
        real_nodes: real nodes per scene (``None``: ``nodes``).

    Returns:
        Dict of median seconds.
    """
    jsmlp = kwargs.pop("jsmlp", False)
    torch.manual_seed(0)
    actor = make_actor(num_scalars=S, num_vectors=C, attribute_dim=A, max_nodes=nodes, jsmlp=jsmlp, **kwargs)
    critic = make_critic(num_scalars=S, num_vectors=C, **kwargs)
    gen = torch.Generator().manual_seed(0)
    real = nodes if real_nodes is None else real_nodes
    small = pad_graph(random_graph_batch(scenes, real, S, C, A, min_nodes=real, generator=gen), real, nodes)
    big = pad_graph(random_graph_batch(minibatch, real, S, C, A, min_nodes=real, generator=gen), real, nodes)
    with torch.no_grad():
        actor(big)

    def actor_fwd():
        with torch.no_grad():
            actor(small.clone(False))

    def critic_fwd():
        with torch.no_grad():
            critic(small.clone(False))

    def train_step():
        dist = actor.get_dist(big)
        with set_composite_lp_aggregate(True):  # one summed value per sample
            lp, ent = dist.log_prob(big), dist.entropy()
        value = critic(big.clone(False)).get(keys.STATE_VALUE)
        (lp.mean() + ent.mean() + value.mean()).backward()

    return {
        "actor_fwd": _median_time(actor_fwd, repeats, warmup),
        "critic_fwd": _median_time(critic_fwd, repeats, warmup),
        "train_step": _median_time(train_step, max(1, repeats // 4), max(1, warmup // 2)),
    }


def pad_graph(td, real: int, nodes: int):
    """Pads every ``[B, real, ...]`` node entry of a graph batch with padding rows up to ``nodes``."""
    out = td.clone()
    for key in td.keys(True, True):
        value = td.get(key)
        if value.ndim >= 2 and value.shape[1] == real < nodes and key not in (keys.GRAVITY, keys.GOAL):
            fill = -1 if key == keys.PARENT else 0
            pad = torch.full((value.shape[0], nodes - value.shape[1], *value.shape[2:]), fill, dtype=value.dtype)
            out.set(key, torch.cat([value, pad], dim=1))
    return out


def main(argv: list[str] | None = None) -> dict[str, dict]:
    """Runs the benchmark and logs a table of ratios to "plain".

    Args:
        argv: command-line arguments (``--quick``, ``--threads``).

    Returns:
        ``{case: {metric: seconds, metric + "_ratio": ratio}}``.
    """
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--quick", action="store_true", help="tiny sizes and few repeats (smoke test)")
    parser.add_argument("--threads", type=int, default=None, help="torch.set_num_threads")
    parser.add_argument("--real-nodes", type=int, default=None, help="real nodes per scene (default: all)")
    args = parser.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    if args.quick:
        sizes = dict(scenes=4, nodes=8, minibatch=32, repeats=2, warmup=1)
    else:
        sizes = dict(scenes=64, nodes=32, minibatch=2048, repeats=30, warmup=5)
    results = {name: measure(name, dict(kw), real_nodes=args.real_nodes, **sizes) for name, kw in CASES.items()}
    base = results["plain"]
    lines = [f"{'case':<16}{'actor fwd':>18}{'critic fwd':>18}{'fwd+bwd 2048':>18}"]
    for name, res in results.items():
        for metric in ("actor_fwd", "critic_fwd", "train_step"):
            res[metric + "_ratio"] = res[metric] / base[metric]
        lines.append(
            f"{name:<16}"
            + "".join(
                f"{res[m] * 1e3:9.2f} ms x{res[m + '_ratio']:5.2f}" for m in ("actor_fwd", "critic_fwd", "train_step")
            )
        )
    logger.info(
        "policy throughput (%s, real nodes %s, %d threads)\n%s",
        sizes,
        args.real_nodes or sizes["nodes"],
        torch.get_num_threads(),
        "\n".join(lines),
    )
    return results


if __name__ == "__main__":
    logging.basicConfig(level=logging.INFO, format="%(message)s", stream=sys.stdout)
    main()
