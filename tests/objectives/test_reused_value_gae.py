"""GAE with one value pass (``ReusedValueGAE``) gives TorchRL's two-pass values, resets included."""

from __future__ import annotations

import torch
from tensordict.nn import TensorDictModuleBase

from equievo import keys
from equievo.modules import make_critic
from equievo.objectives import make_advantage_module
from equievo.objectives.gae import ReusedValueGAE, next_equals_root
from equievo.testing import random_graph_batch

B, T, S, C, N = 3, 6, 6, 8, 7


def _trajectories(seed=0):
    """``[B, T]`` transitions; env 1 is reset after step 2 (its root at 3 is a new episode's start)."""
    obs = random_graph_batch(
        B * (T + 2), N, S, C, 5, min_nodes=2, dtype=torch.float64, generator=torch.Generator().manual_seed(seed)
    ).reshape(B, T + 2)
    root, nxt = obs[:, :T].clone(), obs[:, 1 : T + 1].clone()
    root[1, 3] = obs[1, T + 1]  # the reset observation, not next[1, 2]
    done = torch.zeros(B, T, 1, dtype=torch.bool)
    done[1, 2] = True
    truncated = done.clone()
    nxt.set(keys.REWARD, torch.randn(B, T, 1, dtype=torch.float64, generator=torch.Generator().manual_seed(1)))
    nxt.set(keys.DONE, done)
    nxt.set(keys.TERMINATED, torch.zeros_like(done))  # a truncation: the next value is bootstrapped
    nxt.set(keys.TRUNCATED, truncated)
    root.set("next", nxt)
    return root


class _Counting(TensorDictModuleBase):
    def __init__(self, module):
        super().__init__()
        self.module, self.in_keys, self.out_keys, self.samples = module, module.in_keys, module.out_keys, 0

    def forward(self, td):
        self.samples += td.numel()
        return self.module(td)


def test_next_equals_root_finds_the_reset():
    same = next_equals_root(_trajectories(), [keys.NODE_SCALARS, keys.NODE_VECTORS, keys.PARENT])
    expected = torch.ones(B, T - 1, dtype=torch.bool)
    expected[1, 2] = False
    assert torch.equal(same, expected)


def test_one_pass_matches_two_passes_and_evaluates_fewer_samples():
    torch.manual_seed(0)
    critic = make_critic(method="equievo", num_scalars=S, num_vectors=C).double()
    out, counted = [], []
    for reuse in (True, False):
        counting = _Counting(critic)
        gae = make_advantage_module(counting, reuse_next_values=reuse)
        assert isinstance(gae, ReusedValueGAE) == reuse
        batch = _trajectories()
        with torch.no_grad():
            gae(batch)
        out.append(batch)
        counted.append(counting.samples)
    for key in (keys.ADVANTAGE, keys.VALUE_TARGET, keys.STATE_VALUE, ("next", keys.STATE_VALUE)):
        torch.testing.assert_close(out[0].get(key), out[1].get(key), atol=1e-12, rtol=1e-12)
    assert counted == [B * T + B + 1, 2 * B * T]  # the roots, each last step, the reset
    # negative control: the reset's next value is not the following root's value
    values = out[0].get(keys.STATE_VALUE)
    assert not torch.allclose(out[0].get(("next", keys.STATE_VALUE))[1, 2], values[1, 3])
