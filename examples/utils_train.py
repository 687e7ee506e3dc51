"""What the example scripts share: the env, the networks, the objective, the collector, the PPO epochs.

``train.py``, ``train_sumo.py``, ``evaluate.py``, ``tournament.py`` and ``experiments.py``
import these from here (as TorchRL's sota-implementations share a ``utils_*.py``), not from
each other. Every env is built through the task registry (``equievo.collectors.make_task_env``).
"""

from __future__ import annotations

import torch
from torchrl.envs import TransformedEnv

from equievo import collectors
from equievo.collectors import make_task_env, resolve_device
from equievo.configs import Config, MethodConfig
from equievo.envs.morphology import design_ops
from equievo.modules import make_actor, make_critic
from equievo.objectives import CoEvolutionPPOLoss, make_optimizers, ppo_update, standardise_advantage


def make_env(cfg: Config, num_envs: int, seed: int, evolve: bool | None = None) -> TransformedEnv:
    """The task env of ``task.name``, with the design stages in front of it when the method
    evolves (``evolve``, default ``method.evolve``; :func:`equievo.collectors.make_task_env`,
    which Ray workers call too)."""
    return make_task_env(cfg, num_envs, seed, evolve)


def lrf_options(cfg: Config) -> dict:
    """The geometric (LRF) network's sizes from ``network.*``: channels per layer, so the
    layer count is their length."""
    n = cfg.network
    return {"lrf_vector_channels": tuple(n.vector_channels), "lrf_scalar_channels": tuple(n.scalar_channels)}


def make_networks(
    cfg: Config, env=None, method: MethodConfig | None = None, dims: dict | None = None
) -> tuple[torch.nn.Module, torch.nn.Module]:
    """Actor and critic of the configured method and ablation switches (no weight sharing).

    Args:
        cfg: the run's config (``network.*`` sizes, ``method.*`` switches).
        env: env whose specs give the graph sizes (a single-agent task env).
        method: the method to build (default ``cfg.method``; Ants Sumo passes each side's).
        dims: explicit graph sizes ``num_scalars``, ``num_vectors``, ``attribute_dim``,
            ``max_nodes`` instead of ``env``'s (Ants Sumo: one agent's graph).
    """
    m, n = (method if method is not None else cfg.method), cfg.network
    dims = dict(dims or {})
    actor = make_actor(
        env,
        method=m.name,
        frame=m.actor_frame,
        equi_actor=m.actor_frame != "none",
        jsmlp=m.jsmlp,
        structure_hidden=n.structure_hidden,
        attribute_hidden=n.attribute_hidden,
        control_hidden=n.control_hidden,
        init_log_std=n.control_log_std,
        attribute_init_log_std=cfg.attribute_log_std(),
        parity=n.parity,
        plain_network=n.plain_network,
        **lrf_options(cfg),
        **dims,
    )
    critic = make_critic(
        env,
        method=m.name,
        frame=m.critic_frame,
        equi_critic=m.critic_frame != "none",
        gnn_hidden=n.value_hidden,
        mlp_hidden=n.value_mlp,
        parity=n.parity,
        plain_network=n.plain_network,
        **lrf_options(cfg),
        **{k: v for k, v in dims.items() if k in ("num_scalars", "num_vectors", "max_nodes")},
    )
    device = resolve_device(cfg.device)
    return actor.to(device), critic.to(device)


def configure_torch(cfg: Config) -> None:
    """Seeds torch with ``seed`` and sets its intra-op threads to ``collector.torch_threads``
    (the update switches to ``ppo.update_threads`` for its own phase)."""
    torch.manual_seed(cfg.seed)
    torch.set_num_threads(cfg.collector.torch_threads)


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
            loss_td, applied = ppo_update(loss_module, flat[idx], optimizers, p.max_grad_norm)
            skipped += not applied
            n_steps += 1
            for k, v in loss_td.items():
                loss_sums[k] = loss_sums.get(k, 0.0) + float(v)
    return loss_sums, n_steps, skipped


def make_side_networks(cfg: Config, method: MethodConfig, env) -> tuple[torch.nn.Module, torch.nn.Module]:
    """One side's actor and critic (single-agent modules; they run on ``td["agents"][:, k]``)."""
    dims = dict(env.base_env.graph_dims(), attribute_dim=design_ops.attribute_dim(cfg.task.attribute_mode))
    return make_networks(cfg, method=method, dims=dims)
