"""The packed real-node path computes what the padded reference computes (float64).

Packing (``equievo.modules.packed``) and root pruning are fast paths: every test here
compares them with the padded layers, values and gradients, and checks that the fast
path keeps the equivariance the padded one has (with a negative control).
"""

from __future__ import annotations

import pytest
import torch
from module_helpers import C, N, S, build_actor, build_critic, log_prob_and_entropy, padded_graph

from equievo import keys
from equievo.episode import Stage
from equievo.modules import GraphConvNet, LocalReferenceFrame, SubequivariantGNN, SubequivariantMessagePassing
from equievo.modules.inputs import read_graph
from equievo.modules.packed import PackedGraph
from equievo.testing import assert_equivariant, random_og3_element

TOL = dict(atol=1e-10, rtol=1e-10)


def _inputs(batch=12, real=6, seed=0, **kwargs):
    return read_graph(padded_graph(batch, real, N, seed=seed, **kwargs))


def _with_empty_sample(inputs):
    """The same batch with sample 1's nodes all turned into padding (no root)."""
    mask = inputs.node_mask.clone()
    mask[1] = False
    parent = inputs.parent.clone()
    parent[1] = -1
    zero = lambda x: x * mask.reshape(*mask.shape, *([1] * (x.ndim - 2))).to(x.dtype)  # noqa: E731
    return inputs._replace(
        scalars=zero(inputs.scalars),
        vectors=zero(inputs.vectors),
        positions=zero(inputs.positions),
        parent=parent,
        node_mask=mask,
    )


def test_packed_graph_indices():
    x = _inputs()
    graph = PackedGraph.from_padded(x.parent, x.node_mask)
    assert graph.num_real == int(x.node_mask.sum())
    assert graph.child_rows.numel() == int((x.node_mask & (x.parent >= 0)).sum())
    # parent rows point at the right grid cells
    parent_cells = graph.flat_index[graph.parent_rows]
    child_cells = graph.flat_index[graph.child_rows]
    assert torch.equal(parent_cells % N, x.parent.reshape(-1)[child_cells])
    assert torch.equal(parent_cells // N, child_cells // N)
    packed = graph.pack(x.scalars)
    assert torch.equal(graph.unpack(packed), x.scalars * x.node_mask[..., None])
    wide = graph.unpack(packed, N + 3)
    assert wide.shape == (12, N + 3, S) and torch.equal(wide[:, :N], graph.unpack(packed))
    root_vals = graph.at_roots(packed, torch.arange(graph.num_real))
    assert torch.equal(root_vals, x.scalars[:, 0])


def test_plan_root_sets_shrink_to_the_root():
    x = _inputs()
    graph = PackedGraph.from_padded(x.parent, x.node_mask)
    plan = graph.plan(3, "root")
    assert torch.equal(graph.slot[plan.output_rows], torch.zeros(12, dtype=torch.long))
    sizes = [plan.input_rows.numel()] + [level.num_out for level in plan.levels]
    assert sizes == sorted(sizes, reverse=True) and sizes[-1] == 12 and sizes[0] <= graph.num_real
    with pytest.raises(ValueError, match="read"):
        graph.plan(2, "leaves")


@pytest.mark.parametrize("basis", [None, 4])
def test_packed_layer_matches_padded(basis):
    torch.manual_seed(0)
    x = _inputs()
    layer = SubequivariantMessagePassing(4, 5, basis_vectors=basis).double()
    z = torch.randn(*x.node_mask.shape, 3, 4, dtype=torch.float64) * x.node_mask[..., None, None]
    h = torch.randn(*x.node_mask.shape, 5, dtype=torch.float64) * x.node_mask[..., None]
    z.requires_grad_(True)
    ref_z, ref_h = layer(z, h, x.positions, x.gravity, x.parent, x.node_mask)
    graph = PackedGraph.from_padded(x.parent, x.node_mask)
    (level,) = graph.plan(1, "all").levels
    out_z, out_h, _, _ = layer.forward_packed(
        graph.pack(z), graph.pack(h), graph.pack(x.positions), graph.per_node(x.gravity), level
    )
    torch.testing.assert_close(graph.unpack(out_z), ref_z, **TOL)
    torch.testing.assert_close(graph.unpack(out_h), ref_h, **TOL)
    (g_ref,) = torch.autograd.grad(ref_z.square().sum() + ref_h.sum(), z)
    (g_out,) = torch.autograd.grad(out_z.square().sum() + out_h.sum(), z)
    torch.testing.assert_close(g_out, g_ref, **TOL)


@pytest.mark.parametrize("layers", [1, 2, 3])
def test_root_pruned_gnn_matches_unpruned_and_padded(layers):
    torch.manual_seed(0)
    x = _inputs(real=7)
    gnn = SubequivariantGNN(C, S, 4, 6, num_layers=layers, basis_vectors=5).double()
    ref_z, ref_h = gnn(x.vectors, x.scalars, x.positions, x.gravity, x.parent, x.node_mask)
    graph = PackedGraph.from_padded(x.parent, x.node_mask)
    roots = {}
    for read in ("all", "root"):
        plan = graph.plan(layers, read)
        rows = plan.input_rows
        z, h = gnn.forward_packed(
            graph.pack(x.vectors, rows),
            graph.pack(x.scalars, rows),
            graph.pack(x.positions, rows),
            graph.per_node(x.gravity, rows),
            plan,
        )
        if read == "all":
            torch.testing.assert_close(graph.unpack(z), ref_z, **TOL)
            torch.testing.assert_close(graph.unpack(h), ref_h, **TOL)
        roots[read] = (graph.at_roots(z, plan.output_rows), graph.at_roots(h, plan.output_rows))
    for a, b, ref in zip(roots["root"], roots["all"], (ref_z[:, 0], ref_h[:, 0]), strict=True):
        torch.testing.assert_close(a, ref, **TOL)
        torch.testing.assert_close(a, b, **TOL)


def test_packed_graph_conv_matches_padded_and_pruned_root():
    torch.manual_seed(0)
    x = _inputs()
    net = GraphConvNet(S, (7, 5, 4)).double()
    ref = net(x.scalars, x.parent, x.node_mask)
    graph = PackedGraph.from_padded(x.parent, x.node_mask)
    out = net.forward_packed(graph.pack(x.scalars), graph.plan(3, "all"))
    torch.testing.assert_close(graph.unpack(out), ref, **TOL)
    plan = graph.plan(3, "root")
    pruned = net.forward_packed(graph.pack(x.scalars, plan.input_rows), plan)
    torch.testing.assert_close(graph.at_roots(pruned, plan.output_rows), ref[:, 0], **TOL)


@pytest.mark.parametrize("empty_sample", [False, True])
def test_lrf_fast_paths_match_padded(empty_sample):
    torch.manual_seed(0)
    x = _inputs(real=7)
    if empty_sample:
        x = _with_empty_sample(x)
    frame = LocalReferenceFrame(C, S).double()
    args = (x.vectors.clone().requires_grad_(True), x.scalars, x.positions, x.gravity, x.parent, x.node_mask)
    results = {}
    for packed, prune in ((False, False), (True, False), (True, True)):
        frame.packed, frame.prune = packed, prune
        out = frame(*args)
        frame.zero_grad()
        (out * torch.arange(9.0, dtype=out.dtype).reshape(3, 3)).sum().backward()
        results[packed, prune] = (out, args[0].grad.clone(), [p.grad.clone() for p in frame.parameters()])
        args[0].grad = None
    ref = results[False, False]
    for key in ((True, False), (True, True)):
        got = results[key]
        torch.testing.assert_close(got[0], ref[0], **TOL)
        torch.testing.assert_close(got[1], ref[1], **TOL)
        for a, b in zip(got[2], ref[2], strict=True):
            torch.testing.assert_close(a, b, **TOL)


@pytest.mark.parametrize("reflect", [False, True])
def test_pruned_lrf_equivariant_with_negative_control(reflect):
    torch.manual_seed(0)
    x = _inputs(real=7)
    frame = LocalReferenceFrame(C, S).double()
    assert frame.packed and frame.prune  # the default is the fast path
    rot, _ = random_og3_element(torch.Generator().manual_seed(3), torch.float64, reflect=reflect)
    inputs = [x.vectors, x.scalars, x.positions, x.gravity, x.parent, x.node_mask]
    assert_equivariant(frame, inputs, [-2, None, -1, None, None, None], [-2], rot, atol=1e-5)
    # negative control: positions treated as invariant break the check
    with pytest.raises(AssertionError):
        assert_equivariant(frame, inputs, [-2, None, None, None, None, None], [-2], rot, atol=1e-5)


STAGES = [None, int(Stage.CONTROL)]


@pytest.mark.parametrize("method,jsmlp", [("equievo", False), ("equievo", True), ("plain", False)])
@pytest.mark.parametrize("stage", STAGES)
def test_packed_actor_matches_padded(method, jsmlp, stage):
    td = padded_graph(16, 6, N, seed=4, stage=stage)
    fast, ref = build_actor(method, jsmlp=jsmlp), build_actor(method, jsmlp=jsmlp, packed=False)
    if method == "equievo":
        ref.frame.packed = False
    outs = []
    for actor in (fast, ref):
        torch.manual_seed(5)
        out = actor(td.clone())
        lp, ent = log_prob_and_entropy(actor, out)
        (lp.sum() + ent.sum()).backward()
        outs.append((out, lp, ent, [p.grad for p in actor.parameters()]))
    (a, lp_a, ent_a, g_a), (b, lp_b, ent_b, g_b) = outs
    for key in fast.out_keys:
        torch.testing.assert_close(a.get(key), b.get(key), **TOL, msg=lambda m, k=key: f"{k}: {m}")
    torch.testing.assert_close(lp_a, lp_b, **TOL)
    torch.testing.assert_close(ent_a, ent_b, **TOL)
    for ga, gb in zip(g_a, g_b, strict=True):
        if ga is None or gb is None:
            assert ga is None and gb is None
        else:
            torch.testing.assert_close(ga, gb, **TOL)


@pytest.mark.parametrize("method", ["plain", "equievo"])
@pytest.mark.parametrize("prune", [False, True])
def test_packed_critic_matches_padded(method, prune):
    td = padded_graph(16, 6, N, seed=6)
    fast, ref = build_critic(method, prune=prune), build_critic(method, packed=False)
    if method == "equievo":
        fast.frame.prune = prune
        ref.frame.packed = False
    values = []
    for critic in (fast, ref):
        value = critic(td.clone()).get(keys.STATE_VALUE)
        value.square().sum().backward()
        values.append((value, [p.grad for p in critic.parameters()]))
    torch.testing.assert_close(values[0][0], values[1][0], **TOL)
    for ga, gb in zip(values[0][1], values[1][1], strict=True):
        torch.testing.assert_close(ga, gb, **TOL)


def test_fast_path_is_the_default():
    actor, critic = build_actor(), build_critic()
    assert actor.packed and critic.packed and critic.prune
    assert actor.frame.packed and actor.frame.prune and critic.frame.packed and critic.frame.prune


# --- LRF sizes reach the frame networks (network.vector_channels / scalar_channels) ---------


def _lrf_shapes(module):
    gnn = module.frame.gnn
    return gnn.layers[0].vector_channels, gnn.layers[0].scalar_channels, len(gnn.layers)


@pytest.mark.parametrize("build", [build_actor, build_critic])
def test_lrf_vector_channels_reach_the_frame(build):
    assert _lrf_shapes(build()) == (16, 32, 3)
    assert _lrf_shapes(build(lrf_vector_channels=5)) == (5, 32, 3)
    assert _lrf_shapes(build(lrf_vector_channels=(6, 6))) == (6, 32, 2)


@pytest.mark.parametrize("build", [build_actor, build_critic])
def test_lrf_scalar_channels_reach_the_frame(build):
    assert _lrf_shapes(build(lrf_scalar_channels=7)) == (16, 7, 3)
    assert _lrf_shapes(build(lrf_scalar_channels=(9, 9, 9, 9))) == (16, 9, 4)


@pytest.mark.parametrize("build", [build_actor, build_critic])
def test_lrf_layers_reach_the_frame(build):
    assert _lrf_shapes(build(lrf_layers=1)) == (16, 32, 1)
    module = build(lrf_layers=2, lrf_vector_channels=(4, 4), lrf_scalar_channels=(8, 8))
    assert _lrf_shapes(module) == (4, 8, 2)
    module(padded_graph(3, 4, N))  # the built network runs


def test_lrf_sizes_rejected_when_inconsistent():
    from equievo.modules.factories import make_frame

    with pytest.raises(ValueError, match="lrf_vector_channels"):
        build_actor(lrf_vector_channels=(4, 8))
    with pytest.raises(ValueError, match="disagree"):
        build_critic(lrf_vector_channels=(4, 4), lrf_layers=3)
    frame = make_frame("learned", S, C, lrf_vector_channels=3, lrf_layers=2)
    assert frame.w_u.shape == (3, 1) and len(frame.gnn.layers) == 2
    assert not hasattr(make_frame("goal", S, C, lrf_vector_channels=3), "gnn")  # ignored by other frames
