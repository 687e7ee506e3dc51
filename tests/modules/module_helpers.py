"""Shared builders for the module tests."""

from __future__ import annotations

import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from equievo import keys
from equievo.modules import make_actor, make_critic
from equievo.testing import random_graph_batch

S, C, A, N = 6, 8, 5, 8
PARAM_KEYS = (keys.LOC, keys.SCALE, keys.STRUCTURE_LOGITS, keys.ATTRIBUTE_LOC, keys.ATTRIBUTE_SCALE)
ACTION_KEYS = (keys.ACTION, keys.STRUCTURE_ACTION, keys.ATTRIBUTE_ACTION)


def build_actor(method="equievo", dtype=torch.float64, **kwargs):
    torch.manual_seed(0)
    actor = make_actor(method=method, num_scalars=S, num_vectors=C, attribute_dim=A, max_nodes=N, **kwargs)
    return actor.to(dtype)


def build_critic(method="equievo", dtype=torch.float64, **kwargs):
    torch.manual_seed(1)
    return make_critic(method=method, num_scalars=S, num_vectors=C, **kwargs).to(dtype)


def deterministic_outputs(actor):
    """Distribution parameters and deterministic actions of ``actor`` as a tuple."""

    def fn(td):
        with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
            out = actor(td.clone())
        return tuple(out.get(k).to(torch.float64) for k in PARAM_KEYS + ACTION_KEYS)

    return fn
