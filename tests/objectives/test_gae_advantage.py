"""make_advantage_module (TorchRL GAE) against a direct numpy GAE across stage boundaries."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from equievo import keys
from equievo.objectives import CoEvolutionPPOLoss, make_advantage_module

GAMMA, LMBDA = 0.995, 0.95


def numpy_gae(value, next_value, reward, done, terminated, gamma, lmbda):
    adv = np.zeros_like(reward)
    for b in range(reward.shape[0]):
        running = 0.0
        for t in reversed(range(reward.shape[1])):
            delta = reward[b, t] + gamma * next_value[b, t] * (1 - terminated[b, t]) - value[b, t]
            running = delta + gamma * lmbda * (1 - done[b, t]) * running
            adv[b, t] = running
    return adv, adv + value


def test_gae_matches_numpy_across_stages_and_episode_ends(critic, collector_like_batch):
    td = collector_like_batch()
    gae = make_advantage_module(critic, GAMMA, LMBDA)
    with torch.no_grad():
        gae(td)
        flat = td.reshape(-1)
        value = critic(flat.select(*critic.in_keys).clone())[keys.STATE_VALUE].reshape(2, 8)
        next_value = critic(flat["next"].select(*critic.in_keys).clone())[keys.STATE_VALUE].reshape(2, 8)
    nxt = td["next"]
    adv, target = numpy_gae(
        value.double().numpy(),
        next_value.double().numpy(),
        nxt[keys.REWARD][..., 0].double().numpy(),
        nxt[keys.DONE][..., 0].double().numpy(),
        nxt[keys.TERMINATED][..., 0].double().numpy(),
        GAMMA,
        LMBDA,
    )
    assert td[keys.ADVANTAGE].shape == (2, 8, 1)
    np.testing.assert_allclose(td[keys.ADVANTAGE][..., 0].numpy(), adv, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(td[keys.VALUE_TARGET][..., 0].numpy(), target, rtol=1e-4, atol=1e-5)
    assert not td[keys.ADVANTAGE].requires_grad

    # Credit reaches the design steps (reward 0) from the control steps after them.
    bigger = collector_like_batch()
    bigger["next", keys.REWARD][0, 4] += 10.0
    with torch.no_grad():
        gae(bigger)
    gain = (bigger[keys.ADVANTAGE] - td[keys.ADVANTAGE])[0, :, 0]
    for t in range(5):
        assert gain[t].item() == pytest.approx(10.0 * (GAMMA * LMBDA) ** (4 - t), rel=1e-4)
    assert gain[5:].abs().max() < 1e-5  # a new episode starts after the termination


def test_gae_chunked_equals_unchunked(critic, collector_like_batch):
    td1, td2 = collector_like_batch(1), collector_like_batch(1)
    with torch.no_grad():
        make_advantage_module(critic)(td1)
        make_advantage_module(critic, value_chunk_size=1)(td2)
    torch.testing.assert_close(td1[keys.ADVANTAGE], td2[keys.ADVANTAGE])


def test_gae_custom_keys(critic, collector_like_batch):
    td = collector_like_batch(2)
    td["next"].rename_key_(keys.REWARD, ("terms", "r"))
    gae = make_advantage_module(critic, reward_key=("terms", "r"), advantage_key="adv")
    with torch.no_grad():
        gae(td)
    assert td["adv"].shape == (2, 8, 1) and keys.ADVANTAGE not in td.keys()


def test_gae_rejects_bad_hyperparameters(critic):
    with pytest.raises(ValueError, match="gamma"):
        make_advantage_module(critic, gamma=1.5)
    with pytest.raises(ValueError, match="lmbda"):
        make_advantage_module(critic, lmbda=-0.1)


def test_loss_value_estimator_uses_remapped_keys(actor, critic, collector_like_batch):
    loss = CoEvolutionPPOLoss(actor, critic)
    loss.make_value_estimator(gamma=GAMMA, lmbda=LMBDA)
    loss.set_keys(advantage="adv_x")
    td = collector_like_batch(3)
    with torch.no_grad():
        loss.value_estimator(td)
    reference = collector_like_batch(3)
    with torch.no_grad():
        make_advantage_module(critic, GAMMA, LMBDA)(reference)
    torch.testing.assert_close(td["adv_x"], reference[keys.ADVANTAGE])
