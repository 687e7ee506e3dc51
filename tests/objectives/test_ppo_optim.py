"""Optimisers, gradient clipping and the non-finite guard of the PPO update."""

from __future__ import annotations

import logging

import pytest
import torch
from tensordict import TensorDict

from equievo import keys
from equievo.modules import make_actor, make_critic
from equievo.objectives import (
    CoEvolutionPPOLoss,
    clip_grad_norm,
    is_finite_loss,
    make_optimizers,
    ppo_update,
    total_loss,
)
from equievo.testing import random_graph_batch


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
    assert any(not torch.equal(a, b) for a, b in zip(actor_before, snapshot(actor), strict=True))
    assert any(not torch.equal(a, b) for a, b in zip(critic_before, snapshot(critic), strict=True))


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
    assert all(torch.equal(a, b) for a, b in zip(actor_before, snapshot(actor), strict=True))
    assert all(torch.equal(a, b) for a, b in zip(critic_before, snapshot(critic), strict=True))
    assert all(not opt.state for opt in optimizers)
    assert torch.isnan(out["grad_norm_policy"])


def _real_update_setup(seed: int = 0):
    """equievo's own networks (packed, C kernels) in float64 on a batch of mixed stages."""
    torch.manual_seed(seed)
    s, c, a, n = 6, 8, 5, 8
    actor = make_actor(method="equievo", num_scalars=s, num_vectors=c, attribute_dim=a, max_nodes=n).double()
    critic = make_critic(method="equievo", num_scalars=s, num_vectors=c).double()
    gen = torch.Generator().manual_seed(seed)
    stage = torch.tensor([0, 1, 2, 2, 2, 1, 2, 2, 0, 2, 2, 2])
    td = random_graph_batch(12, n, s, c, a, stage=stage, generator=gen, dtype=torch.float64)
    with torch.no_grad():
        actor(td)
    td.set(keys.ADVANTAGE, torch.randn(12, 1, generator=gen, dtype=torch.float64))
    td.set(keys.VALUE_TARGET, torch.randn(12, 1, generator=gen, dtype=torch.float64))
    return actor, critic, td


@pytest.mark.parametrize(("threads", "share"), [(1, None), (2, None), (2, 1.0), (2, 0.5), (1, 1 / 12)])
def test_ppo_update_with_the_critic_in_a_thread_matches_one_thread(threads, share):
    # share None: the default split (the worker's 7/8, the calling thread the rest), 1.0: all in
    # the worker, 1/12: one sample in the worker
    runs = []
    before = torch.get_num_threads()
    split = {} if share is None else {"critic_share": share}
    try:
        torch.set_num_threads(threads)
        for critic_thread in (False, True):
            actor, critic, td = _real_update_setup()
            with torch.no_grad():  # stored values for the value clipping, some of them clipped
                critic(td)
                td[keys.STATE_VALUE] += torch.linspace(-0.3, 0.3, td.numel(), dtype=torch.float64)[:, None]
            loss = CoEvolutionPPOLoss(actor, critic, entropy_coef=0.01, clip_value=0.1)
            # SGD: the step is the (clipped) gradient itself, so equal parameters mean equal gradients
            optimizers = (torch.optim.SGD(actor.parameters(), lr=0.1), torch.optim.SGD(critic.parameters(), lr=0.1))
            extra = split if critic_thread else {}
            out, applied = ppo_update(loss, td, optimizers, max_grad_norm=0.5, critic_thread=critic_thread, **extra)
            assert applied
            assert torch.get_num_threads() == threads  # restored
            runs.append((out, snapshot(actor), snapshot(critic)))
    finally:
        torch.set_num_threads(before)
    (plain, actor_a, critic_a), (threaded, actor_b, critic_b) = runs
    assert set(plain.keys()) == set(threaded.keys())
    for key in plain.keys():
        torch.testing.assert_close(threaded[key], plain[key], atol=1e-12, rtol=1e-10, msg=key)
    assert len(actor_a) == len(actor_b) and len(critic_a) == len(critic_b)
    for x, y in zip(actor_a + critic_a, actor_b + critic_b, strict=True):
        torch.testing.assert_close(y, x, atol=1e-12, rtol=1e-10)
    # the step moved both networks (so the comparison above compares real updates)
    actor0, critic0, _ = _real_update_setup()
    assert any(not torch.equal(x, y) for x, y in zip(snapshot(actor0), actor_a, strict=True))
    assert any(not torch.equal(x, y) for x, y in zip(snapshot(critic0), critic_a, strict=True))


def test_ppo_update_with_the_critic_in_a_thread_skips_a_non_finite_critic_loss(caplog):
    actor, critic, td = _real_update_setup()
    td[keys.VALUE_TARGET][0] = float("nan")
    loss = CoEvolutionPPOLoss(actor, critic)
    optimizers = make_optimizers(actor, critic, policy_lr=1e-2, value_lr=1e-2)
    actor_before, critic_before = snapshot(actor), snapshot(critic)
    with caplog.at_level(logging.WARNING, logger="equievo.objectives.optim"):
        out, applied = ppo_update(loss, td, optimizers, critic_thread=True)
    assert not applied and "non-finite loss" in caplog.text
    assert torch.isnan(out[keys.LOSS_CRITIC])
    assert all(
        torch.equal(a, b) for a, b in zip(actor_before + critic_before, snapshot(actor) + snapshot(critic), strict=True)
    )
    assert all(p.grad is None for p in [*actor.parameters(), *critic.parameters()])


def test_the_critic_share_splits_the_critic_term_and_is_checked(monkeypatch, actor, critic, batch):
    from equievo.objectives import optim

    actor, critic, td = _real_update_setup()
    loss = CoEvolutionPPOLoss(actor, critic)
    sizes = []
    critic_loss = loss.critic_loss

    def counted(minibatch):
        sizes.append(minibatch.numel())
        return critic_loss(minibatch)

    monkeypatch.setattr(loss, "critic_loss", counted)
    _, applied = ppo_update(loss, td, make_optimizers(actor, critic), critic_thread=True, critic_share=0.75)
    assert applied and sorted(sizes) == [3, 9]
    sizes.clear()
    ppo_update(loss, td, make_optimizers(actor, critic), critic_thread=True)
    assert sorted(sizes) == [12 - round(optim.CRITIC_SHARE * 12), round(optim.CRITIC_SHARE * 12)]
    for bad in (0.0, 1.5):
        with pytest.raises(ValueError, match=f"critic_share: expected 0 < critic_share <= 1, got {bad}"):
            ppo_update(loss, td, make_optimizers(actor, critic), critic_thread=True, critic_share=bad)


def test_a_non_finite_critic_loss_in_the_calling_threads_share_skips_the_step(caplog):
    actor, critic, td = _real_update_setup()
    td[keys.VALUE_TARGET][-1] = float("nan")  # the last sample: the calling thread's share
    loss = CoEvolutionPPOLoss(actor, critic)
    optimizers = make_optimizers(actor, critic, policy_lr=1e-2, value_lr=1e-2)
    before = snapshot(actor) + snapshot(critic)
    with caplog.at_level(logging.WARNING, logger="equievo.objectives.optim"):
        out, applied = ppo_update(loss, td, optimizers, critic_thread=True, critic_share=0.5)
    assert not applied and "non-finite loss" in caplog.text and torch.isnan(out[keys.LOSS_CRITIC])
    assert all(torch.equal(a, b) for a, b in zip(before, snapshot(actor) + snapshot(critic), strict=True))
    assert all(p.grad is None for p in [*actor.parameters(), *critic.parameters()])


def test_ppo_update_with_the_critic_in_a_thread_needs_a_critic_loss(actor, critic, batch):
    class NoCriticLoss(torch.nn.Module):
        def forward(self, td):
            return TensorDict({"loss_x": torch.zeros(())}, [])

    with pytest.raises(TypeError, match="critic_loss"):
        ppo_update(NoCriticLoss(), batch, make_optimizers(actor, critic), critic_thread=True)


def test_ppo_update_with_the_critic_in_a_thread_leaves_the_sampling_mode_as_it_was(monkeypatch):
    # Forces the interleaving that leaked TorchRL's process-wide sampling mode: the worker enters
    # its loss context after the main thread entered its own, and leaves it after the main left.
    import threading

    from tensordict.nn.probabilistic import interaction_type

    from equievo.objectives import optim

    actor, critic, td = _real_update_setup()
    loss = CoEvolutionPPOLoss(actor, critic)
    main_in, worker_in, main_out = threading.Event(), threading.Event(), threading.Event()
    critic_loss = loss.critic_loss

    def late_critic_loss(minibatch):
        assert main_in.wait(timeout=30)  # the main thread is inside its loss context
        return critic_loss(minibatch)

    def critic_forward(module, args):  # inside the worker's loss context
        worker_in.set()
        assert main_out.wait(timeout=30)

    def actor_forward(module, args):
        main_in.set()
        assert worker_in.wait(timeout=30)

    finite = optim.is_finite_loss

    def finite_then_release(loss_td):
        main_out.set()  # the main thread's loss forward (and its context) has returned
        return finite(loss_td)

    critic_hook = critic.register_forward_pre_hook(critic_forward)
    actor_hook = actor.module[0].register_forward_pre_hook(actor_forward)  # StageHeads: get_dist calls it
    monkeypatch.setattr(optim, "is_finite_loss", finite_then_release)
    monkeypatch.setattr(loss, "critic_loss", late_critic_loss)
    before = interaction_type()
    try:
        _, applied = ppo_update(loss, td, make_optimizers(actor, critic), critic_thread=True)
    finally:
        critic_hook.remove()
        actor_hook.remove()
    assert applied and main_in.is_set() and worker_in.is_set() and main_out.is_set()
    assert interaction_type() == before
