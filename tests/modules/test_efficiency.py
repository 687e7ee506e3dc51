"""Work-saving paths compute what the plain paths compute: padding trimmed, heads per stage."""

from __future__ import annotations

import pytest
import torch
from module_helpers import N, build_actor, build_critic, log_prob_and_entropy, padded_graph

from equievo import keys
from equievo.episode import Stage
from equievo.modules import heads
from equievo.modules.inputs import pad_nodes, read_graph, real_rows

OUT_KEYS = (
    keys.ACTION,
    keys.ACTION_SAMPLE,
    keys.LOC,
    keys.SCALE,
    keys.STRUCTURE_ACTION,
    keys.STRUCTURE_LOGITS,
    keys.ATTRIBUTE_ACTION,
    keys.ATTRIBUTE_SAMPLE,
    keys.ATTRIBUTE_LOC,
    keys.ATTRIBUTE_SCALE,
    keys.LOG_PROB,
    keys.LRF,
)


def _run(actor, td, seed=5):
    torch.manual_seed(seed)
    with torch.no_grad():
        return actor(td.clone())


def test_real_rows_and_pad_nodes():
    mask = torch.tensor([[True, True, False, False], [True, False, False, False]])
    assert real_rows(mask) == 2
    assert real_rows(torch.tensor([[True, False, True, False]])) == 3  # last real row, not the count
    x = torch.randn(2, 2, 3)
    padded = pad_nodes(x, 4)
    assert padded.shape == (2, 4, 3) and torch.equal(padded[:, :2], x) and (padded[:, 2:] == 0).all()
    with pytest.raises(ValueError, match="at most 1"):
        pad_nodes(x, 1)
    td = padded_graph(3, 5, N)
    trimmed = read_graph(td, trim=True)
    assert trimmed.scalars.shape[1] == real_rows(td.get(keys.NODE_MASK)) <= 5
    assert read_graph(td).scalars.shape[1] == N


@pytest.mark.parametrize("method,jsmlp", [("plain", False), ("equievo", False), ("equievo", True), ("evo", None)])
def test_trimming_keeps_actor_outputs(method, jsmlp):
    kwargs = dict(frame="goal") if jsmlp is None else dict(jsmlp=jsmlp)
    full, trim = build_actor(method, trim_padding=False, **kwargs), build_actor(method, **kwargs)
    td = padded_graph(8, 5, N, seed=1)
    n = real_rows(td.get(keys.NODE_MASK))
    assert n < N
    a, b = _run(full, td), _run(trim, td)
    for key in OUT_KEYS:
        torch.testing.assert_close(b.get(key), a.get(key), atol=1e-6, rtol=1e-6, msg=lambda m, k=key: f"{k}: {m}")
    # Padded rows carry exactly what the untrimmed actor writes there: zero head outputs
    # (no head bias on padding), masked logits.
    for key in (keys.LOC, keys.ATTRIBUTE_LOC):
        assert (a.get(key)[:, n:] == 0).all()
    for key in (keys.LOC, keys.STRUCTURE_LOGITS, keys.ATTRIBUTE_LOC):
        torch.testing.assert_close(b.get(key)[:, n:], a.get(key)[:, n:], atol=1e-6, rtol=1e-6)
    lp_a, ent_a = log_prob_and_entropy(full, a)
    lp_b, ent_b = log_prob_and_entropy(trim, a)
    torch.testing.assert_close(lp_b, lp_a, atol=1e-6, rtol=1e-6)
    torch.testing.assert_close(ent_b, ent_a, atol=1e-6, rtol=1e-6)
    (lp_a.sum() + ent_a.sum()).backward()
    (lp_b.sum() + ent_b.sum()).backward()
    for (name, p), q in zip(full.named_parameters(), trim.parameters(), strict=True):
        torch.testing.assert_close(q.grad, p.grad, atol=1e-6, rtol=1e-6, msg=lambda m, k=name: f"{k}: {m}")


@pytest.mark.parametrize("method", ["plain", "equievo"])
def test_trimming_keeps_critic_value(method):
    full, trim = build_critic(method, trim_padding=False), build_critic(method)
    td = padded_graph(8, 5, N, seed=2)
    a = full(td.clone()).get(keys.STATE_VALUE)
    b = trim(td.clone()).get(keys.STATE_VALUE)
    torch.testing.assert_close(b, a, atol=1e-6, rtol=1e-6)


OWN_STAGE_KEYS = {
    int(Stage.CONTROL): (keys.LOC, keys.LRF),
    int(Stage.STRUCTURE): (keys.STRUCTURE_LOGITS,),
    int(Stage.ATTRIBUTE): (keys.ATTRIBUTE_LOC,),
}


@pytest.mark.parametrize("method,jsmlp", [("equievo", False), ("equievo", True), ("plain", False)])
def test_heads_run_per_stage(method, jsmlp):
    """A mixed batch gives each sample what a batch of its own stage gives it; neutral values elsewhere."""
    actor = build_actor(method, jsmlp=jsmlp)
    stage = torch.tensor([0, 1, 2, 2, 0, 1, 2, 0])
    td = padded_graph(8, 6, N, seed=4, stage=stage)
    mixed = _run(actor, td)
    for s, out_keys in OWN_STAGE_KEYS.items():
        idx = (stage == s).nonzero().squeeze(-1)
        alone = _run(actor, td[idx])  # one stage: no indexing, its own trimming
        for key in out_keys:
            torch.testing.assert_close(
                mixed.get(key)[idx], alone.get(key), atol=1e-6, rtol=1e-6, msg=lambda m, k=key: f"{k}: {m}"
            )
    lp, ent = log_prob_and_entropy(actor, mixed)
    torch.testing.assert_close(lp, mixed.get(keys.LOG_PROB))
    assert torch.isfinite(ent).all()
    is_c, is_s, is_a = stage == 2, stage == 0, stage == 1
    assert (mixed.get(keys.LOC)[~is_c] == 0).all() and mixed.get(keys.LOC)[is_c].abs().sum() > 0
    assert (mixed.get(keys.ATTRIBUTE_LOC)[~is_a] == 0).all() and mixed.get(keys.ATTRIBUTE_LOC)[is_a].abs().sum() > 0
    eye = torch.eye(3, dtype=torch.float64).expand(int((~is_c).sum()), 3, 3)
    assert torch.equal(mixed.get(keys.LRF)[~is_c], eye)
    valid = td.get(keys.STRUCTURE_MASK) & td.get(keys.NODE_MASK)[..., None]
    uniform = heads.masked_logits(torch.zeros(valid.shape, dtype=torch.float64), valid)
    assert torch.equal(mixed.get(keys.STRUCTURE_LOGITS)[~is_s], uniform[~is_s])
    assert not torch.equal(mixed.get(keys.STRUCTURE_LOGITS)[is_s], uniform[is_s])


def test_stage_heads_get_gradients_without_their_stage():
    """A minibatch with no sample of a stage still gives every parameter a (zero) gradient."""
    actor = build_actor("equievo")
    td = _run(actor, padded_graph(4, 5, N, seed=6, stage=int(Stage.CONTROL)))
    lp, ent = log_prob_and_entropy(actor, td)
    (lp.sum() + ent.sum()).backward()
    grad = actor.networks.structure_gnn.layers[0].self_weight.weight.grad
    assert grad is not None and (grad == 0).all()
    assert actor.frame.gnn.embed.mlp[0].weight.grad.abs().sum() > 0
