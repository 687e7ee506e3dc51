"""Actor: TorchRL probabilistic protocol, stage selection, masked log-probs, factories."""

from __future__ import annotations

import math

import pytest
import torch
from module_helpers import A, C, N, S, build_actor, build_critic, log_prob_and_entropy
from tensordict.nn import (
    CompositeDistribution,
    ProbabilisticTensorDictModule,
    ProbabilisticTensorDictSequential,
    TensorDictModule,
    set_composite_lp_aggregate,
)
from torch import nn
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import MLP, MaskedCategorical, NormalParamExtractor, ProbabilisticActor

from equievo import keys
from equievo.episode import Stage
from equievo.modules import heads, make_actor, make_critic
from equievo.testing import random_graph_batch

_LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)


# --- the hand-written masked log-probs the actor used before its TorchRL distributions ------
def _ref_gaussian_log_prob(x, loc, scale, mask):
    lp = -0.5 * ((x - loc) / scale).square() - scale.log() - _LOG_SQRT_2PI
    return (lp * mask.to(lp.dtype)).flatten(1).sum(-1)


def _ref_gaussian_entropy(scale, mask):
    ent = (0.5 + _LOG_SQRT_2PI + scale.log()).expand(mask.shape)
    return (ent * mask.to(ent.dtype)).flatten(1).sum(-1)


def _ref_categorical_log_prob(logits, choice, mask):
    logp = torch.log_softmax(logits, -1).gather(-1, choice.clamp(0, logits.shape[-1] - 1).unsqueeze(-1))
    return (logp.squeeze(-1) * mask.to(logp.dtype)).sum(-1)


def _ref_categorical_entropy(logits, mask):
    logp = torch.log_softmax(logits, -1)
    return (-(logp.exp() * logp).sum(-1) * mask.to(logp.dtype)).sum(-1)


def _ref_stage_log_prob_and_entropy(td):
    """The old actor's per-sample value: each head over its valid entries, picked by stage."""
    node_mask, stage = td.get(keys.NODE_MASK), td.get(keys.STAGE)
    attr_mask = node_mask[..., None].expand_as(td.get(keys.ATTRIBUTE_LOC))
    if td.get(keys.ATTRIBUTE_MASK, None) is not None:
        attr_mask = attr_mask & td.get(keys.ATTRIBUTE_MASK)
    actuator = td.get(keys.ACTUATOR_MASK) & node_mask[..., None]
    lp = (
        _ref_categorical_log_prob(td.get(keys.STRUCTURE_LOGITS), td.get(keys.STRUCTURE_ACTION), node_mask),
        _ref_gaussian_log_prob(
            td.get(keys.ATTRIBUTE_SAMPLE), td.get(keys.ATTRIBUTE_LOC), td.get(keys.ATTRIBUTE_SCALE), attr_mask
        ),
        _ref_gaussian_log_prob(td.get(keys.ACTION_SAMPLE), td.get(keys.LOC), td.get(keys.SCALE), actuator),
    )
    ent = (
        _ref_categorical_entropy(td.get(keys.STRUCTURE_LOGITS), node_mask),
        _ref_gaussian_entropy(td.get(keys.ATTRIBUTE_SCALE), attr_mask),
        _ref_gaussian_entropy(td.get(keys.SCALE), actuator),
    )

    def pick(per_stage):
        return torch.stack(per_stage, -1).gather(-1, stage[:, None]).squeeze(-1)

    return pick(lp), pick(ent)


def _graph(batch=8, stage=None, seed=3, dtype=torch.float64):
    return random_graph_batch(
        batch, N, S, C, A, min_nodes=2, stage=stage, dtype=dtype, generator=torch.Generator().manual_seed(seed)
    )


MIXED = torch.tensor([0, 1, 2, 0, 1, 2, 2, 0])


def _with_attribute_mask(td):
    mask = td.get(keys.NODE_MASK)[..., None].expand(*td.get(keys.NODE_MASK).shape, A).clone()
    mask[:, 0] = False  # the root's attributes are fixed
    mask[:, :, -1] = False  # and, say, the last attribute of every node
    td.set(keys.ATTRIBUTE_MASK, mask)
    return td


def test_actor_is_a_torchrl_probabilistic_policy():
    actor = build_actor("equievo")
    assert isinstance(actor, ProbabilisticTensorDictSequential)
    assert isinstance(actor.module[1], ProbabilisticTensorDictModule)
    assert actor.dist_sample_keys == [keys.STRUCTURE_ACTION, keys.ATTRIBUTE_SAMPLE, keys.ACTION_SAMPLE]
    assert actor.log_prob_keys == [keys.STRUCTURE_LOG_PROB, keys.ATTRIBUTE_LOG_PROB, keys.CONTROL_LOG_PROB]
    td = actor(_graph(stage=MIXED))
    dist = actor.get_dist(td)
    assert isinstance(dist, CompositeDistribution) and dist.batch_shape == (8,)
    assert isinstance(dist[keys.STRUCTURE_ACTION], heads.MaskedNodeCategorical)
    per_head = dist.log_prob(td)  # TorchRL's default: one log-prob per head
    for key in actor.log_prob_keys:
        torch.testing.assert_close(per_head.get(key), td.get(key))
    total = sum(td.get(key) for key in actor.log_prob_keys)
    torch.testing.assert_close(td.get(keys.LOG_PROB), total)


@pytest.mark.parametrize("method", ["plain", "equievo"])
def test_log_probs_equal_the_hand_written_ones(method):
    """float64: composite log-prob and entropy == the old masked formulas on the same parameters."""
    actor = build_actor(method, init_log_std=0.3)
    td = actor(_with_attribute_mask(_graph(stage=MIXED)))
    ref_lp, ref_ent = _ref_stage_log_prob_and_entropy(td)
    lp, ent = log_prob_and_entropy(actor, td)
    torch.testing.assert_close(lp, ref_lp, atol=1e-12, rtol=1e-12)
    torch.testing.assert_close(ent, ref_ent, atol=1e-12, rtol=1e-12)
    torch.testing.assert_close(td.get(keys.LOG_PROB), ref_lp, atol=1e-12, rtol=1e-12)
    # the same on stored actions that are not the actor's samples
    other = td.clone()
    other.set(keys.ACTION_SAMPLE, 2 * torch.randn_like(td.get(keys.ACTION_SAMPLE)))
    other.set(keys.ATTRIBUTE_SAMPLE, 2 * torch.randn_like(td.get(keys.ATTRIBUTE_SAMPLE)))
    torch.testing.assert_close(
        log_prob_and_entropy(actor, other)[0], _ref_stage_log_prob_and_entropy(other)[0], atol=1e-12, rtol=1e-12
    )


def test_distributions_equal_the_hand_written_ones():
    g = torch.Generator().manual_seed(0)
    loc = torch.randn(5, N, 3, generator=g, dtype=torch.float64)
    scale = torch.rand(3, generator=g, dtype=torch.float64) + 0.1
    mask = torch.rand(5, N, 3, generator=g) > 0.4
    x = torch.randn(5, N, 3, generator=g, dtype=torch.float64)
    dist = heads.MaskedNormal(loc, scale, mask)
    torch.testing.assert_close(dist.log_prob(x), _ref_gaussian_log_prob(x, loc, scale, mask), atol=1e-12, rtol=0)
    torch.testing.assert_close(dist.entropy(), _ref_gaussian_entropy(scale, mask), atol=1e-12, rtol=0)
    valid = torch.rand(5, N, 3, generator=g) > 0.5
    node_mask = torch.rand(5, N, generator=g) > 0.3
    logits = heads.masked_logits(torch.randn(5, N, 3, generator=g, dtype=torch.float64), valid & node_mask[..., None])
    cat = heads.MaskedNodeCategorical(logits, valid, node_mask)
    choice = cat.sample()
    torch.testing.assert_close(
        cat.log_prob(choice), _ref_categorical_log_prob(logits, choice, node_mask), atol=1e-12, rtol=0
    )
    torch.testing.assert_close(cat.entropy(), _ref_categorical_entropy(logits, node_mask), atol=1e-12, rtol=0)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("expanded", [True, False])
def test_masked_normal_log_scale_is_the_plain_log_bit_for_bit(dtype, expanded):
    """``log_prob`` and ``entropy`` take ``log(scale)`` from a contiguous copy (the fast path
    for a state-independent scale expanded over the batch): values and the gradients of
    ``loc`` and the log-std parameter are the same bits as with ``scale.log()`` itself."""
    g = torch.Generator().manual_seed(3)
    loc = torch.randn(64, N, 7, generator=g, dtype=dtype).requires_grad_()
    log_std = (0.3 * torch.randn(7, generator=g, dtype=dtype)).requires_grad_()
    mask = (torch.rand(64, N, 1, generator=g) > 0.3) & (torch.rand(64, 1, 7, generator=g) > 0.2)
    x = torch.randn(64, N, 7, generator=g, dtype=dtype)

    def scale():
        return log_std.exp().expand_as(loc) if expanded else log_std.exp() * torch.ones_like(loc)

    def plain_terms():  # the formulas with scale.log() on the (broadcast) scale itself
        s = scale()
        value = torch.where(mask, x, loc)
        lp = -0.5 * ((value - loc) / s).square() - s.log() - _LOG_SQRT_2PI
        zero = torch.zeros((), dtype=dtype)
        return (
            torch.where(mask, lp, zero).sum((-2, -1)),
            torch.where(mask, 0.5 + _LOG_SQRT_2PI + s.log(), zero).sum((-2, -1)),
        )

    dist = heads.MaskedNormal(loc, scale(), mask)
    fast = (dist.log_prob(x), dist.entropy())
    plain = plain_terms()
    weights = torch.randn(2, 64, generator=g, dtype=dtype)
    grads = []
    for lp, ent in (fast, plain):
        assert lp.shape == ent.shape == (64,)
        grads.append(torch.autograd.grad((weights[0] * lp + weights[1] * ent).sum(), (loc, log_std)))
    for a, b in zip((*fast, *grads[0]), (*plain, *grads[1]), strict=True):
        assert torch.equal(a, b)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_structure_entropy_is_torchrls_and_its_gradient_stays_finite(dtype):
    """``categorical_entropy`` is TorchRL's masked entropy bit for bit (values, and gradients
    where those are finite); per-sample gradients above 1 in size (weights up to 2, and 3 on a
    summed entropy) leave it finite: weight 4 gives exactly 4x weight 1's gradient, where
    TorchRL's ``finfo.min * gradient`` overflowed to NaN."""
    g = torch.Generator().manual_seed(4)
    raw = torch.randn(16, N, 3, generator=g, dtype=dtype).requires_grad_()
    valid = heads.valid_choices(torch.rand(16, N, 3, generator=g) > 0.4)
    logits = heads.masked_logits(raw, valid)  # as CoEvolutionActor passes them
    theirs = MaskedCategorical(logits=logits, mask=valid)
    ours = heads.categorical_entropy(theirs.logits, valid)
    assert torch.equal(ours, theirs.entropy()) and bool((~valid).any())
    weights = torch.rand(16, N, generator=g, dtype=dtype) - 0.5

    def grad(entropy, scale=1.0):
        return torch.autograd.grad((scale * weights * entropy).sum(), raw, retain_graph=True)[0]

    assert torch.equal(grad(ours), grad(theirs.entropy()))
    doubled = grad(ours, scale=4.0)  # |4 w| up to 2
    assert bool(doubled.isfinite().all()) and torch.equal(doubled, 4.0 * grad(ours))
    dist = heads.MaskedNodeCategorical(logits, valid, torch.rand(16, N, generator=g) > 0.3)
    assert bool(torch.autograd.grad(3.0 * dist.entropy().sum(), raw)[0].isfinite().all())


def test_unused_entries_contribute_exactly_zero():
    """Padding, absent hinges, entries outside ATTRIBUTE_MASK, inactive heads: any value, same log-prob."""
    actor = build_actor("equievo")
    td = actor(_with_attribute_mask(_graph(stage=MIXED)))
    lp, _ = log_prob_and_entropy(actor, td)
    node_mask, stage = td.get(keys.NODE_MASK), td.get(keys.STAGE)
    control_used = td.get(keys.ACTUATOR_MASK) & node_mask[..., None] & (stage == int(Stage.CONTROL))[:, None, None]
    attr_used = td.get(keys.ATTRIBUTE_MASK) & (stage == int(Stage.ATTRIBUTE))[:, None, None]
    struct_used = node_mask & (stage == int(Stage.STRUCTURE))[:, None]
    for key, used in (
        (keys.ACTION_SAMPLE, control_used),
        (keys.ATTRIBUTE_SAMPLE, attr_used),
        (keys.STRUCTURE_ACTION, struct_used),
    ):
        value = td.get(key)
        bump = torch.ones_like(value) if value.dtype == torch.long else 3.0 * torch.ones_like(value)
        unused = td.clone().set(key, torch.where(used, value, value + bump))
        torch.testing.assert_close(log_prob_and_entropy(actor, unused)[0], lp, atol=0, rtol=0)
        used_changed = td.clone().set(
            key, torch.where(used, (value + bump) % 3 if value.dtype == torch.long else value + bump, value)
        )
        changed = log_prob_and_entropy(actor, used_changed)[0] != lp
        assert changed.any()  # negative control: a used entry counts
        assert (changed <= used.flatten(1).any(-1)).all()  # ... and only in its own samples
    # samples are zero where unused, so the stored actions are too
    assert (td.get(keys.ACTION_SAMPLE)[~control_used] == 0).all()
    assert (td.get(keys.ATTRIBUTE_SAMPLE)[~attr_used] == 0).all()
    assert (td.get(keys.STRUCTURE_ACTION)[~struct_used] == 0).all()


def test_log_prob_uses_unclamped_sample():
    actor = build_actor("plain", init_log_std=1.0)  # wide: many samples outside [-1, 1]
    td = actor(_graph(stage=int(Stage.CONTROL)))
    assert td.get(keys.ACTION).abs().max() <= 1.0
    assert td.get(keys.ACTION_SAMPLE).abs().max() > 1.0
    torch.testing.assert_close(log_prob_and_entropy(actor, td)[0], td.get(keys.LOG_PROB))


def test_log_prob_by_hand_for_control():
    actor = build_actor("plain")
    td = actor(_graph(stage=int(Stage.CONTROL)))
    dist = torch.distributions.Normal(td.get(keys.LOC), td.get(keys.SCALE))
    lp = dist.log_prob(td.get(keys.ACTION_SAMPLE)) * td.get(keys.ACTUATOR_MASK)
    torch.testing.assert_close(td.get(keys.LOG_PROB), lp.sum((-1, -2)))


def test_stage_selection_per_sample():
    actor = build_actor("equievo")
    td = actor(_graph(stage=MIXED))
    ctrl, attr, struct = td.get(keys.ACTION), td.get(keys.ATTRIBUTE_ACTION), td.get(keys.STRUCTURE_ACTION)
    is_c, is_a, is_s = MIXED == 2, MIXED == 1, MIXED == 0
    assert ctrl[~is_c].abs().sum() == 0 and ctrl[is_c].abs().sum() > 0
    assert attr[~is_a].abs().sum() == 0 and attr[is_a].abs().sum() > 0
    assert struct[~is_s].abs().sum() == 0
    for key, own in ((keys.STRUCTURE_LOG_PROB, is_s), (keys.ATTRIBUTE_LOG_PROB, is_a), (keys.CONTROL_LOG_PROB, is_c)):
        assert (td.get(key)[~own] == 0).all() and (td.get(key)[own] != 0).all()
    # Relabel every sample as stage s and re-evaluate: the samples that were in s keep
    # their stored log-prob; under the control head every sample's is the Gaussian's.
    for s in range(3):
        other = td.clone().set(keys.STAGE, torch.full((8,), s))
        lp, _ = log_prob_and_entropy(actor, other)
        torch.testing.assert_close(lp[MIXED == s], td.get(keys.LOG_PROB)[MIXED == s])
        if s == int(Stage.CONTROL):
            with set_exploration_type(ExplorationType.DETERMINISTIC):
                params = actor(other.clone())
            dist = torch.distributions.Normal(params.get(keys.LOC), params.get(keys.SCALE))
            by_hand = dist.log_prob(td.get(keys.ACTION_SAMPLE)) * td.get(keys.ACTUATOR_MASK)
            torch.testing.assert_close(lp, by_hand.sum((-1, -2)))


def test_structure_mask_respected():
    actor = build_actor("plain", dtype=torch.float32)
    td = _graph(batch=4, stage=int(Stage.STRUCTURE), dtype=torch.float32)
    valid = td.get(keys.STRUCTURE_MASK)
    out = actor(td.expand(64, 4).clone().reshape(256))
    choice = out.get(keys.STRUCTURE_ACTION).reshape(64, 4, N)
    picked = torch.nn.functional.one_hot(choice, 3).bool()
    node_mask = td.get(keys.NODE_MASK)
    assert not (picked & ~valid & node_mask[..., None]).any()
    assert (choice[:, ~node_mask] == 0).all()  # padding picks nothing
    assert picked[..., 1:].any()  # non-trivial choices do occur


@pytest.mark.parametrize("mode", [ExplorationType.DETERMINISTIC, ExplorationType.MODE, ExplorationType.MEAN])
def test_deterministic_actions_are_the_old_ones(mode):
    """loc (clamped) on actuated hinges, argmax of the masked logits, attribute loc: per own stage."""
    actor = build_actor("equievo")
    td = _with_attribute_mask(_graph(stage=MIXED))
    with set_exploration_type(mode):
        a, b = actor(td.clone()), actor(td.clone())
    for key in (keys.ACTION, keys.STRUCTURE_ACTION, keys.ATTRIBUTE_ACTION):
        assert torch.equal(a.get(key), b.get(key))
    stage, node_mask = a.get(keys.STAGE), a.get(keys.NODE_MASK)
    is_c = (stage == int(Stage.CONTROL))[:, None, None]
    loc = (a.get(keys.LOC) * (a.get(keys.ACTUATOR_MASK) & node_mask[..., None]) * is_c).clamp(-1, 1)
    torch.testing.assert_close(a.get(keys.ACTION), loc, atol=0, rtol=0)
    argmax = a.get(keys.STRUCTURE_LOGITS).argmax(-1) * node_mask * (stage == int(Stage.STRUCTURE))[:, None]
    assert torch.equal(a.get(keys.STRUCTURE_ACTION), argmax)
    is_a = (stage == int(Stage.ATTRIBUTE))[:, None, None]
    attr = (a.get(keys.ATTRIBUTE_LOC) * (a.get(keys.ATTRIBUTE_MASK) & node_mask[..., None]) * is_a).clamp(-1, 1)
    torch.testing.assert_close(a.get(keys.ATTRIBUTE_ACTION), attr, atol=0, rtol=0)


def test_random_outside_any_exploration_context():
    actor = build_actor("plain")
    td = _graph(stage=int(Stage.CONTROL))
    assert not torch.equal(actor(td.clone()).get(keys.ACTION), actor(td.clone()).get(keys.ACTION))


def test_batch_shapes_and_grads():
    actor, critic = build_actor("equievo"), build_critic("equievo")
    td = _graph(batch=6).reshape(2, 3)
    actor(td)
    critic(td)
    assert td.get(keys.LOG_PROB).shape == (2, 3)
    assert td.get(keys.ACTION).shape == (2, 3, N, 3)
    assert td.get(keys.STATE_VALUE).shape == (2, 3, 1)
    lp, ent = log_prob_and_entropy(actor, td)
    assert lp.shape == ent.shape == (2, 3)
    torch.testing.assert_close(lp, td.get(keys.LOG_PROB))
    (lp.sum() + ent.sum() + td.get(keys.STATE_VALUE).sum()).backward()
    for name, p in list(actor.named_parameters()) + list(critic.named_parameters()):
        assert p.grad is not None and torch.isfinite(p.grad).all(), name


def test_aggregated_log_prob_mode():
    """Under TorchRL's set_composite_lp_aggregate(True) the actor writes the same sum."""
    td = _graph(stage=MIXED)
    plain = build_actor("equievo")
    torch.manual_seed(7)
    per_head = plain(td.clone())
    with set_composite_lp_aggregate(True):
        actor = build_actor("equievo")
        assert actor.log_prob_keys == [keys.LOG_PROB]
        torch.manual_seed(7)
        summed = actor(td.clone())
        torch.testing.assert_close(actor.get_dist(summed).log_prob(summed), summed.get(keys.LOG_PROB))
    torch.testing.assert_close(summed.get(keys.LOG_PROB), per_head.get(keys.LOG_PROB))


def test_factory_errors_and_defaults():
    with pytest.raises(ValueError, match="method.*plain"):
        make_actor(method="bogus", num_scalars=S, num_vectors=C, attribute_dim=A, max_nodes=N)
    with pytest.raises(ValueError, match="frame.*learned"):
        make_critic(method="equi", frame="bogus", num_scalars=S, num_vectors=C)
    with pytest.raises(ValueError, match="equi_actor=False"):
        make_actor(method="equievo", frame="learned", equi_actor=False, num_scalars=S, num_vectors=C, max_nodes=N)
    with pytest.raises(ValueError, match="num_scalars"):
        make_actor(method="plain")
    assert type(build_actor("equievo").frame).__name__ == "LocalReferenceFrame"
    assert type(build_actor("plain").frame).__name__ == "IdentityFrame"
    assert type(build_critic("evo", frame="goal").frame).__name__ == "GoalFrame"


def test_normalizer_state_dict_and_update():
    actor = build_actor("equievo")
    before = {k: v.clone() for k, v in actor.normalizer.state_dict().items()}
    actor(_graph())
    assert all(torch.equal(before[k], v) for k, v in actor.normalizer.state_dict().items())  # forward: no update
    actor.update_normalizer(_graph())
    state = actor.state_dict()
    assert "normalizer.scalar_mean" in state and state["normalizer.count"] > 0
    fresh = build_actor("equievo")
    fresh.load_state_dict(state)
    torch.testing.assert_close(fresh.normalizer.scalar_mean, actor.normalizer.scalar_mean)


def test_state_dict_keeps_the_single_network_layout():
    """The state dict is the networks' (checkpoints load across versions), with or without ``module.0.``."""
    actor = build_actor("equievo")
    actor.update_normalizer(_graph())
    state = actor.state_dict()
    assert state.keys() == actor.networks.state_dict().keys()
    assert "control_log_std" in state and "normalizer.count" in state
    for layout in (state, {"module.0." + key: value for key, value in state.items()}):
        fresh = build_actor("equievo", init_log_std=0.5)
        fresh.load_state_dict(layout)
        for (name, a), b in zip(state.items(), fresh.state_dict().values(), strict=True):
            assert torch.equal(a, b), name
    nested = torch.nn.ModuleDict({"actor": actor}).state_dict()  # a prefix: the loss, a checkpoint bundle
    assert "actor.frame.w_u" in nested and not any(".module.0." in key for key in nested)


def test_attribute_mask_shape_is_checked():
    actor = build_actor("equievo")
    td = _with_attribute_mask(_graph(stage=int(Stage.ATTRIBUTE)))
    td.set(keys.ATTRIBUTE_MASK, td.get(keys.ATTRIBUTE_MASK)[..., :-1])
    with pytest.raises(RuntimeError) as err:  # tensordict's sequence names the failing module ...
        actor(td)
    assert isinstance(err.value.__cause__, ValueError) and "attribute_mask" in str(err.value.__cause__)


def test_attribute_std_has_its_own_initial_value():
    actor = make_actor(
        method="equievo",
        num_scalars=S,
        num_vectors=C,
        attribute_dim=A,
        max_nodes=N,
        init_log_std=0.0,
        attribute_init_log_std=-2.3,
    )
    assert torch.allclose(actor.attribute_log_std, torch.full((A,), -2.3))
    assert torch.allclose(actor.control_log_std, torch.zeros(3))


def make_custom_policy(num_nodes=N, num_scalars=S):
    """A user's policy from plain TorchRL modules: an MLP on the flattened node scalars, masked Gaussian."""
    net = nn.Sequential(
        nn.Flatten(-2),
        MLP(in_features=num_nodes * num_scalars, out_features=num_nodes * 6, num_cells=[32]),
        nn.Unflatten(-1, (num_nodes, 6)),
        NormalParamExtractor(),
    )
    return ProbabilisticActor(
        TensorDictModule(net, in_keys=[keys.NODE_SCALARS], out_keys=[keys.LOC, keys.SCALE]),
        in_keys={"loc": keys.LOC, "scale": keys.SCALE, "mask": keys.ACTUATOR_MASK},
        out_keys=[keys.ACTION],
        distribution_class=heads.MaskedNormal,
        return_log_prob=True,
        log_prob_key=keys.LOG_PROB,
    )


def test_custom_policy_satisfies_contract():
    """A plain TorchRL policy writes the control entries like CoEvolutionActor does."""
    td = _graph(stage=int(Stage.CONTROL), dtype=torch.float32)
    ours = build_actor("plain", dtype=torch.float32)(td.clone())
    theirs = make_custom_policy()(td.clone())
    for key in (keys.ACTION, keys.LOG_PROB):
        assert theirs.get(key).shape == ours.get(key).shape and theirs.get(key).dtype == ours.get(key).dtype
    unused = ~(td.get(keys.ACTUATOR_MASK) & td.get(keys.NODE_MASK)[..., None])
    assert (theirs.get(keys.ACTION)[unused] == 0).all() and theirs.get(keys.ACTION)[~unused].abs().sum() > 0


@pytest.mark.parametrize("no_graph", [torch.no_grad, torch.inference_mode])
def test_a_stage_without_samples_skips_its_head_without_a_graph(monkeypatch, no_graph):
    # control and attribute samples only: the structure head has no sample
    actor = build_actor("equievo")
    stage_heads = actor.module[0]
    td = _graph(stage=torch.tensor([2, 1, 2, 2, 1, 2, 2, 2]))
    with_graph = stage_heads.distribution_params(td.clone())  # grad enabled: the head runs on 0 samples
    calls = []
    forward_packed = stage_heads.structure_gnn.forward_packed
    monkeypatch.setattr(stage_heads.structure_gnn, "forward_packed", lambda *a: calls.append(1) or forward_packed(*a))
    with no_graph():
        without = stage_heads.distribution_params(td.clone())
    assert calls == []
    for key, value in with_graph.items():
        assert torch.equal(without[key], value.detach()), key
    assert without[keys.LOC].data_ptr() != without[keys.STRUCTURE_LOGITS].data_ptr()
