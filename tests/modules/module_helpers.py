"""Shared builders for the module tests."""

from __future__ import annotations

import torch
from tensordict.nn import set_composite_lp_aggregate
from torchrl.envs.utils import ExplorationType, set_exploration_type

from equievo import keys
from equievo.modules import make_actor, make_critic
from equievo.testing import random_graph_batch

S, C, A, N = 6, 8, 5, 8
PARAM_KEYS = (keys.LOC, keys.SCALE, keys.STRUCTURE_LOGITS, keys.ATTRIBUTE_LOC, keys.ATTRIBUTE_SCALE)
ACTION_KEYS = (keys.ACTION, keys.STRUCTURE_ACTION, keys.ATTRIBUTE_ACTION)


def build_actor(method="equievo", dtype=torch.float64, **kwargs):
    torch.manual_seed(0)
    kwargs.setdefault("plain_network", "gnn")  # these tests are of the graph networks (the MLP: test_plain_network.py)
    actor = make_actor(method=method, num_scalars=S, num_vectors=C, attribute_dim=A, max_nodes=N, **kwargs)
    return actor.to(dtype)


def build_critic(method="equievo", dtype=torch.float64, **kwargs):
    torch.manual_seed(1)
    kwargs.setdefault("plain_network", "gnn")
    return make_critic(method=method, num_scalars=S, num_vectors=C, **kwargs).to(dtype)


def log_prob_and_entropy(policy, td):
    """``[*B]`` log-probability of the stored samples and entropy, by TorchRL's protocol.

    ``policy.get_dist(td)`` and the composite distribution's summed log-probability
    and entropy (``set_composite_lp_aggregate(True)``).
    """
    dist = policy.get_dist(td)
    with set_composite_lp_aggregate(True):
        return dist.log_prob(td), dist.entropy()


def deterministic_outputs(actor):
    """Distribution parameters and deterministic actions of ``actor`` as a tuple."""

    def fn(td):
        with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
            out = actor(td.clone())
        return tuple(out.get(k).to(torch.float64) for k in PARAM_KEYS + ACTION_KEYS)

    return fn


def padded_graph(batch, real_nodes, num_nodes, seed=0, stage=None, dtype=torch.float64, min_nodes=2):
    """A random graph batch with at most ``real_nodes`` real nodes, padded to ``num_nodes`` rows."""
    td = random_graph_batch(
        batch,
        real_nodes,
        S,
        C,
        A,
        min_nodes=min_nodes,
        stage=stage,
        dtype=dtype,
        generator=torch.Generator().manual_seed(seed),
    )
    out = td.clone()
    for key in td.keys(True, True):
        value = td.get(key)
        if value.ndim >= 2 and value.shape[1] == real_nodes:
            fill = -1 if key == keys.PARENT else 0
            pad = torch.full((batch, num_nodes - real_nodes, *value.shape[2:]), fill, dtype=value.dtype)
            out.set(key, torch.cat([value, pad], dim=1))
    return out
