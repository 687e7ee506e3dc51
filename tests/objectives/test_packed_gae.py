"""GAE's whole-batch critic pass runs the packed critic and matches the padded reference."""

from __future__ import annotations

import torch

from equievo import keys
from equievo.modules import make_critic
from equievo.objectives import make_advantage_module
from equievo.testing import random_graph_batch

B, T, S, C, N = 3, 5, 6, 8, 7


def _trajectories(seed=0):
    """``[B, T]`` transitions, ``next`` the following observation, one episode end."""
    obs = random_graph_batch(
        B * (T + 1), N, S, C, 5, min_nodes=2, dtype=torch.float64, generator=torch.Generator().manual_seed(seed)
    ).reshape(B, T + 1)
    root, nxt = obs[:, :T].clone(), obs[:, 1:].clone()
    done = torch.zeros(B, T, 1, dtype=torch.bool)
    done[1, 2] = True
    nxt.set(keys.REWARD, torch.randn(B, T, 1, dtype=torch.float64, generator=torch.Generator().manual_seed(1)))
    nxt.set(keys.DONE, done)
    nxt.set(keys.TERMINATED, done.clone())
    root.set("next", nxt)
    return root


def test_gae_packed_critic_matches_padded_reference():
    torch.manual_seed(0)
    fast = make_critic(method="equievo", num_scalars=S, num_vectors=C).double()
    ref = make_critic(method="equievo", num_scalars=S, num_vectors=C, packed=False).double()
    ref.load_state_dict(fast.state_dict())
    ref.frame.packed = False
    assert fast.packed and fast.prune and fast.frame.packed and fast.frame.prune
    out = []
    for critic in (fast, ref):
        batch = _trajectories()
        with torch.no_grad():
            make_advantage_module(critic)(batch)
        out.append(batch)
    for key in (keys.ADVANTAGE, keys.VALUE_TARGET, keys.STATE_VALUE):
        torch.testing.assert_close(out[0].get(key), out[1].get(key), atol=1e-10, rtol=1e-10)
    assert out[0].get(keys.ADVANTAGE).abs().sum() > 0


def test_gae_chunked_critic_calls_match_one_call():
    torch.manual_seed(0)
    critic = make_critic(method="equievo", num_scalars=S, num_vectors=C).double()
    out = []
    for chunk in (None, 4, 2048):
        batch = _trajectories()
        with torch.no_grad():
            make_advantage_module(critic, critic_chunk_size=chunk)(batch)
        out.append(batch)
    for other in out[1:]:
        for key in (keys.ADVANTAGE, keys.VALUE_TARGET, keys.STATE_VALUE):
            torch.testing.assert_close(other.get(key), out[0].get(key), atol=1e-10, rtol=1e-10)


def test_flat_batch_module_rejects_bad_chunk():
    import pytest

    from equievo.objectives.advantage import FlatBatchModule

    with pytest.raises(ValueError, match="chunk_size"):
        FlatBatchModule(make_critic(method="plain", num_scalars=S, num_vectors=C, plain_network="gnn"), chunk_size=0)
