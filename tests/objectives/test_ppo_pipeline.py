"""GAE, minibatches and guarded updates compose: a few epochs improve the surrogate."""

from __future__ import annotations

import torch

from equievo import keys
from equievo.objectives import CoEvolutionPPOLoss, make_optimizers, ppo_update


def test_epochs_of_minibatches_reduce_the_loss(actor, critic, collector_like_batch):
    data = collector_like_batch(5)
    g = torch.Generator().manual_seed(0)
    b, t = data.shape
    data.set(keys.ACTUATOR_MASK, torch.ones(b, t, 4, 3, dtype=torch.bool))
    data.set(keys.ACTION, torch.rand(b, t, 4, 3, generator=g) * 2 - 1)
    data.set(keys.STRUCTURE_ACTION, torch.randint(0, 3, (b, t, 4), generator=g))
    data.set(keys.ATTRIBUTE_ACTION, torch.rand(b, t, 4, 2, generator=g) * 2 - 1)
    loss = CoEvolutionPPOLoss(actor, critic, critic_coef=1.0)
    with torch.no_grad():
        data.update(actor.get_dist(data).log_prob(data))  # the per-head log-probs, as collected
        loss.value_estimator(data)  # GAE (the loss's default estimator)
    flat = data.reshape(-1)
    optimizers = make_optimizers(actor, critic, policy_lr=1e-2, value_lr=1e-2)
    with torch.no_grad():
        first = loss(flat)
    for _ in range(20):
        for idx in torch.randperm(len(flat), generator=g).split(8):
            _, applied = ppo_update(loss, flat[idx], optimizers)
            assert applied
    with torch.no_grad():
        last = loss(flat)
    assert last["loss_objective"] < first["loss_objective"]
    assert last["loss_critic"] < first["loss_critic"]
    assert last["approx_kl"] > 0
