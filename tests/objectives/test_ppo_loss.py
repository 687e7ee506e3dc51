"""CoEvolutionPPOLoss against a direct computation on hand-built TensorDicts."""

from __future__ import annotations

import math

import pytest
import torch
from conftest import CONTROL_LP, STRUCTURE_LP, lp_ent, stored_log_prob

from equievo import keys
from equievo.objectives import STAGE_NAMES, CoEvolutionPPOLoss


def direct_ppo(log_prob, old_log_prob, advantage, eps, normalize):
    """Per-sample loop in float64: ratio, clip, min, mean."""
    lp = log_prob.double().tolist()
    old = old_log_prob.double().tolist()
    adv = advantage.double().reshape(-1).tolist()
    n = len(adv)
    if normalize:
        mean = sum(adv) / n
        std = math.sqrt(sum((a - mean) ** 2 for a in adv) / (n - 1))
        adv = [(a - mean) / std for a in adv]
    terms, clipped, kls = [], [], []
    for lp_i, old_i, a in zip(lp, old, adv, strict=True):
        r = math.exp(lp_i - old_i)
        rc = min(max(r, 1 - eps), 1 + eps)
        terms.append(min(r * a, rc * a))
        clipped.append(abs(r - 1) > eps)
        kls.append(r - 1 - math.log(r))
    return -sum(terms) / n, clipped, kls


@pytest.mark.parametrize("normalize", [True, False])
def test_objective_matches_direct_computation(actor, critic, batch, normalize):
    loss = CoEvolutionPPOLoss(actor, critic, clip_epsilon=0.2, normalize_advantage=normalize)
    out = loss(batch)
    with torch.no_grad():
        lp, ent = lp_ent(actor, batch)
    expected, clipped, kls = direct_ppo(lp, stored_log_prob(batch, actor), batch[keys.ADVANTAGE], 0.2, normalize)
    assert 0 < sum(clipped) < len(clipped), "the batch must mix clipped and unclipped"
    torch.testing.assert_close(
        out["loss_objective"].double(), torch.tensor(expected, dtype=torch.float64), rtol=1e-5, atol=1e-6
    )
    assert out["clip_fraction"].item() == pytest.approx(sum(clipped) / len(clipped))
    assert out["approx_kl"].item() == pytest.approx(sum(kls) / len(kls), rel=1e-5)
    assert out["entropy"].item() == pytest.approx(ent.mean().item(), rel=1e-6)
    assert "loss_entropy" not in out.keys()


def test_per_stage_diagnostics_use_only_their_stage(actor, critic, batch):
    loss = CoEvolutionPPOLoss(actor, critic)
    out = loss(batch)
    with torch.no_grad():
        lp, ent = lp_ent(actor, batch)
    _, clipped, kls = direct_ppo(lp, stored_log_prob(batch, actor), batch[keys.ADVANTAGE], 0.2, True)
    stage = batch[keys.STAGE].tolist()
    for sid, name in enumerate(STAGE_NAMES):
        idx = [i for i, s in enumerate(stage) if s == sid]
        assert out[f"count_{name}"].item() == len(idx)
        assert out[f"kl_{name}"].item() == pytest.approx(sum(kls[i] for i in idx) / len(idx), rel=1e-5)
        assert out[f"clip_fraction_{name}"].item() == pytest.approx(sum(clipped[i] for i in idx) / len(idx))
        assert out[f"entropy_{name}"].item() == pytest.approx(ent[idx].mean().item(), rel=1e-5)

    # Moving the stored log-probs of structure samples changes only structure's figures.
    edited = batch.clone()
    is_structure = edited[keys.STAGE] == 0
    edited[STRUCTURE_LP] = torch.where(is_structure, edited[STRUCTURE_LP] - 2.0, edited[STRUCTURE_LP])
    out2 = loss(edited)
    assert out2["kl_structure"] > out["kl_structure"] + 0.1
    for name in ("attribute", "control"):
        assert out2[f"kl_{name}"] == out[f"kl_{name}"]
        assert out2[f"clip_fraction_{name}"] == out[f"clip_fraction_{name}"]


def test_absent_stage_reports_zero_with_count(actor, critic, batch_factory):
    loss = CoEvolutionPPOLoss(actor, critic, entropy_coef=0.01)
    out = loss(batch_factory(actor, stages=[2] * 6))
    assert set(out.keys()) == set(loss.out_keys)
    for name in ("structure", "attribute"):
        assert out[f"count_{name}"].item() == 0
        assert out[f"kl_{name}"].item() == 0
        assert out[f"clip_fraction_{name}"].item() == 0
        assert out[f"entropy_{name}"].item() == 0
    assert out["count_control"].item() == 6
    assert all(torch.isfinite(v).all() for v in out.values())


@pytest.mark.parametrize("kind", ["l2", "smooth_l1"])
def test_value_loss(actor, critic, batch, kind):
    loss = CoEvolutionPPOLoss(actor, critic, critic_coef=0.5, loss_critic_type=kind)
    out = loss(batch)
    with torch.no_grad():
        value = critic(batch.clone())[keys.STATE_VALUE].reshape(-1).tolist()
    target = batch[keys.VALUE_TARGET].reshape(-1).tolist()
    per = []
    for v, t in zip(value, target, strict=True):
        d = abs(v - t)
        per.append(d * d if kind == "l2" else (0.5 * d * d if d < 1 else d - 0.5))
    assert out["loss_critic"].item() == pytest.approx(0.5 * sum(per) / len(per), rel=1e-5)


def test_clipped_value_loss(actor, critic, batch):
    loss = CoEvolutionPPOLoss(actor, critic, critic_coef=1.0, clip_value=1.0)
    out = loss(batch)
    with torch.no_grad():
        value = critic(batch.clone())[keys.STATE_VALUE].reshape(-1).tolist()
    old = batch[keys.STATE_VALUE].reshape(-1).tolist()
    target = batch[keys.VALUE_TARGET].reshape(-1).tolist()
    per, n_clip = [], 0
    for v, o, t in zip(value, old, target, strict=True):
        vc = o + min(max(v - o, -1.0), 1.0)
        plain, clipped = (v - t) ** 2, (vc - t) ** 2
        per.append(max(plain, clipped))
        n_clip += abs(v - o) > 1.0  # TorchRL's value clip fraction: predictions moved past the clip
    assert out["loss_critic"].item() == pytest.approx(sum(per) / len(per), rel=1e-5)
    assert out["value_clip_fraction"].item() == pytest.approx(n_clip / len(per))
    assert 0 < n_clip < len(per)


def test_entropy_bonus_per_stage(actor, critic, batch):
    with torch.no_grad():
        _, ent = lp_ent(actor, batch)
    stage = batch[keys.STAGE]
    loss = CoEvolutionPPOLoss(actor, critic, entropy_coef={"control": 0.1, "structure": 0.01})
    coef = torch.tensor([0.01, 0.0, 0.1])[stage]
    assert loss(batch)["loss_entropy"].item() == pytest.approx(-(coef * ent).mean().item(), rel=1e-5)
    same = CoEvolutionPPOLoss(actor, critic, entropy_coef=(0.01, 0.0, 0.1))
    assert same(batch)["loss_entropy"].item() == pytest.approx(-(coef * ent).mean().item(), rel=1e-5)
    scalar = CoEvolutionPPOLoss(actor, critic, entropy_coef=0.05)
    assert scalar(batch)["loss_entropy"].item() == pytest.approx(-0.05 * ent.mean().item(), rel=1e-5)


def test_bad_arguments(actor, critic):
    with pytest.raises(ValueError, match="unknown stage"):
        CoEvolutionPPOLoss(actor, critic, entropy_coef={"contrl": 0.1})
    with pytest.raises(ValueError, match="one value per stage"):
        CoEvolutionPPOLoss(actor, critic, entropy_coef=(0.1, 0.2))
    with pytest.raises(ValueError, match="loss_critic_type"):
        CoEvolutionPPOLoss(actor, critic, loss_critic_type="l3")
    with pytest.raises(TypeError, match="get_dist"):
        CoEvolutionPPOLoss(torch.nn.Linear(2, 2), critic)


def test_missing_key_and_bad_shape_errors(actor, critic, batch):
    loss = CoEvolutionPPOLoss(actor, critic)
    with pytest.raises(KeyError, match="advantage.*reward"):  # no advantage: GAE would need ("next", reward)
        loss(batch.exclude(keys.ADVANTAGE))
    bad = batch.clone()
    bad[keys.STAGE] = torch.full_like(bad[keys.STAGE], 3)
    with pytest.raises(ValueError, match="expected values in"):
        loss(bad)
    bad = batch.exclude(CONTROL_LP).set(CONTROL_LP, torch.zeros(len(batch), 2))
    with pytest.raises(ValueError, match="expected shape"):
        loss(bad)


def test_set_keys_remapping(actor, critic, batch):
    reference = CoEvolutionPPOLoss(actor, critic, clip_value=0.2)(batch)
    renamed = batch.clone()
    for old, new in [
        (keys.ADVANTAGE, "adv2"),
        (keys.VALUE_TARGET, ("targets", "v")),
        (CONTROL_LP, "old_lp"),
        (keys.STATE_VALUE, "v_old"),
    ]:
        renamed.rename_key_(old, new)
    loss = CoEvolutionPPOLoss(actor, critic, clip_value=0.2)
    with pytest.raises(KeyError):
        loss(renamed)
    head_lps = [k if k != CONTROL_LP else "old_lp" for k in actor.log_prob_keys]
    loss.set_keys(advantage="adv2", value_target=("targets", "v"), sample_log_prob=head_lps)
    # the critic still writes STATE_VALUE: the stored value is read under the same key
    renamed.set(keys.STATE_VALUE, renamed["v_old"])
    out = loss(renamed)
    for key in reference.keys():
        torch.testing.assert_close(out[key], reference[key])
    assert "adv2" in loss.in_keys and "old_lp" in loss.in_keys
    with pytest.raises(ValueError, match="not an accepted"):
        loss.set_keys(advantages="x")


def test_gradients_reach_actor_and_critic(actor, critic, batch):
    loss = CoEvolutionPPOLoss(actor, critic, entropy_coef=0.01)
    out = loss(batch)
    out["loss_objective"].backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in actor.parameters())
    assert all(p.grad is None for p in critic.parameters())
    out["loss_critic"].backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in critic.parameters())
    assert not any(v.requires_grad for k, v in out.items() if not k.startswith("loss_"))


def test_batch_shape_two_dims(actor, critic, batch):
    """A [B, T] minibatch gives the same loss as its flat view."""
    flat = CoEvolutionPPOLoss(actor, critic)(batch)
    two = batch.reshape(3, 4)
    critic_2d = type(critic)(module=critic.module, in_keys=critic.in_keys, out_keys=critic.out_keys)
    from equievo.objectives import FlatBatchModule

    out = CoEvolutionPPOLoss(actor, FlatBatchModule(critic_2d))(two)
    for key in flat.keys():
        torch.testing.assert_close(out[key], flat[key])
