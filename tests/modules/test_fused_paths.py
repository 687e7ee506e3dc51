"""The fused fast paths of Eq. 2 and Eqs. 41-45 compute what the plain compositions compute.

Float64, values and gradients (inputs and parameters): the fused Gram triangle against
``signed_log1p`` of ``index_select`` of ``B^T B``; the split MLP (first layer per
block, last layer per output block) against the MLP on concatenated invariants; the
packed messages and update (linear parts per node, gathered) against concatenated
edge features. Each also runs without a graph (inference), which takes the plain
branch of the Gram triangle.
"""

from __future__ import annotations

import pytest
import torch

from equievo import keys
from equievo.modules.message_passing import SubequivariantMessagePassing
from equievo.modules.packed import PackedGraph
from equievo.modules.subequivariant import SubequivariantFunction, gram_triangle, signed_log1p
from equievo.testing import random_graph_batch

TOL = dict(atol=1e-12, rtol=1e-10)


def _plain_gram(basis: torch.Tensor) -> torch.Tensor:
    k = basis.shape[-1]
    rows, cols = torch.triu_indices(k, k)
    return signed_log1p((basis.transpose(-1, -2) @ basis).flatten(-2).index_select(-1, rows * k + cols))


def _grads(out, inputs):
    weight = torch.linspace(-1, 1, out.numel(), dtype=out.dtype).reshape(out.shape)
    total = (out * weight).sum()
    return torch.autograd.grad(total, inputs, retain_graph=True, allow_unused=True, materialize_grads=True)


@pytest.mark.parametrize("shape", [(7, 3, 4), (2, 5, 3, 16), (3, 3, 1)])
def test_gram_triangle_matches_plain(shape):
    gen = torch.Generator().manual_seed(0)
    basis = torch.randn(*shape, generator=gen, dtype=torch.float64, requires_grad=True)
    with torch.no_grad():
        basis[0] = 0.0  # sign(0) and the slope at 0
    fused, plain = gram_triangle(basis), _plain_gram(basis)
    torch.testing.assert_close(fused, plain, **TOL)
    torch.testing.assert_close(_grads(fused, basis), _grads(plain, basis), **TOL)


def test_gram_triangle_gradcheck_and_negative_control():
    basis = torch.randn(4, 3, 5, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(gram_triangle, (basis,))
    # negative control: a backward without the diagonal doubling is caught
    fused = gram_triangle(basis)
    half = _grads(fused, basis)[0]
    k = basis.shape[-1]
    rows, cols = torch.triu_indices(k, k)
    wrong = torch.where(rows == cols, 0.5, 1.0).to(basis.dtype)  # counts the diagonal once
    off = _grads(_plain_gram(basis) * wrong + (_plain_gram(basis) * (1 - wrong)).detach(), basis)[0]
    assert not torch.allclose(half, off)


@pytest.mark.parametrize("basis_vectors", [None, 6])
def test_split_mlp_matches_concatenated(basis_vectors):
    torch.manual_seed(0)
    f = SubequivariantFunction(5, 4, 3, 2, (8, 7), basis_vectors).double()
    z = torch.randn(6, 2, 3, 5, dtype=torch.float64, requires_grad=True)
    h = torch.randn(6, 2, 4, dtype=torch.float64, requires_grad=True)
    g = torch.tensor([0.0, 0.0, -1.0], dtype=torch.float64)
    vec, sca = f(z, h, g)

    basis = f.basis(z, g)
    out = f.mlp(torch.cat([_plain_gram(basis), h], dim=-1))
    k = f.basis_width
    coeff, ref_sca = out.split([k * 3, 2], dim=-1)
    ref_vec = basis @ coeff.unflatten(-1, (k, 3))
    params = [z, h, *f.parameters()]
    torch.testing.assert_close(vec, ref_vec, **TOL)
    torch.testing.assert_close(sca, ref_sca, **TOL)
    total, ref_total = torch.cat([vec.flatten(-2), sca], -1), torch.cat([ref_vec.flatten(-2), ref_sca], -1)
    for a, b in zip(_grads(total, params), _grads(ref_total, params), strict=True):
        torch.testing.assert_close(a, b, **TOL)
    with torch.no_grad():  # inference: the plain branch of the Gram triangle
        nv, ns = f(z, h, g)
    torch.testing.assert_close(nv, vec.detach(), **TOL)
    torch.testing.assert_close(ns, sca.detach(), **TOL)


@pytest.mark.parametrize("basis_vectors", [None, 5])
@pytest.mark.parametrize("read", ["all", "root"])
def test_packed_messages_and_update_match_concatenated(basis_vectors, read):
    gen = torch.Generator().manual_seed(1)
    x = random_graph_batch(5, 7, 3, 2, 1, min_nodes=1, generator=gen, dtype=torch.float64)
    graph = PackedGraph.from_padded(x.get(keys.PARENT), x.get(keys.NODE_MASK))
    level = graph.plan(2, read).levels[0]
    torch.manual_seed(2)
    layer = SubequivariantMessagePassing(4, 3, (6,), basis_vectors).double()
    r = graph.num_real
    z = torch.randn(r, 3, 4, dtype=torch.float64, requires_grad=True)
    h = torch.randn(r, 3, dtype=torch.float64, requires_grad=True)
    p = torch.randn(r, 3, dtype=torch.float64, requires_grad=True)
    g = torch.tensor([0.0, 0.0, -1.0], dtype=torch.float64).expand(r, 3)
    params = [z, h, p, *layer.phi.parameters()]

    m_vec, m_sca = layer.packed_messages(z, h, p, g, level)
    ref_vec, ref_sca = layer.messages(*layer.packed_edge_features(z, h, p, g, level))
    torch.testing.assert_close(m_vec, ref_vec, **TOL)
    torch.testing.assert_close(m_sca, ref_sca, **TOL)
    out, ref = torch.cat([m_vec.flatten(-2), m_sca], -1), torch.cat([ref_vec.flatten(-2), ref_sca], -1)
    for a, b in zip(_grads(out, params), _grads(ref, params), strict=True):
        torch.testing.assert_close(a, b, **TOL)

    zk, hk, gk = level.kept(z), level.kept(h), level.kept(g)
    agg_vec = torch.randn(zk.shape, dtype=torch.float64, generator=gen).requires_grad_()
    agg_sca = torch.randn(hk.shape, dtype=torch.float64, generator=gen).requires_grad_()
    new_z, new_h = layer.packed_update(zk, hk, agg_vec, agg_sca, gk)
    dz, dh = layer.psi(torch.cat([agg_vec, zk], -1), torch.cat([agg_sca, hk], -1), gk)
    torch.testing.assert_close(new_z, zk + dz, **TOL)
    torch.testing.assert_close(new_h, hk + dh, **TOL)
    params = [z, h, agg_vec, agg_sca, *layer.psi.parameters()]
    out = torch.cat([new_z.flatten(-2), new_h], -1)
    ref = torch.cat([(zk + dz).flatten(-2), hk + dh], -1)
    for a, b in zip(_grads(out, params), _grads(ref, params), strict=True):
        torch.testing.assert_close(a, b, **TOL)
    with torch.inference_mode():
        inf_vec, inf_sca = layer.packed_messages(z, h, p, g, level)
    torch.testing.assert_close(inf_vec, m_vec.detach(), **TOL)
    torch.testing.assert_close(inf_sca, m_sca.detach(), **TOL)
