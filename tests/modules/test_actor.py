"""Actor heads, stage selection, log-probabilities, factories and a custom-policy swap."""

from __future__ import annotations

import pytest
import torch
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.envs.utils import ExplorationType, set_exploration_type

from equievo import keys
from equievo.episode import Stage
from equievo.modules import make_actor, make_critic
from equievo.testing import random_graph_batch

from module_helpers import A, C, N, S, build_actor, build_critic


def _graph(batch=8, stage=None, seed=3, dtype=torch.float64):
    return random_graph_batch(batch, N, S, C, A, min_nodes=2, stage=stage, dtype=dtype,
                              generator=torch.Generator().manual_seed(seed))  # fmt: skip


@pytest.mark.parametrize("method", ["plain", "equievo"])
def test_log_prob_matches_recomputation(method):
    actor = build_actor(method)
    td = actor(_graph())
    log_prob, entropy = actor.log_prob_and_entropy(td)
    torch.testing.assert_close(log_prob, td.get(keys.LOG_PROB))
    assert entropy.shape == (8,) and torch.isfinite(entropy).all()


def test_log_prob_uses_unclamped_sample():
    actor = build_actor("plain", init_log_std=1.0)  # wide: many samples outside [-1, 1]
    td = actor(_graph(stage=int(Stage.CONTROL)))
    assert td.get(keys.ACTION).abs().max() <= 1.0
    assert td.get(keys.ACTION_SAMPLE).abs().max() > 1.0
    torch.testing.assert_close(actor.log_prob_and_entropy(td)[0], td.get(keys.LOG_PROB))


def test_log_prob_by_hand_for_control():
    actor = build_actor("plain")
    td = actor(_graph(stage=int(Stage.CONTROL)))
    dist = torch.distributions.Normal(td.get(keys.LOC), td.get(keys.SCALE))
    lp = dist.log_prob(td.get(keys.ACTION_SAMPLE)) * td.get(keys.ACTUATOR_MASK)
    torch.testing.assert_close(td.get(keys.LOG_PROB), lp.sum((-1, -2)))


def test_stage_selection_per_sample():
    actor = build_actor("equievo")
    stage = torch.tensor([0, 1, 2, 0, 1, 2, 2, 0])
    td = actor(_graph(stage=stage))
    ctrl, attr, struct = td.get(keys.ACTION), td.get(keys.ATTRIBUTE_ACTION), td.get(keys.STRUCTURE_ACTION)
    is_c, is_a, is_s = stage == 2, stage == 1, stage == 0
    assert ctrl[~is_c].abs().sum() == 0 and ctrl[is_c].abs().sum() > 0
    assert attr[~is_a].abs().sum() == 0 and attr[is_a].abs().sum() > 0
    assert struct[~is_s].abs().sum() == 0
    # Each sample's log-prob is that of its own stage's head: relabel every sample as
    # stage s and re-evaluate; the samples that were in s keep their stored log-prob,
    # and under the control head every sample's log-prob is the Gaussian's, by hand.
    for s in range(3):
        other = td.clone()
        other.set(keys.STAGE, torch.full((8,), s))
        lp, _ = actor.log_prob_and_entropy(other)
        torch.testing.assert_close(lp[stage == s], td.get(keys.LOG_PROB)[stage == s])
        if s == int(Stage.CONTROL):
            with set_exploration_type(ExplorationType.DETERMINISTIC):
                params = actor(other.clone())
            dist = torch.distributions.Normal(params.get(keys.LOC), params.get(keys.SCALE))
            by_hand = dist.log_prob(td.get(keys.ACTION_SAMPLE)) * td.get(keys.ACTUATOR_MASK)
            torch.testing.assert_close(lp, by_hand.sum((-1, -2)))
            assert not torch.allclose(lp[~is_c], td.get(keys.LOG_PROB)[~is_c])
    design = td.clone()
    design.set(keys.ACTION_SAMPLE, torch.randn_like(td.get(keys.ACTION_SAMPLE)))
    lp_changed, _ = actor.log_prob_and_entropy(design)
    torch.testing.assert_close(lp_changed[~is_c], td.get(keys.LOG_PROB)[~is_c])
    assert not torch.allclose(lp_changed[is_c], td.get(keys.LOG_PROB)[is_c])


def test_structure_mask_respected():
    actor = build_actor("plain", dtype=torch.float32)
    td = _graph(batch=4, stage=int(Stage.STRUCTURE), dtype=torch.float32)
    valid = td.get(keys.STRUCTURE_MASK)
    big = td.expand(64, 4).clone().reshape(256)
    out = actor(big)
    choice = out.get(keys.STRUCTURE_ACTION).reshape(64, 4, N)
    picked = torch.nn.functional.one_hot(choice, 3).bool()
    node_mask = td.get(keys.NODE_MASK)
    assert not (picked & ~valid & node_mask[..., None]).any()
    assert (choice[:, ~node_mask] == 0).all()  # padding picks nothing
    assert picked[..., 1:].any()  # non-trivial choices do occur


def test_deterministic_mode():
    actor = build_actor("equievo")
    td = _graph(stage=torch.tensor([0, 1, 2, 2, 1, 0, 2, 2]))
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        a, b = actor(td.clone()), actor(td.clone())
    torch.testing.assert_close(a.get(keys.ACTION), b.get(keys.ACTION))
    c = a.get(keys.STAGE) == 2
    loc = (a.get(keys.LOC) * a.get(keys.ACTUATOR_MASK)).clamp(-1, 1)
    torch.testing.assert_close(a.get(keys.ACTION)[c], loc[c])
    s = a.get(keys.STAGE) == 0
    argmax = a.get(keys.STRUCTURE_LOGITS).argmax(-1) * a.get(keys.NODE_MASK)
    torch.testing.assert_close(a.get(keys.STRUCTURE_ACTION)[s], argmax[s])


def test_batch_shapes_and_grads():
    actor, critic = build_actor("equievo"), build_critic("equievo")
    td = _graph(batch=6).reshape(2, 3)
    actor(td)
    critic(td)
    assert td.get(keys.LOG_PROB).shape == (2, 3)
    assert td.get(keys.ACTION).shape == (2, 3, N, 3)
    assert td.get(keys.STATE_VALUE).shape == (2, 3, 1)
    lp, ent = actor.log_prob_and_entropy(td)
    (lp.sum() + ent.sum() + td.get(keys.STATE_VALUE).sum()).backward()
    for name, p in list(actor.named_parameters()) + list(critic.named_parameters()):
        assert p.grad is not None and torch.isfinite(p.grad).all(), name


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


class FlatGaussianPolicy(nn.Module):
    """A tiny custom policy: an MLP on flattened node scalars, masked Gaussian (control only)."""

    def __init__(self, num_nodes: int, num_scalars: int) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.Linear(num_nodes * num_scalars, 32), nn.Tanh(), nn.Linear(32, num_nodes * 3))
        self.log_std = nn.Parameter(torch.full((num_nodes, 3), -1.0))

    def forward(self, scalars, actuator_mask):
        loc = self.net(scalars.flatten(-2)).unflatten(-1, (scalars.shape[-2], 3))
        sample = (loc + self.log_std.exp() * torch.randn_like(loc)) * actuator_mask
        dist = torch.distributions.Normal(loc, self.log_std.exp())
        log_prob = (dist.log_prob(sample) * actuator_mask).sum((-1, -2))
        return sample.clamp(-1, 1), torch.zeros(*scalars.shape[:-1], dtype=torch.long), log_prob


def make_custom_policy(num_nodes=N, num_scalars=S):
    return TensorDictModule(
        FlatGaussianPolicy(num_nodes, num_scalars),
        in_keys=[keys.NODE_SCALARS, keys.ACTUATOR_MASK],
        out_keys=[keys.ACTION, keys.STRUCTURE_ACTION, keys.LOG_PROB],
    )


def test_custom_policy_satisfies_contract():
    """A user policy writing the documented keys can stand in for CoEvolutionActor."""
    td = _graph(stage=int(Stage.CONTROL), dtype=torch.float32)
    ours = build_actor("plain", dtype=torch.float32)(td.clone())
    theirs = make_custom_policy()(td.clone())
    for key in (keys.ACTION, keys.STRUCTURE_ACTION, keys.LOG_PROB):
        assert theirs.get(key).shape == ours.get(key).shape and theirs.get(key).dtype == ours.get(key).dtype


def test_attribute_log_prob_sums_only_entries_that_change_the_body():
    """keys.ATTRIBUTE_MASK (AttributeStage) leaves out the root's fixed attributes, absent gears ..."""
    actor = build_actor("equievo")
    td = _graph(stage=int(Stage.ATTRIBUTE))
    node_mask = td.get(keys.NODE_MASK)
    mask = node_mask[..., None].expand(*node_mask.shape, A).clone()
    mask[:, 0] = False  # the root's attributes are fixed
    mask[:, :, -1] = False  # and, say, the last attribute of every node
    td.set(keys.ATTRIBUTE_MASK, mask)
    out = actor(td.clone())
    lp, _ = actor.log_prob_and_entropy(out)
    torch.testing.assert_close(lp, out.get(keys.LOG_PROB))
    ignored = out.clone()
    sample = ignored.get(keys.ATTRIBUTE_SAMPLE).clone()
    sample[~mask] += 3.0
    ignored.set(keys.ATTRIBUTE_SAMPLE, sample)
    torch.testing.assert_close(actor.log_prob_and_entropy(ignored)[0], lp)
    counted = out.clone()
    sample = counted.get(keys.ATTRIBUTE_SAMPLE).clone()
    sample[mask] += 3.0
    counted.set(keys.ATTRIBUTE_SAMPLE, sample)
    assert (actor.log_prob_and_entropy(counted)[0] < lp - 1.0).all()
    by_hand = torch.distributions.Normal(out.get(keys.ATTRIBUTE_LOC), out.get(keys.ATTRIBUTE_SCALE))
    expected = (by_hand.log_prob(out.get(keys.ATTRIBUTE_SAMPLE)) * mask).sum((-1, -2))
    torch.testing.assert_close(lp, expected)
    td.set(keys.ATTRIBUTE_MASK, mask[..., :-1])
    with pytest.raises(ValueError, match="attribute_mask"):
        actor(td)


def test_attribute_std_has_its_own_initial_value():
    actor = make_actor(method="equievo", num_scalars=S, num_vectors=C, attribute_dim=A, max_nodes=N,
                       init_log_std=0.0, attribute_init_log_std=-2.3)  # fmt: skip
    assert torch.allclose(actor.attribute_log_std, torch.full((A,), -2.3))
    assert torch.allclose(actor.control_log_std, torch.zeros(3))
