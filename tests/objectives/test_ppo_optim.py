"""Optimisers, gradient clipping and the non-finite guard of the PPO update."""

from __future__ import annotations

import logging

import pytest
import torch
from tensordict import TensorDict

from equievo import keys
from equievo.objectives import (
    CoEvolutionPPOLoss,
    clip_grad_norm,
    is_finite_loss,
    make_optimizers,
    ppo_update,
    total_loss,
)


def snapshot(module):
    return [p.detach().clone() for p in module.parameters()]


def test_make_optimizers_separate_learning_rates(actor, critic):
    policy_opt, value_opt = make_optimizers(actor, critic)
    assert isinstance(policy_opt, torch.optim.Adam) and isinstance(value_opt, torch.optim.Adam)
    assert policy_opt.param_groups[0]["lr"] == 5e-5
    assert value_opt.param_groups[0]["lr"] == 3e-4
    assert {id(p) for p in policy_opt.param_groups[0]["params"]} == {id(p) for p in actor.parameters()}
    assert {id(p) for p in value_opt.param_groups[0]["params"]} == {id(p) for p in critic.parameters()}


def test_make_optimizers_rejects_shared_weights_and_bad_lr(actor, critic):
    shared = torch.nn.ModuleDict({"c": critic, "trunk": actor.module[0].module.control})
    with pytest.raises(ValueError, match="share"):
        make_optimizers(actor, shared)
    with pytest.raises(ValueError, match="policy_lr"):
        make_optimizers(actor, critic, policy_lr=0.0)


def test_clip_grad_norm_per_optimizer(actor, critic):
    policy_opt, value_opt = make_optimizers(actor, critic)
    for p in actor.parameters():
        p.grad = torch.full_like(p, 100.0)
    for p in critic.parameters():
        p.grad = torch.full_like(p, 0.01)
    before = clip_grad_norm(policy_opt, 40.0)
    assert before > 40
    after = torch.sqrt(sum((p.grad**2).sum() for p in actor.parameters()))
    assert after.item() == pytest.approx(40.0, rel=1e-4)
    small = clip_grad_norm(value_opt, 40.0)
    assert small < 40
    assert all(torch.all(p.grad == 0.01) for p in critic.parameters())


def test_is_finite_loss():
    good = TensorDict({"loss_a": torch.tensor(1.0), "kl": torch.tensor(float("nan"))}, [])
    assert is_finite_loss(good)  # diagnostics are not losses
    assert not is_finite_loss(good.clone().set("loss_b", torch.tensor(float("inf"))))
    with pytest.raises(KeyError, match="loss_"):
        is_finite_loss(TensorDict({"kl": torch.tensor(0.0)}, []))
    assert total_loss(good.clone().set("loss_b", torch.tensor(2.0))).item() == 3.0


def test_ppo_update_applies_finite_step(actor, critic, batch):
    loss = CoEvolutionPPOLoss(actor, critic)
    optimizers = make_optimizers(actor, critic, policy_lr=1e-2, value_lr=1e-2)
    actor_before, critic_before = snapshot(actor), snapshot(critic)
    out, applied = ppo_update(loss, batch, optimizers, max_grad_norm=40.0)
    assert applied
    assert torch.isfinite(out["grad_norm_policy"]) and torch.isfinite(out["grad_norm_value"])
    assert any(not torch.equal(a, b) for a, b in zip(actor_before, snapshot(actor)))
    assert any(not torch.equal(a, b) for a, b in zip(critic_before, snapshot(critic)))


def test_ppo_update_skips_non_finite_loss(actor, critic, batch, caplog):
    loss = CoEvolutionPPOLoss(actor, critic)
    optimizers = make_optimizers(actor, critic, policy_lr=1e-2, value_lr=1e-2)
    poisoned = batch.clone()
    poisoned[keys.VALUE_TARGET][0] = float("nan")
    actor_before, critic_before = snapshot(actor), snapshot(critic)
    with caplog.at_level(logging.WARNING, logger="equievo.objectives.optim"):
        out, applied = ppo_update(loss, poisoned, optimizers)
    assert not applied
    assert "non-finite loss" in caplog.text
    assert all(torch.equal(a, b) for a, b in zip(actor_before, snapshot(actor)))
    assert all(torch.equal(a, b) for a, b in zip(critic_before, snapshot(critic)))
    assert all(not opt.state for opt in optimizers)
    assert torch.isnan(out["grad_norm_policy"])
