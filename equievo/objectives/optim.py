"""Optimisers and the guarded PPO update step (paper §4.2, Table 2).

Policy and value have their own Adam optimiser and learning rate and share no
weights; each optimiser's gradients are clipped to a global norm separately. A
minibatch whose loss (or gradient norm) is non-finite is skipped, logged and counted
by the caller, instead of poisoning the parameters.
"""

from __future__ import annotations

import concurrent.futures
import logging
import math
import os

import torch
from tensordict import TensorDictBase
from torchrl.envs.utils import set_exploration_type
from torchrl.modules.tensordict_module.rnn import set_recurrent_mode

from equievo import keys

logger = logging.getLogger(__name__)

#: The one worker thread of ``ppo_update(critic_thread=True)`` (created on first use, per process).
_critic_worker: dict[int, concurrent.futures.ThreadPoolExecutor] = {}
#: ``ppo_update(critic_thread=True)``: the share of the minibatch whose critic term the worker
#: runs; the calling thread runs the rest after the actor's terms. The critic's networks cost
#: more than the actor's (its frame network runs on every sample, the actor's on the control
#: samples only): equievo's 2048-sample step on 1 thread, CPU time, was about 490 ms for the
#: critic's term and 360 ms for the actor's (issue 17), so the worker takes about 7/8.
CRITIC_SHARE = 0.875


def make_optimizers(
    actor: torch.nn.Module,
    critic: torch.nn.Module,
    policy_lr: float = 5e-5,
    value_lr: float = 3e-4,
) -> tuple[torch.optim.Adam, torch.optim.Adam]:
    """Builds one Adam optimiser for the policy and one for the value function.

    Args:
        actor: the policy network.
        critic: the value network; must share no parameter with ``actor``.
        policy_lr: policy learning rate. Defaults to 5e-5.
        value_lr: value learning rate. Defaults to 3e-4.

    Returns:
        ``(policy_optimizer, value_optimizer)``.

    Raises:
        ValueError: if a learning rate is not positive, a network has no parameters,
            or the two networks share a parameter.
    """
    for name, lr in (("policy_lr", policy_lr), ("value_lr", value_lr)):
        if not lr > 0:
            raise ValueError(f"{name}: expected > 0, got {lr}.")
    actor_params = list(actor.parameters())
    critic_params = list(critic.parameters())
    for name, params in (("actor", actor_params), ("critic", critic_params)):
        if not params:
            raise ValueError(f"{name}: expected trainable parameters, got none.")
    shared = {id(p) for p in actor_params} & {id(p) for p in critic_params}
    if shared:
        raise ValueError(
            f"actor and critic share {len(shared)} parameter tensor(s); equievo trains "
            "policy and value without weight sharing (paper §4.2)."
        )
    return torch.optim.Adam(actor_params, lr=policy_lr), torch.optim.Adam(critic_params, lr=value_lr)


def clip_grad_norm(optimizer: torch.optim.Optimizer, max_norm: float = 40.0) -> torch.Tensor:
    """Clips the gradients of one optimiser's parameters to a global norm.

    Args:
        optimizer: the optimiser whose parameter groups are clipped together.
        max_norm: the largest allowed global L2 norm. Defaults to 40 (Table 2).

    Returns:
        The total gradient norm before clipping (a scalar tensor).
    """
    params = [p for group in optimizer.param_groups for p in group["params"]]
    return torch.nn.utils.clip_grad_norm_(params, max_norm)


def is_finite_loss(loss_td: TensorDictBase) -> bool:
    """Whether every ``loss_*`` entry of a loss output is finite.

    Args:
        loss_td: the output of a TorchRL loss module.

    Returns:
        ``True`` when all ``loss_*`` entries are finite (and there is at least one).

    Raises:
        KeyError: if ``loss_td`` holds no ``loss_*`` entry.
    """
    names = [k for k in loss_td.keys() if isinstance(k, str) and k.startswith("loss_")]
    if not names:
        raise KeyError(f"is_finite_loss: no 'loss_*' entry in {list(loss_td.keys())}.")
    return all(bool(torch.isfinite(loss_td.get(k)).all()) for k in names)


def total_loss(loss_td: TensorDictBase) -> torch.Tensor:
    """Sums the ``loss_*`` entries of a loss output."""
    names = [k for k in loss_td.keys() if isinstance(k, str) and k.startswith("loss_")]
    if not names:
        raise KeyError(f"total_loss: no 'loss_*' entry in {list(loss_td.keys())}.")
    return sum(loss_td.get(k) for k in names)


def ppo_update(
    loss_module: torch.nn.Module,
    minibatch: TensorDictBase,
    optimizers: tuple[torch.optim.Optimizer, ...],
    max_grad_norm: float | None = 40.0,
    names: tuple[str, ...] = ("policy", "value"),
    critic_thread: bool = False,
    critic_share: float = CRITIC_SHARE,
) -> tuple[TensorDictBase, bool]:
    """One guarded gradient step on a minibatch.

    Computes the loss, and unless a ``loss_*`` entry or a gradient norm is non-finite,
    back-propagates the sum of the ``loss_*`` entries, clips each optimiser's
    gradients to ``max_grad_norm`` and steps every optimiser. A skipped step is logged
    as a warning and leaves the parameters and the optimiser states unchanged.

    With ``critic_thread`` (a loss with ``critic_loss``, e.g. ``CoEvolutionPPOLoss``,
    whose actor and critic share no parameter) the critic's term runs forward and
    backward in a worker thread while this thread runs the actor's terms, each on one
    torch thread (restored afterwards): two cores used by two independent graphs instead
    of intra-op threads on their thin products. The worker takes the critic's term of
    the first ``critic_share`` of the samples; the calling thread, once the actor's
    terms are done, that of the rest (its gradient added after the worker's, so the sum
    is in a fixed order), which balances the two threads. The gradients, the step and
    the loss entries are those of the plain step up to float rounding (tested in
    float64); the critic's entries come last in the returned TensorDict.

    Args:
        loss_module: e.g. :class:`~equievo.objectives.CoEvolutionPPOLoss`.
        minibatch: the loss input.
        optimizers: the optimisers to step (policy and value).
        max_grad_norm: per-optimiser global norm clip; ``None`` disables clipping.
        names: one name per optimiser, used for the ``grad_norm_<name>`` entries.
        critic_thread: run the critic's term beside the actor's (above).
        critic_share: with ``critic_thread``, the share of the samples whose critic term
            the worker runs (``0 < critic_share <= 1``; 1: all of them).

    Returns:
        ``(loss_td, applied)``: the detached loss output with ``grad_norm_<name>``
        entries (one per optimiser, NaN when not computed) and whether the step was
        applied.

    Raises:
        ValueError: if ``names`` and ``optimizers`` differ in length.
    """
    if len(names) != len(optimizers):
        raise ValueError(f"names: expected one name per optimiser ({len(optimizers)}), got {list(names)}.")
    if not 0 < critic_share <= 1:
        raise ValueError(f"critic_share: expected 0 < critic_share <= 1, got {critic_share}.")
    if critic_thread:
        for opt in optimizers:
            opt.zero_grad(set_to_none=True)
        loss_td, applied = _backward_beside_critic(loss_module, minibatch, critic_share)
    else:
        loss_td = loss_module(minibatch)
        for opt in optimizers:
            opt.zero_grad(set_to_none=True)
        applied = is_finite_loss(loss_td)
        if applied:
            total_loss(loss_td).backward()
    norms = [torch.tensor(math.nan) for _ in optimizers]
    if applied:
        if max_grad_norm is not None:
            norms = [clip_grad_norm(opt, max_grad_norm) for opt in optimizers]
            applied = all(bool(torch.isfinite(n)) for n in norms)
        if applied:
            for opt in optimizers:
                opt.step()
        else:
            logger.warning("ppo_update: non-finite gradient norm %s; update skipped.", norms)
    else:
        bad = {k: float(v.detach()) for k, v in loss_td.items() if k.startswith("loss_")}
        logger.warning("ppo_update: non-finite loss %s; update skipped.", bad)
    for opt in optimizers:
        opt.zero_grad(set_to_none=True)
    loss_td = loss_td.detach()
    for name, norm in zip(names, norms, strict=True):
        loss_td.set(f"grad_norm_{name}", norm.detach().to(torch.float32))
    return loss_td, applied


def _critic_step(
    loss_module: torch.nn.Module, minibatch: TensorDictBase, weight: float
) -> tuple[torch.Tensor, torch.Tensor | None]:
    """The worker's part: the critic's term of ``minibatch``, back-propagated (times ``weight``) when finite."""
    torch.set_num_threads(1)
    with torch.enable_grad():
        loss, clip_fraction = loss_module.critic_loss(minibatch)
        if bool(torch.isfinite(loss).all()) and loss.requires_grad:
            (loss * weight).backward()
    return loss, clip_fraction


def _critic_rest(
    loss_module: torch.nn.Module, minibatch: TensorDictBase, weight: float
) -> tuple[torch.Tensor, torch.Tensor | None, list[tuple[torch.Tensor, torch.Tensor]]]:
    """The calling thread's part of the critic's term: its loss and its weighted gradients
    (returned, not accumulated, so they are added after the worker's in a fixed order)."""
    loss, clip_fraction = loss_module.critic_loss(minibatch)
    params = [p for p in loss_module.critic_network.parameters() if p.requires_grad]
    if not (bool(torch.isfinite(loss).all()) and loss.requires_grad and params):
        return loss, clip_fraction, []
    grads = torch.autograd.grad(loss * weight, params, allow_unused=True)
    return loss, clip_fraction, [(p, g) for p, g in zip(params, grads, strict=True) if g is not None]


def _weighted(a: torch.Tensor | None, b: torch.Tensor | None, wa: float, wb: float) -> torch.Tensor | None:
    if a is None or b is None:
        return a if b is None else b
    return (a.detach() * wa + b.detach() * wb).to(a.dtype)


def _backward_beside_critic(
    loss_module: torch.nn.Module, minibatch: TensorDictBase, critic_share: float = 1.0
) -> tuple[TensorDictBase, bool]:
    """The loss forward and backward with the critic's term in the worker thread.

    Returns:
        ``(loss_td, finite)``: the loss entries (the critic's last) and whether every
        ``loss_*`` entry is finite (only then were the gradients back-propagated).
    """
    if not hasattr(loss_module, "critic_loss"):
        raise TypeError(
            f"ppo_update(critic_thread=True): the loss module needs a critic_loss method "
            f"(CoEvolutionPPOLoss), got {type(loss_module).__name__}."
        )
    worker = _critic_worker.get(os.getpid())
    if worker is None:  # a forked child has none of its parent's threads
        worker = _critic_worker[os.getpid()] = concurrent.futures.ThreadPoolExecutor(
            max_workers=1, thread_name_prefix="equievo-critic"
        )
    flat = minibatch.reshape(-1)
    total = flat.numel()
    first = max(1, min(total, round(critic_share * total)))  # the worker's samples
    if not hasattr(loss_module, "critic_network"):  # no critic parameters to take gradients of here
        first = total
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    # TorchRL's loss methods enter process-wide contexts (the sampling mode, the recurrent
    # mode) and restore the value they found on exit; from two threads at once the last
    # restore could leave the inner value behind. Entered here first, every inner enter and
    # exit of both threads finds and restores this same value.
    modes = (set_exploration_type(getattr(loss_module, "deterministic_sampling_mode", None)), set_recurrent_mode(True))
    for mode in modes:
        mode.__enter__()
    rest = None
    try:
        future = worker.submit(_critic_step, loss_module, flat[:first].clone(False), first / total)
        try:
            loss_td = loss_module(minibatch, critic=False)
            actor_finite = is_finite_loss(loss_td)
            if actor_finite:
                total_loss(loss_td).backward()
            if first < total:
                rest = _critic_rest(loss_module, flat[first:], (total - first) / total)
        finally:
            concurrent.futures.wait([future])
        loss_critic, clip_fraction = future.result()
    finally:
        for mode in reversed(modes):
            mode.__exit__(None, None, None)
        torch.set_num_threads(threads)
    finite = actor_finite and bool(torch.isfinite(loss_critic).all())
    if rest is not None:
        rest_loss, rest_clip, rest_grads = rest
        w_first, w_rest = first / total, (total - first) / total
        loss_critic = _weighted(loss_critic, rest_loss, w_first, w_rest)
        clip_fraction = _weighted(clip_fraction, rest_clip, w_first, w_rest)
        finite = finite and bool(torch.isfinite(loss_critic).all())
        if finite:
            for param, grad in rest_grads:
                param.grad = grad if param.grad is None else param.grad + grad
    loss_td.set(keys.LOSS_CRITIC, loss_critic.detach() if rest is not None else loss_critic)
    if clip_fraction is not None:
        loss_td.set(keys.VALUE_CLIP_FRACTION, clip_fraction)
    return loss_td, finite
