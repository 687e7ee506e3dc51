"""Eqs. 41-45 against a direct computation: one loop iteration per node and directed edge.

The layer computes every edge of the batch at once (and may pack, prune or fuse the
work); the reference below follows the paper's text literally, node by node, calling
the layer's own ``phi_g`` and ``psi_g`` (Eq. 2) on the explicitly assembled inputs:

* Eq. 41: ``z_ij = [p_j - p_i, z_i, z_j]`` for receiver ``i`` and sender ``j``;
* Eq. 42: ``h_ij = [||p_j - p_i||, h_i, h_j]``;
* Eq. 43: ``(m_ij, m'_ij) = phi_g(z_ij, h_ij)``;
* Eq. 44: ``m_i = sum_{j in N(i)} m_ij`` over the tree neighbours (parent and children);
* Eq. 45: ``(z_i, h_i) <- (z_i, h_i) + psi_g([m_i, z_i], [m'_i, h_i])``.

A layer that swapped receiver and sender would still be equivariant, so only a value
test can catch it; the negative control shows that the reference notices such a swap.
"""

from __future__ import annotations

import pytest
import torch

from equievo.modules.message_passing import SubequivariantMessagePassing
from equievo.testing import random_parents

B, N, M, D = 3, 6, 4, 5


def _inputs(seed: int = 0):
    gen = torch.Generator().manual_seed(seed)
    num_nodes = torch.tensor([6, 4, 1])
    parent = random_parents(B, N, num_nodes, gen)
    node_mask = torch.arange(N)[None] < num_nodes[:, None]
    mask = node_mask.double()
    z = torch.randn(B, N, 3, M, generator=gen, dtype=torch.float64) * mask[..., None, None]
    h = torch.randn(B, N, D, generator=gen, dtype=torch.float64) * mask[..., None]
    p = torch.randn(B, N, 3, generator=gen, dtype=torch.float64) * mask[..., None]
    p[:, 0] = 0.0  # positions are relative to the root
    g = torch.tensor([0.0, 0.0, -1.0], dtype=torch.float64).expand(B, 3)
    return z, h, p, g, parent, node_mask


def _neighbours(parent: torch.Tensor, node_mask: torch.Tensor, b: int, i: int) -> list[int]:
    rows = [int(parent[b, i])] if int(parent[b, i]) >= 0 else []
    return rows + [j for j in range(N) if bool(node_mask[b, j]) and int(parent[b, j]) == i]


def reference_layer(layer, z, h, p, g, parent, node_mask, swap: bool = False):
    """Eqs. 41-45 node by node; ``swap=True`` exchanges receiver and sender (wrong)."""
    z_out, h_out = torch.zeros_like(z), torch.zeros_like(h)
    for b in range(B):
        for i in range(N):
            if not bool(node_mask[b, i]):
                continue
            m_vec = z.new_zeros(3, M)
            m_sca = h.new_zeros(D)
            for j in _neighbours(parent, node_mask, b, i):
                r, s = (j, i) if swap else (i, j)
                rel = (p[b, s] - p[b, r])[:, None]
                z_ij = torch.cat([rel, z[b, r], z[b, s]], dim=-1)  # Eq. 41
                h_ij = torch.cat([rel.norm().reshape(1), h[b, r], h[b, s]])  # Eq. 42
                vec, sca = layer.phi(z_ij[None], h_ij[None], g[b][None])  # Eq. 43
                m_vec, m_sca = m_vec + vec[0], m_sca + sca[0]  # Eq. 44
            dz, dh = layer.psi(
                torch.cat([m_vec, z[b, i]], dim=-1)[None], torch.cat([m_sca, h[b, i]])[None], g[b][None]
            )  # Eq. 45
            z_out[b, i], h_out[b, i] = z[b, i] + dz[0], h[b, i] + dh[0]
    return z_out, h_out


@pytest.mark.parametrize("basis_vectors", [None, 7])
def test_layer_matches_direct_computation(basis_vectors):
    torch.manual_seed(0)
    layer = SubequivariantMessagePassing(M, D, hidden=(16,), basis_vectors=basis_vectors).double()
    inputs = _inputs()
    with torch.no_grad():
        z_ref, h_ref = reference_layer(layer, *inputs)
        z, h = layer(*inputs)
    torch.testing.assert_close(z, z_ref, atol=1e-10, rtol=0)
    torch.testing.assert_close(h, h_ref, atol=1e-10, rtol=0)


def test_reference_detects_swapped_receiver_and_sender():
    torch.manual_seed(0)
    layer = SubequivariantMessagePassing(M, D, hidden=(16,), basis_vectors=7).double()
    inputs = _inputs(seed=1)
    with torch.no_grad():
        z, h = layer(*inputs)
        z_swapped, h_swapped = reference_layer(layer, *inputs, swap=True)
    assert (z - z_swapped).abs().max() > 1e-3
    assert (h - h_swapped).abs().max() > 1e-3
