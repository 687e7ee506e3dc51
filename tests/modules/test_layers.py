"""Equivariance of Eq. 2, Eqs. 41-45 and the GNN stack; masking of the graph layers."""

from __future__ import annotations

import pytest
import torch

from equievo import keys
from equievo.modules import (
    JSMLP,
    GraphConvNet,
    SubequivariantFunction,
    SubequivariantGNN,
    SubequivariantMessagePassing,
)
from equievo.modules.graph import neighbour_sum
from equievo.testing import assert_equivariant, random_graph_batch, random_og3_element, rotation_x

DTYPES = [torch.float64, torch.float32]
GRAPH_ARGS = (keys.NODE_VECTORS, keys.NODE_SCALARS, keys.NODE_POSITIONS, keys.GRAVITY, keys.PARENT, keys.NODE_MASK)
GRAPH_AXES = [-2, None, -1, None, None, None]


def graph_args(td):
    return [td.get(k) for k in GRAPH_ARGS]


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("reflect", [False, True])
@pytest.mark.parametrize("basis", [None, 4])
def test_subequivariant_function_equivariant(dtype, reflect, basis):
    torch.manual_seed(0)
    gen = torch.Generator().manual_seed(1)
    f = SubequivariantFunction(5, 6, 4, 3, basis_vectors=basis).to(dtype)
    z, h = torch.randn(7, 3, 5, dtype=dtype), torch.randn(7, 6, dtype=dtype)
    g = torch.tensor([0.0, 0.0, -1.0], dtype=dtype).expand(7, 3)
    rot, _ = random_og3_element(gen, dtype, reflect=reflect)
    assert_equivariant(f, [z, h, g], [-2, None, None], [-2, None], rot)


def test_subequivariant_function_shapes_and_errors():
    f = SubequivariantFunction(2, 3, 5, 4)
    z, h = f(torch.randn(2, 6, 3, 2), torch.randn(2, 6, 3), torch.tensor([0.0, 0.0, -1.0]))
    assert z.shape == (2, 6, 3, 5) and h.shape == (2, 6, 4)
    with pytest.raises(ValueError, match="z: expected"):
        f(torch.randn(6, 3, 3), torch.randn(6, 3), torch.tensor([0.0, 0.0, -1.0]))


def test_subequivariant_function_not_e3_equivariant():
    """Gravity enters as a fixed vector: a tilt (rotation about x) is not a symmetry."""
    torch.manual_seed(0)
    f = SubequivariantFunction(3, 2, 2, 2).double()
    z, h = torch.randn(5, 3, 3, dtype=torch.float64), torch.randn(5, 2, dtype=torch.float64)
    g = torch.tensor([0.0, 0.0, -1.0], dtype=torch.float64).expand(5, 3)
    with pytest.raises(AssertionError, match="not equivariant"):
        assert_equivariant(f, [z, h, g], [-2, None, None], [-2, None], rotation_x(0.7, torch.float64))


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("reflect", [False, True])
def test_message_passing_layer_equivariant(dtype, reflect):
    torch.manual_seed(0)
    td = random_graph_batch(5, 7, 6, 16, dtype=dtype, generator=torch.Generator().manual_seed(2))
    layer = SubequivariantMessagePassing(16, 6).to(dtype)
    z, h, p, g, parent, mask = graph_args(td)
    rot, _ = random_og3_element(torch.Generator().manual_seed(3), dtype, reflect=reflect)
    assert_equivariant(layer, [z, h, p, g, parent, mask], GRAPH_AXES, [-2, None], rot)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("seed", [0, 1])
def test_gnn_equivariant(dtype, seed):
    torch.manual_seed(seed)
    td = random_graph_batch(4, 8, 6, 5, dtype=dtype, generator=torch.Generator().manual_seed(seed))
    gnn = SubequivariantGNN(5, 6).to(dtype)
    rot, _ = random_og3_element(torch.Generator().manual_seed(seed + 10), dtype)
    assert_equivariant(gnn, graph_args(td), GRAPH_AXES, [-2, None], rot)


def test_gnn_changes_under_tilt():
    torch.manual_seed(0)
    td = random_graph_batch(4, 8, 6, 5, dtype=torch.float64)
    gnn = SubequivariantGNN(5, 6).double()
    with pytest.raises(AssertionError, match="not equivariant"):
        assert_equivariant(gnn, graph_args(td), GRAPH_AXES, [-2, None], rotation_x(0.5, torch.float64))


def _perturb_padding(td):
    out = td.clone()
    pad = ~out.get(keys.NODE_MASK)
    for key in (keys.NODE_VECTORS, keys.NODE_SCALARS, keys.NODE_POSITIONS):
        value = out.get(key)
        noise = torch.randn_like(value) * 100.0
        shape = pad.shape + (1,) * (value.ndim - 2)
        out.set(key, torch.where(pad.reshape(shape), noise, value))
    parent = out.get(keys.PARENT)
    out.set(keys.PARENT, torch.where(pad, torch.zeros_like(parent), parent))
    return out


def test_padding_does_not_leak():
    torch.manual_seed(0)
    td = random_graph_batch(6, 9, 6, 5, min_nodes=2, dtype=torch.float64)
    assert (~td.get(keys.NODE_MASK)).any()
    other = _perturb_padding(td)
    gnn = SubequivariantGNN(5, 6).double()
    mask = td.get(keys.NODE_MASK)
    z0, h0 = gnn(*graph_args(td))
    z1, h1 = gnn(*graph_args(other))
    torch.testing.assert_close(z0[mask], z1[mask])
    torch.testing.assert_close(h0[mask], h1[mask])
    assert z1[~mask].abs().max() == 0 and h1[~mask].abs().max() == 0
    conv = GraphConvNet(6, (8, 8)).double()
    parent = td.get(keys.PARENT)
    c0 = conv(td.get(keys.NODE_SCALARS), parent, mask)
    c1 = conv(other.get(keys.NODE_SCALARS), other.get(keys.PARENT), mask)
    torch.testing.assert_close(c0, c1)


def test_neighbour_sum_matches_loop():
    td = random_graph_batch(3, 6, 2, 1, min_nodes=2)
    parent, mask = td.get(keys.PARENT), td.get(keys.NODE_MASK)
    x = torch.randn(3, 6, 2)
    out = neighbour_sum(x, parent, mask)
    ref = torch.zeros_like(x)
    for b in range(3):
        for i in range(6):
            p = int(parent[b, i])
            if mask[b, i] and p >= 0:
                ref[b, i] += x[b, p]
                ref[b, p] += x[b, i]
    torch.testing.assert_close(out, ref)


def test_jsmlp_uses_one_weight_set_per_slot():
    torch.manual_seed(0)
    head = JSMLP(4, 3, (5,), 2)
    x = torch.randn(1, 1, 3).expand(2, 4, 3)
    out = head(x)
    assert out.shape == (2, 4, 2)
    assert not torch.allclose(out[:, 0], out[:, 1])  # same input, different slot weights
