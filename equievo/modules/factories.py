"""Factories for the actors and critics the experiments compare (paper §4.2, §4.4).

Methods (paper §4.2, App. E.2): ``"plain"`` (X), ``"equi"`` (EquiX), ``"evo"`` (EvoX), ``"equievo"``
(EquiEvoX). "Equi" is the network side: the control head and the critic see the
node vectors through a learned subequivariant LRF (``frame="learned"``) instead of as
raw world-frame numbers (``frame="none"``). "Evo" is the environment side (the
``StructureStage`` / ``AttributeStage`` transforms): every actor has all three heads
and picks by ``keys.STAGE``; without design transforms the stage is always CONTROL,
so ``"plain"`` and ``"evo"`` build the same networks, as do ``"equi"`` and
``"equievo"``. Ablations: ``frame="goal"`` (Evo+DN), ``frame="heading"`` (Evo+HN),
``equi_actor`` / ``equi_critic`` (EquiActor, EquiCritic), ``jsmlp``.

``plain_network`` (``method="plain"`` only): ``"mlp"`` (the default, the paper's code's
fixed-body baselines: an MLP on the flattened state, ``equievo.modules.flat_mlp``) or
``"gnn"`` (the GraphConv networks of the other methods without a frame).

``parity`` (docs/design.md "Reflections"): ``"physical"`` (default) treats the
observation's pseudovectors and pseudoscalars so that a physically mirrored scene
gets the mirrored action and the same value; ``"paper"`` treats every channel as a
true vector / scalar, as the paper does (invariant under the formal reflection only).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from typing import Literal

import torch
from torch import nn

from equievo import keys
from equievo.channels import NUM_SCALARS, NUM_VECTORS, channel_parity
from equievo.methods import FRAMES, METHOD_NAMES, Frame, Method
from equievo.modules.actor import CoEvolutionActor
from equievo.modules.critic import CoEvolutionCritic
from equievo.modules.flat_mlp import FlatMLPActor
from equievo.modules.flat_mlp_critic import FlatMLPCritic
from equievo.modules.frames import GoalFrame, HeadingFrame, IdentityFrame, LocalReferenceFrame
from equievo.modules.normalizer import GraphObsNormalizer
from equievo.modules.pseudo import PseudoChannels

logger = logging.getLogger(__name__)

Parity = Literal["physical", "paper"]
PARITIES: tuple[str, ...] = ("physical", "paper")
#: ``plain_network`` choices: the network of ``method="plain"`` (the fixed-body baseline).
PLAIN_NETWORKS: tuple[str, ...] = ("mlp", "gnn")
#: Vector channel used as ``v`` by the hand-crafted frames (linear velocity, docs/design.md §2).
VELOCITY_CHANNEL = 1


def graph_dims(
    env=None,
    num_scalars: int | None = None,
    num_vectors: int | None = None,
    attribute_dim: int | None = None,
    max_nodes: int | None = None,
) -> dict[str, int]:
    """Reads ``S``, ``C``, ``A``, ``N`` from an env's specs, or takes them explicitly.

    Args:
        env: optional env with ``observation_spec`` and ``full_action_spec``.
        num_scalars: ``S`` (overrides the env).
        num_vectors: ``C`` (overrides the env).
        attribute_dim: ``A`` (overrides the env; 0 if the env has no attribute action).
        max_nodes: ``N`` (overrides the env).

    Returns:
        Dict with ``num_scalars``, ``num_vectors``, ``attribute_dim``, ``max_nodes``.
    """
    dims = dict(num_scalars=num_scalars, num_vectors=num_vectors, attribute_dim=attribute_dim, max_nodes=max_nodes)
    if env is not None:
        obs, act = env.observation_spec, env.full_action_spec
        from_env = {
            "num_scalars": obs[keys.NODE_SCALARS].shape[-1],
            "num_vectors": obs[keys.NODE_VECTORS].shape[-1],
            "max_nodes": obs[keys.NODE_MASK].shape[-1],
            "attribute_dim": act[keys.ATTRIBUTE_ACTION].shape[-1] if keys.ATTRIBUTE_ACTION in act.keys(True) else 0,
        }
        dims = {k: (v if v is not None else from_env[k]) for k, v in dims.items()}
    if dims["attribute_dim"] is None:
        dims["attribute_dim"] = 0
    missing = [k for k, v in dims.items() if v is None]
    if missing:
        raise ValueError(f"graph dims: {missing} not given and no env to read them from")
    return {k: int(v) for k, v in dims.items()}


def _check_choice(name: str, value: str, choices: tuple[str, ...]) -> None:
    if value not in choices:
        raise ValueError(f"{name}: expected one of {list(choices)}, got {value!r}")


def resolve_frame(method: str, frame: str | None, equivariant: bool | None, role: str) -> str:
    """Maps (method, frame, equi switch) to a frame name; see the module docstring.

    Args:
        method: one of ``METHOD_NAMES``.
        frame: explicit frame or ``None``.
        equivariant: the ``equi_actor`` / ``equi_critic`` switch or ``None``.
        role: ``"actor"`` or ``"critic"`` (for error messages).

    Returns:
        One of ``FRAMES``.
    """
    _check_choice("method", method, METHOD_NAMES)
    if frame is not None:
        _check_choice("frame", frame, FRAMES)
    equi = equivariant if equivariant is not None else method in ("equi", "equievo")
    if frame is None:
        return "learned" if equi else "none"
    if equivariant is False and frame != "none":
        raise ValueError(f"equi_{role}=False needs frame 'none' or None, got frame={frame!r}")
    return frame


def _heading_channel(env, heading_channel: int | None) -> int:
    if heading_channel is not None:
        return heading_channel
    names = getattr(env, "vector_channel_names", None)
    if names is not None and "heading" in names:
        return list(names).index("heading")
    logger.warning(
        "frame='heading': no 'heading' vector channel found (env.vector_channel_names); "
        "using the root's linear velocity channel %d as the heading",
        VELOCITY_CHANNEL,
    )
    return VELOCITY_CHANNEL


def make_pseudo_channels(
    parity: str,
    num_scalars: int,
    num_vectors: int,
    scalar_parity: Sequence[int] | None = None,
    vector_parity: Sequence[int] | None = None,
) -> PseudoChannels | None:
    """The ``PseudoChannels`` of a parity treatment, or ``None`` when there are none.

    ``"physical"`` takes the parities given, else the graph observation's
    (``equievo.channels.channel_parity``: its layout, task extras true). A
    graph narrower than that layout (a synthetic test graph) with no parities given
    has no known pseudo channels: every channel is taken as true (logged).

    Args:
        parity: one of ``PARITIES``.
        num_scalars: ``S``. num_vectors: ``C``.
        scalar_parity: optional ``+1`` / ``-1`` per scalar column.
        vector_parity: optional ``+1`` / ``-1`` per vector channel.

    Returns:
        ``PseudoChannels``, or ``None`` for ``"paper"`` and for graphs without pseudo channels.

    Raises:
        ValueError: unknown parity, or parities of the wrong length.
    """
    _check_choice("parity", parity, PARITIES)
    if parity == "paper":
        return None
    if scalar_parity is None or vector_parity is None:
        if num_scalars >= NUM_SCALARS and num_vectors >= NUM_VECTORS:
            default_s, default_v = channel_parity(num_scalars, num_vectors)
        else:
            logger.info(
                "parity='physical': a %d-scalar, %d-vector graph is narrower than the observation layout "
                "and no parities were given; every channel is taken as true",
                num_scalars,
                num_vectors,
            )
            default_s, default_v = (1,) * num_scalars, (1,) * num_vectors
        scalar_parity = default_s if scalar_parity is None else scalar_parity
        vector_parity = default_v if vector_parity is None else vector_parity
    widths = (("scalar_parity", scalar_parity, num_scalars), ("vector_parity", vector_parity, num_vectors))
    for name, values, width in widths:
        if len(values) != width:
            raise ValueError(f"{name}: expected {width} entries, got {len(values)}")
    if all(p > 0 for p in scalar_parity) and all(p > 0 for p in vector_parity):
        return None
    return PseudoChannels(scalar_parity, vector_parity)


def lrf_options(
    vector_channels: int | tuple[int, ...] | None = None,
    scalar_channels: int | tuple[int, ...] | None = None,
    num_layers: int | None = None,
) -> dict[str, int]:
    """``LocalReferenceFrame`` size arguments from config-style values.

    The config gives per-layer widths (``network.vector_channels = (16, 16, 16)``);
    the LRF's layers are residual, so every layer has the same width and the tuple's
    length is the layer count. An int is a width; ``None`` keeps the LRF default.

    Args:
        vector_channels: ``m`` (int) or one width per layer (all equal).
        scalar_channels: ``d`` (int) or one width per layer (all equal).
        num_layers: ``L``; must agree with the tuples' lengths when both are given.

    Returns:
        Keyword arguments ``vector_channels``, ``scalar_channels``, ``num_layers``
        (only the ones given).

    Raises:
        ValueError: unequal widths in a tuple, or layer counts that disagree.
    """
    options: dict[str, int] = {}
    layers = {} if num_layers is None else {"lrf_layers": int(num_layers)}
    for name, value in (("vector_channels", vector_channels), ("scalar_channels", scalar_channels)):
        if value is None:
            continue
        if isinstance(value, int):
            options[name] = value
            continue
        widths = tuple(int(v) for v in value)
        if not widths or len(set(widths)) != 1:
            raise ValueError(f"lrf_{name}: expected one width repeated per (residual) layer, got {widths}")
        options[name] = widths[0]
        layers[f"lrf_{name}"] = len(widths)
    if len(set(layers.values())) > 1:
        raise ValueError(f"LRF layer counts disagree: {layers}")
    if layers:
        options["num_layers"] = next(iter(layers.values()))
    return options


def make_frame(
    name: str,
    num_scalars: int,
    num_vectors: int,
    env=None,
    heading_channel: int | None = None,
    lrf_vector_channels: int | tuple[int, ...] | None = None,
    lrf_scalar_channels: int | tuple[int, ...] | None = None,
    lrf_layers: int | None = None,
    pseudo: PseudoChannels | None = None,
    **lrf_kwargs,
) -> nn.Module:
    """Builds a frame module by name.

    Args:
        name: one of ``FRAMES``.
        num_scalars: ``S``. num_vectors: ``C``.
        env: optional env (channel names for the heading frame).
        heading_channel: root vector channel of the heading (``frame="heading"``).
        lrf_vector_channels: LRF GNN vector channels (``lrf_options``; learned frame only).
        lrf_scalar_channels: LRF GNN scalar channels.
        lrf_layers: LRF message-passing layers.
        pseudo: pseudo channels (``make_pseudo_channels``): the frame is built from the
            true channels only; ``None``: from every channel.
        **lrf_kwargs: more ``LocalReferenceFrame`` arguments (``hidden``, ``packed``, ...).

    Returns:
        The frame module.
    """
    _check_choice("frame", name, FRAMES)
    if name == "learned":
        sizes = lrf_options(lrf_vector_channels, lrf_scalar_channels, lrf_layers)
        return LocalReferenceFrame(num_vectors, num_scalars, **sizes, pseudo=pseudo, **lrf_kwargs)
    if name == "goal":
        return GoalFrame(second_channel=VELOCITY_CHANNEL, pseudo=pseudo)
    if name == "heading":
        channel = _heading_channel(env, heading_channel)
        second = VELOCITY_CHANNEL if channel != VELOCITY_CHANNEL else 0
        return HeadingFrame(channel, second_channel=second, pseudo=pseudo)
    return IdentityFrame()


def make_actor(
    env=None,
    method: Method = "equievo",
    frame: Frame | None = None,
    equi_actor: bool | None = None,
    jsmlp: bool = False,
    normalize: bool = True,
    heading_channel: int | None = None,
    num_scalars: int | None = None,
    num_vectors: int | None = None,
    attribute_dim: int | None = None,
    max_nodes: int | None = None,
    lrf_vector_channels: int | tuple[int, ...] | None = None,
    lrf_scalar_channels: int | tuple[int, ...] | None = None,
    lrf_layers: int | None = None,
    parity: Parity = "physical",
    scalar_parity: Sequence[int] | None = None,
    vector_parity: Sequence[int] | None = None,
    plain_network: str = "mlp",
    **kwargs,
) -> CoEvolutionActor:
    """Builds the actor of a method / ablation.

    Mapping: ``frame=None`` means ``"learned"`` when the actor is equivariant
    (``equi_actor``, default: method in {"equi", "equievo"}) and ``"none"`` otherwise;
    ``"plain"`` / ``"evo"`` differ only through the env's design stages (module
    docstring). Examples: EquiEvo = ``method="equievo"``; Evo+DN = ``method="evo",
    frame="goal"``; EquiCritic (plain actor) = ``method="equievo", equi_actor=False``.

    Args:
        env: env to read dims from (``observation_spec``, ``full_action_spec``).
        method: one of ``"plain", "equi", "evo", "equievo"``.
        frame: one of ``"learned", "goal", "heading", "none"`` or ``None``.
        equi_actor: force the actor (non-)equivariant (ablations).
        jsmlp: JSMLP control output head.
        normalize: attach a ``GraphObsNormalizer``.
        heading_channel: root vector channel for ``frame="heading"``.
        num_scalars: ``S`` without env. num_vectors: ``C``. attribute_dim: ``A``.
        max_nodes: ``N``.
        lrf_vector_channels: LRF GNN vector channels (``network.vector_channels``;
            see ``lrf_options``). Used by ``frame="learned"`` only.
        lrf_scalar_channels: LRF GNN scalar channels (``network.scalar_channels``).
        lrf_layers: LRF message-passing layers (default: the tuples' length, else 3).
        parity: ``"physical"`` or ``"paper"`` (module docstring, ``make_pseudo_channels``).
        scalar_parity: ``+1`` / ``-1`` per scalar column (default: the env's layout).
        vector_parity: ``+1`` / ``-1`` per vector channel (default: the env's layout).
        plain_network: ``method="plain"``: ``"mlp"`` (a ``FlatMLPActor``; ``kwargs``
            other than ``init_log_std`` are then ignored) or ``"gnn"``.
        **kwargs: forwarded to ``CoEvolutionActor``.

    Returns:
        A ``CoEvolutionActor``.

    Raises:
        ValueError: unknown method or frame, or contradictory switches.
    """
    name = resolve_frame(method, frame, equi_actor, "actor")
    dims = graph_dims(env, num_scalars, num_vectors, attribute_dim, max_nodes)
    if _flat_mlp(method, name, plain_network, jsmlp):
        normalizer = _normalizer(dims, None) if normalize else None
        return FlatMLPActor(
            dims["num_scalars"],
            dims["num_vectors"],
            dims["max_nodes"],
            init_log_std=kwargs.get("init_log_std", 0.0),
            normalizer=normalizer,
            attribute_dim=dims["attribute_dim"],
        )
    pseudo = _pseudo_for(name, parity, dims, scalar_parity, vector_parity)
    frame_module = make_frame(
        name,
        dims["num_scalars"],
        dims["num_vectors"],
        env,
        heading_channel,
        lrf_vector_channels,
        lrf_scalar_channels,
        lrf_layers,
        pseudo=_copy(pseudo),
    )
    normalizer = _normalizer(dims, pseudo) if normalize else None
    return CoEvolutionActor(
        dims["num_scalars"],
        dims["num_vectors"],
        dims["attribute_dim"],
        dims["max_nodes"],
        frame_module,
        jsmlp=jsmlp,
        normalizer=normalizer,
        pseudo=pseudo,
        **kwargs,
    )


def make_critic(
    env=None,
    method: Method = "equievo",
    frame: Frame | None = None,
    equi_critic: bool | None = None,
    normalize: bool = True,
    heading_channel: int | None = None,
    num_scalars: int | None = None,
    num_vectors: int | None = None,
    max_nodes: int | None = None,
    lrf_vector_channels: int | tuple[int, ...] | None = None,
    lrf_scalar_channels: int | tuple[int, ...] | None = None,
    lrf_layers: int | None = None,
    parity: Parity = "physical",
    scalar_parity: Sequence[int] | None = None,
    vector_parity: Sequence[int] | None = None,
    plain_network: str = "mlp",
    **kwargs,
) -> CoEvolutionCritic:
    """Builds the critic of a method / ablation (same mapping as ``make_actor``).

    Args:
        env: env to read dims from.
        method: one of ``"plain", "equi", "evo", "equievo"``.
        frame: one of ``"learned", "goal", "heading", "none"`` or ``None``.
        equi_critic: force the critic (non-)equivariant (ablations).
        normalize: attach a ``GraphObsNormalizer``.
        heading_channel: root vector channel for ``frame="heading"``.
        num_scalars: ``S`` without env. num_vectors: ``C``. max_nodes: ``N``.
        lrf_vector_channels: LRF GNN vector channels (as for ``make_actor``).
        lrf_scalar_channels: LRF GNN scalar channels.
        lrf_layers: LRF message-passing layers.
        parity: ``"physical"`` or ``"paper"`` (as for ``make_actor``).
        scalar_parity: ``+1`` / ``-1`` per scalar column (default: the env's layout).
        vector_parity: ``+1`` / ``-1`` per vector channel (default: the env's layout).
        plain_network: ``method="plain"``: ``"mlp"`` (a ``FlatMLPCritic``; ``kwargs`` are
            then ignored) or ``"gnn"``.
        **kwargs: forwarded to ``CoEvolutionCritic``.

    Returns:
        A ``CoEvolutionCritic``.

    Raises:
        ValueError: unknown method or frame, or contradictory switches.
    """
    name = resolve_frame(method, frame, equi_critic, "critic")
    dims = graph_dims(env, num_scalars, num_vectors, 0, max_nodes if max_nodes is not None else 1)
    if _flat_mlp(method, name, plain_network, False):
        dims = graph_dims(env, num_scalars, num_vectors, 0, max_nodes)  # the MLP's width needs N
        normalizer = _normalizer(dims, None) if normalize else None
        return FlatMLPCritic(dims["num_scalars"], dims["num_vectors"], dims["max_nodes"], normalizer=normalizer)
    pseudo = _pseudo_for(name, parity, dims, scalar_parity, vector_parity)
    frame_module = make_frame(
        name,
        dims["num_scalars"],
        dims["num_vectors"],
        env,
        heading_channel,
        lrf_vector_channels,
        lrf_scalar_channels,
        lrf_layers,
        pseudo=_copy(pseudo),
    )
    normalizer = _normalizer(dims, pseudo) if normalize else None
    return CoEvolutionCritic(
        dims["num_scalars"], dims["num_vectors"], frame_module, normalizer=normalizer, pseudo=pseudo, **kwargs
    )


def _flat_mlp(method: str, frame: str, plain_network: str, jsmlp: bool) -> bool:
    """Whether ``method`` builds the flattened-state MLP (``plain_network="mlp"`` and ``method="plain"``)."""
    _check_choice("plain_network", plain_network, PLAIN_NETWORKS)
    if method != "plain" or plain_network != "mlp":
        return False
    if frame != "none" or jsmlp:
        raise ValueError(
            f"plain_network: 'mlp' has no frame and no JSMLP head, got frame={frame!r}, jsmlp={jsmlp}; "
            "use plain_network='gnn' for those"
        )
    return True


def _pseudo_for(frame: str, parity: str, dims: dict, scalar_parity, vector_parity) -> PseudoChannels | None:
    """Pseudo channels for a network: none without a frame (``"none"``: nothing is equivariant)."""
    pseudo = make_pseudo_channels(parity, dims["num_scalars"], dims["num_vectors"], scalar_parity, vector_parity)
    return None if frame == "none" else pseudo


def _copy(pseudo: PseudoChannels | None) -> PseudoChannels | None:
    """A separate instance for the frame (no module shared between two parents)."""
    if pseudo is None:
        return None
    signs = (torch.where(pseudo.odd_scalars, -1, 1).tolist(), torch.where(pseudo.odd_vectors, -1, 1).tolist())
    return PseudoChannels(*signs)


def _normalizer(dims: dict, pseudo: PseudoChannels | None) -> GraphObsNormalizer:
    odd = [] if pseudo is None else pseudo.odd_scalars.nonzero().squeeze(-1).tolist()
    return GraphObsNormalizer(dims["num_scalars"], dims["num_vectors"], odd_scalars=odd)
