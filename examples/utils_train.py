"""What the example scripts share: the env, the networks, the objective, the collector, the PPO epochs.

``train.py``, ``train_sumo.py``, ``evaluate.py``, ``tournament.py`` and ``experiments.py``
import these from here (as TorchRL's sota-implementations share a ``utils_*.py``), not from
each other. Every env is built through the task registry (``equievo.collectors.make_task_env``);
the scripts build the networks with the library's ``equievo.policy_loading.make_networks`` /
``make_side_networks`` (imported from there), which ``equievo.load_policy`` uses to rebuild a
checkpoint's policy.
"""

from __future__ import annotations

import logging

import numpy as np
import torch
from torchrl.envs import TransformedEnv

from equievo import collectors
from equievo.collectors import make_task_env, resolve_device
from equievo.configs import Config
from equievo.evaluation import evaluate_policy, record_episode
from equievo.objectives import CoEvolutionPPOLoss, make_optimizers, ppo_update, standardise_advantage
from equievo.utils.allocator import keep_freed_memory
from equievo.utils.checkpoint import get_rng_states, set_rng_states

log = logging.getLogger("equievo.train")


def make_env(cfg: Config, num_envs: int, seed: int, evolve: bool | None = None) -> TransformedEnv:
    """The task env of ``task.name``, with the design stages in front of it when the method
    evolves (``evolve``, default ``method.evolve``; :func:`equievo.collectors.make_task_env`,
    which Ray workers call too)."""
    return make_task_env(cfg, num_envs, seed, evolve)


def configure_torch(cfg: Config) -> None:
    """Seeds torch with ``seed``, sets its intra-op threads to ``collector.torch_threads``
    (the update switches to ``ppo.update_threads`` for its own phase) and, with
    ``ppo.keep_freed_memory``, keeps freed heap blocks for reuse (no page faults on the
    update's big tensors)."""
    torch.manual_seed(cfg.seed)
    torch.set_num_threads(cfg.collector.torch_threads)
    if cfg.ppo.keep_freed_memory:
        keep_freed_memory()


def make_objective(cfg: Config, actor, critic) -> tuple[CoEvolutionPPOLoss, torch.nn.Module, tuple]:
    """The PPO loss, its GAE value estimator and the two optimisers from ``ppo.*``."""
    p = cfg.ppo
    loss_module = CoEvolutionPPOLoss(
        actor,
        critic,
        clip_epsilon=p.clip_epsilon,
        entropy_coef=p.entropy_coef,
        critic_coef=p.critic_coef,
        loss_critic_type=p.loss_critic_type,
        normalize_advantage=p.normalize_advantage and p.advantage_scope == "minibatch",
        clip_value=p.clip_value,
    )
    advantage = loss_module.make_value_estimator(gamma=p.gamma, lmbda=p.lmbda).value_estimator
    optimizers = make_optimizers(actor, critic, policy_lr=p.lr_policy, value_lr=p.lr_value)
    return loss_module, advantage, optimizers


def make_collector(cfg: Config, env, actor, iterations: int):
    """One batch of ``[num_envs, T]`` per iteration, every env restarted at each batch:
    ``collector.kind=local`` steps ``env`` here, ``ray`` steps ``collector.workers``
    remote copies of it (:mod:`equievo.collectors`); the policy runs on ``device``, the
    env on the CPU."""
    return collectors.make_collector(cfg, env, actor, iterations, resolve_device(cfg.device))


def use_critic_thread(cfg: Config) -> bool:
    """``ppo.critic_thread``, its default (``None``) resolved: on for a graph-network critic
    (every method but ``plain`` with ``network.plain_network=mlp``, whose small MLP step is
    slower split over two threads) when ``ppo.update_threads >= 2``."""
    if cfg.ppo.critic_thread is not None:
        return cfg.ppo.critic_thread
    flat_mlp = cfg.method.name == "plain" and cfg.network.plain_network == "mlp"
    return cfg.ppo.update_threads >= 2 and not flat_mlp


def optimise(cfg: Config, loss_module, optimizers, flat) -> tuple[dict[str, float], int, int]:
    """``ppo.epochs`` passes over the batch in shuffled minibatches of ``ppo.minibatch_size``.

    Returns:
        The summed loss terms, the number of gradient steps and how many were skipped.
    """
    p = cfg.ppo
    skipped, loss_sums, n_steps = 0, {}, 0
    if p.normalize_advantage and p.advantage_scope == "batch":
        flat = standardise_advantage(flat)
    for _ in range(p.epochs):
        for idx in torch.randperm(flat.numel()).split(p.minibatch_size):
            loss_td, applied = ppo_update(
                loss_module, flat[idx], optimizers, p.max_grad_norm, critic_thread=use_critic_thread(cfg)
            )
            skipped += not applied
            n_steps += 1
            for k, v in loss_td.items():
                loss_sums[k] = loss_sums.get(k, 0.0) + float(v)
    return loss_sums, n_steps, skipped


def evaluate_during_training(cfg: Config, actor, iteration: int) -> dict[str, float]:
    """The ``logging.eval_every`` evaluation: ``logging.eval_episodes`` deterministic episodes
    (:func:`equievo.evaluation.evaluate_policy`) on an env of their own seed, as
    ``eval/<name>`` scalars. The RNG states are restored afterwards, so the training run
    draws exactly what it draws without it."""
    rng = get_rng_states()
    try:
        env = make_env(cfg, cfg.logging.eval_episodes, cfg.seed + 10_000)  # the final evaluation's episodes
        try:
            result = evaluate_policy(env, actor)
        finally:
            env.close()
    finally:
        set_rng_states(rng)
    return {f"eval/{k}": v for k, v in result.items() if isinstance(v, float)}


def log_episode_video(cfg: Config, logger, actor, step: int, fps: int = 30) -> None:
    """``logging.log_video``: films one deterministic episode (design steps held, then control;
    :func:`equievo.evaluation.record_episode`) and sends it as ``eval/video`` (``[1, T, 3, H, W]``
    uint8) to every backend of ``logger``; a backend that refuses it is named in a warning."""
    env = make_env(cfg, 1, cfg.seed + 20_000)
    try:
        frames, _ = record_episode(env, actor, hold_frames=fps // 2)
    finally:
        env.close()
    video = torch.from_numpy(np.stack(frames)).permute(0, 3, 1, 2).unsqueeze(0).contiguous()
    for sink in getattr(logger, "loggers", (logger,)):
        try:
            sink.log_video("eval/video", video, step=step, fps=fps)
        except Exception as error:  # a backend's optional video dependency (moviepy, ...) missing
            log.warning(
                "logging.log_video: %s could not log the video (%s: %s)",
                type(sink).__name__,
                type(error).__name__,
                error,
            )
