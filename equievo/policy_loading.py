"""The networks of a run, built from its config, and a trained policy rebuilt from its checkpoint.

:func:`make_networks` is the one place an actor and a critic are built from a
:class:`~equievo.configs.Config` (``network.*`` sizes, ``method.*`` switches): the training
scripts, ``examples/evaluate.py`` and the tournament all call it, so a checkpoint's
weights always meet the modules they were trained in. :func:`load_policy` reads a
checkpoint of ``examples/train.py`` (one actor and critic) or ``examples/train_sumo.py``
(one per side), rebuilds the modules from the config saved in it (a ``preset=tiny``
checkpoint loads without the caller knowing its sizes), loads the weights and returns
them in eval mode on the chosen device::

    policy = equievo.load_policy("outputs/<run>/checkpoints/last.pt")
    td = policy.actor(env.reset())                      # the trained actor
    policy.actors[1], policy.critics[1]                 # Ants Sumo: side 1
"""

from __future__ import annotations

import dataclasses
import logging
import os
from collections.abc import Mapping

import torch
from torch import nn

from equievo.collectors import make_task_env, resolve_device
from equievo.configs import Config, MethodConfig, config_from_dict
from equievo.envs.morphology import design_ops
from equievo.methods import METHODS
from equievo.modules import make_actor, make_critic
from equievo.utils.checkpoint import CheckpointError, load_checkpoint

log = logging.getLogger(__name__)

#: The graph sizes ``make_networks`` takes instead of an env (``dims=``).
GRAPH_DIMS: tuple[str, ...] = ("num_scalars", "num_vectors", "attribute_dim", "max_nodes")


class CheckpointKindError(CheckpointError):
    """A readable checkpoint that holds no trained policy (no ``config`` and ``actor`` / ``actors``)."""


def lrf_options(cfg: Config) -> dict:
    """The geometric (LRF) network's sizes from ``network.*``: channels per layer, so the
    layer count is their length."""
    n = cfg.network
    return {"lrf_vector_channels": tuple(n.vector_channels), "lrf_scalar_channels": tuple(n.scalar_channels)}


def make_networks(
    cfg: Config,
    env=None,
    method: MethodConfig | None = None,
    dims: Mapping[str, int] | None = None,
    device: torch.device | str | None = None,
) -> tuple[nn.Module, nn.Module]:
    """Actor and critic of the configured method and ablation switches (no weight sharing).

    Args:
        cfg: the run's config (``network.*`` sizes, ``method.*`` switches).
        env: env whose specs give the graph sizes (a single-agent task env).
        method: the method to build (default ``cfg.method``; Ants Sumo passes each side's).
        dims: explicit graph sizes ``num_scalars``, ``num_vectors``, ``attribute_dim``,
            ``max_nodes`` instead of ``env``'s (Ants Sumo: one agent's graph).
        device: where the modules go (default: the config's ``device``).

    Raises:
        ValueError: naming ``dims`` when it holds a key other than :data:`GRAPH_DIMS`.
    """
    m, n = (method if method is not None else cfg.method), cfg.network
    dims = dict(dims or {})
    unknown = sorted(set(dims) - set(GRAPH_DIMS))
    if unknown:
        raise ValueError(f"dims: expected keys among {list(GRAPH_DIMS)}, got {unknown}.")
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
        **{k: v for k, v in dims.items() if k != "attribute_dim"},
    )
    device = resolve_device(cfg.device) if device is None else torch.device(device)
    return actor.to(device), critic.to(device)


def side_graph_dims(cfg: Config, env) -> dict[str, int]:
    """One Ants Sumo agent's graph sizes: the env's ``graph_dims()`` and the attribute size
    of ``task.attribute_mode``."""
    return dict(env.base_env.graph_dims(), attribute_dim=design_ops.attribute_dim(cfg.task.attribute_mode))


def make_side_networks(
    cfg: Config, method: MethodConfig, env, device: torch.device | str | None = None
) -> tuple[nn.Module, nn.Module]:
    """One side's actor and critic (single-agent modules; they run on ``td["agents"][:, k]``)."""
    return make_networks(cfg, method=method, dims=side_graph_dims(cfg, env), device=device)


@dataclasses.dataclass
class LoadedPolicy:
    """A trained policy rebuilt from a checkpoint (modules in eval mode).

    Attributes:
        actors: one actor per side (one for a single-agent task).
        critics: the matching critics.
        methods: each side's method config.
        config: the run's config.
        iteration: the training iteration the checkpoint was written at.
    """

    actors: list[nn.Module]
    critics: list[nn.Module]
    methods: list[MethodConfig]
    config: Config
    iteration: int

    @property
    def actor(self) -> nn.Module:
        """Side 0's (the only) actor."""
        return self.actors[0]

    @property
    def critic(self) -> nn.Module:
        """Side 0's (the only) critic."""
        return self.critics[0]


def checkpoint_methods(cfg: Config, checkpoint: Mapping) -> list[MethodConfig]:
    """Each side's method config: the config's, or the method table's entry where the
    checkpoint's recorded ``methods`` name another."""
    if "actors" not in checkpoint:
        return [cfg.method]
    configured = cfg.selfplay.side_methods(cfg.method)
    names = list(checkpoint.get("methods", [m.name for m in configured]))
    return [m if m.name == name else MethodConfig(**METHODS[name]) for m, name in zip(configured, names, strict=True)]


def load_policy(
    checkpoint: str | os.PathLike | Mapping,
    *,
    env=None,
    dims: Mapping[str, int] | None = None,
    device: torch.device | str = "cpu",
) -> LoadedPolicy:
    """Rebuilds the actor(s) and critic(s) a checkpoint was trained with and loads its weights.

    The sizes come from the config saved in the checkpoint. The graph sizes come from
    ``env`` (a single-agent task env; for Ants Sumo the ``AntsSumo`` env), or ``dims``
    (:data:`GRAPH_DIMS`), or else a one-scene env of the checkpoint's task built here and
    closed again.

    Args:
        checkpoint: a checkpoint path of ``examples/train.py`` or ``examples/train_sumo.py``,
            or the dict loaded from one.
        env: env whose specs give the graph sizes.
        dims: explicit graph sizes instead of ``env``'s.
        device: where the modules go. Defaults to the CPU.

    Raises:
        CheckpointKindError: the checkpoint holds no ``config`` or no ``actor`` / ``actors``
            (e.g. an optimiser dump or another program's file).
        CheckpointError: the file is unreadable (see :func:`equievo.utils.checkpoint.load_checkpoint`).
    """
    if isinstance(checkpoint, Mapping):
        state, where = checkpoint, "checkpoint dict"
    else:
        state, where = load_checkpoint(checkpoint, map_location="cpu"), repr(str(checkpoint))
    if "config" not in state or not ({"actor", "actors"} & set(state)):
        raise CheckpointKindError(
            f"load_policy: {where} is not a training checkpoint: expected the keys 'config' and 'actor' "
            f"(train.py) or 'actors' (train_sumo.py), got keys {sorted(state)}."
        )
    cfg = config_from_dict(state["config"])
    two_sided = "actors" in state
    methods = checkpoint_methods(cfg, state)
    owned = None
    if env is None and dims is None:
        owned = env = make_task_env(cfg, 1, 0, evolve=any(m.evolve for m in methods) if two_sided else None)
    try:
        if two_sided and dims is None:
            dims = side_graph_dims(cfg, env)
        actors, critics = [], []
        actor_states = state["actors"] if two_sided else [state["actor"]]
        critic_states = state.get("critics", [None] * len(actor_states)) if two_sided else [state.get("critic")]
        for method, actor_state, critic_state in zip(methods, actor_states, critic_states, strict=True):
            actor, critic = make_networks(cfg, None if dims is not None else env, method, dims, device=device)
            actor.load_state_dict(actor_state)
            if critic_state is not None:
                critic.load_state_dict(critic_state)
            actors.append(actor.eval())
            critics.append(critic.eval())
    finally:
        if owned is not None:
            owned.close()
    return LoadedPolicy(actors, critics, methods, cfg, int(state.get("iteration", 0)))


__all__ = [
    "CheckpointKindError",
    "GRAPH_DIMS",
    "LoadedPolicy",
    "checkpoint_methods",
    "load_policy",
    "lrf_options",
    "make_networks",
    "make_side_networks",
    "side_graph_dims",
]
