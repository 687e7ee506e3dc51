"""Reading the graph observation (docs/design.md §2) into tensors for the networks.

``read_graph`` flattens any batch shape to ``[B]`` and returns plain tensors,
optionally trimmed to the rows that hold real nodes (``trim_padding``; real nodes come
first, docs/design.md §1, so every network runs on ``[:, :n]`` and pads its outputs
back with ``pad_nodes``); ``select_samples`` picks a subset of the batch (the actor
runs each head on its own stage's samples only); ``node_features`` builds the invariant
per-node input of the topological GNNs:
the node scalars, the node vectors projected into a frame (Eq. 12) and flattened,
and a one-hot of the stage.

Physical reflections (docs/design.md "Reflections"): with a ``PseudoChannels`` the
features of pseudovector channels (``O^T z``) and of pseudoscalar columns are multiplied
by the frame's handedness ``det O`` (``frame_handedness``). The frame is equivariant
(``O -> R O`` under a mirror ``R``, so ``det O`` changes sign) and a pseudo quantity
changes sign relative to a true one, so the product is invariant under the physical
mirror, and unchanged under rotations (``det O`` is). Without one, every channel is
treated as a true scalar or vector (the paper's formal treatment).
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey

from equievo import keys
from equievo.episode import Stage
from equievo.modules.frames import canonicalize, frame_handedness
from equievo.modules.packed import PackedGraph
from equievo.modules.pseudo import PseudoChannels

NUM_STAGES = len(Stage)


class GraphInputs(NamedTuple):
    """The observation as tensors, batch flattened to ``[B]``."""

    scalars: torch.Tensor  # [B, N, S]
    vectors: torch.Tensor  # [B, N, 3, C]
    positions: torch.Tensor  # [B, N, 3]
    gravity: torch.Tensor  # [B, 3]
    goal: torch.Tensor  # [B, 3]
    parent: torch.Tensor  # [B, N]
    node_mask: torch.Tensor  # [B, N]
    stage: torch.Tensor  # [B]


GRAPH_KEYS: dict[str, NestedKey] = {
    "scalars": keys.NODE_SCALARS,
    "vectors": keys.NODE_VECTORS,
    "positions": keys.NODE_POSITIONS,
    "gravity": keys.GRAVITY,
    "goal": keys.GOAL,
    "parent": keys.PARENT,
    "node_mask": keys.NODE_MASK,
    "stage": keys.STAGE,
}


def read_graph(td: TensorDictBase, normalizer: torch.nn.Module | None = None, trim: bool = False) -> GraphInputs:
    """Reads, (optionally) trims and (optionally) normalises the graph observation.

    Args:
        td: TensorDict with the keys of ``GRAPH_KEYS`` and any batch shape. A missing
            ``keys.STAGE`` means CONTROL.
        normalizer: optional ``GraphObsNormalizer``.
        trim: drop the node rows past the last real node of the batch
            (``trim_padding``), before normalising.

    Returns:
        ``GraphInputs`` with the batch flattened (node dim ``n <= N`` when trimmed).
    """
    flat = td.reshape(-1) if td.batch_dims != 1 else td
    values = {}
    for name, key in GRAPH_KEYS.items():
        value = flat.get(key, None)
        if value is None:
            if name == "stage":
                value = torch.full(flat.batch_size, int(Stage.CONTROL), dtype=torch.long, device=flat.device)
            else:
                raise KeyError(f"graph observation: missing key {key!r} (needed as {name!r})")
        values[name] = value
    inputs = GraphInputs(**values)
    if inputs.vectors.ndim != 4 or inputs.vectors.shape[-2] != 3:
        raise ValueError(f"{keys.NODE_VECTORS!r}: expected [B, N, 3, C], got {list(inputs.vectors.shape)}")
    if trim:
        inputs = trim_padding(inputs)
    if normalizer is not None:
        s, v, p, g = normalizer(inputs.scalars, inputs.vectors, inputs.positions, inputs.goal)
        inputs = inputs._replace(scalars=s, vectors=v, positions=p, goal=g)
    return inputs


def real_rows(node_mask: torch.Tensor) -> int:
    """``n``: one past the last real node row of the batch (0 for an empty batch).

    With real nodes first (docs/design.md §1) this is the largest real-node count,
    ``node_mask.sum(-1).max()``; taking the last real row instead keeps every real
    node (and, parents being real, every edge) even if a row order broke that rule.

    Args:
        node_mask: ``[B, N]`` bool.

    Returns:
        ``n`` as a Python int.
    """
    if node_mask.numel() == 0:
        return 0
    rows = torch.arange(1, node_mask.shape[-1] + 1, device=node_mask.device)
    return int((node_mask * rows).amax())


def trim_padding(inputs: GraphInputs) -> GraphInputs:
    """Slices every node-indexed input to its first ``real_rows(node_mask)`` rows.

    Rows past the last real node are padding (zero, no edges: ``parent`` of a real
    node is a real row), so the networks compute the same real-node outputs on the
    trimmed graph; callers pad outputs back with ``pad_nodes``.

    Args:
        inputs: the graph observation, ``[B, N, ...]`` node fields.

    Returns:
        ``GraphInputs`` with ``[B, n, ...]`` node fields (views).
    """
    n = real_rows(inputs.node_mask)
    if n == inputs.node_mask.shape[-1] or inputs.node_mask.shape[0] == 0:
        return inputs
    return inputs._replace(
        scalars=inputs.scalars[:, :n],
        vectors=inputs.vectors[:, :n],
        positions=inputs.positions[:, :n],
        parent=inputs.parent[:, :n],
        node_mask=inputs.node_mask[:, :n],
    )


def pad_nodes(x: torch.Tensor, num_nodes: int) -> torch.Tensor:
    """Zero-pads the node dim (dim 1) of ``x`` back to ``num_nodes`` rows.

    Args:
        x: ``[B, n, ...]`` with ``n <= num_nodes``.
        num_nodes: ``N``.

    Returns:
        ``[B, N, ...]``, rows ``n:`` zero (``x`` itself when ``n == N``).
    """
    missing = num_nodes - x.shape[1]
    if missing == 0:
        return x
    if missing < 0:
        raise ValueError(f"pad_nodes: expected at most {num_nodes} node rows, got {x.shape[1]}")
    return torch.cat([x, x.new_zeros(x.shape[0], missing, *x.shape[2:])], dim=1)


def select_samples(inputs: GraphInputs, index: torch.Tensor) -> GraphInputs:
    """The samples ``index`` of the batch (``index_select`` on dim 0 of every field).

    Args:
        inputs: the graph observation.
        index: ``[K]`` int64 sample indices (may be empty).

    Returns:
        ``GraphInputs`` with batch size ``K``.
    """
    return GraphInputs(*(field.index_select(0, index) for field in inputs))


def stage_one_hot(stage: torch.Tensor, num_nodes: int, dtype: torch.dtype) -> torch.Tensor:
    """``[B]`` stage ids -> ``[B, N, 3]`` one-hot, broadcast over nodes."""
    one_hot = torch.nn.functional.one_hot(stage.long(), NUM_STAGES).to(dtype)
    return one_hot[:, None, :].expand(-1, num_nodes, -1)


def node_features(inputs: GraphInputs, frame: torch.Tensor, pseudo: PseudoChannels | None = None) -> torch.Tensor:
    """Invariant node input: ``[h_i, flatten(O^T z_i), one_hot(stage)]``.

    Args:
        inputs: the graph observation.
        frame: ``[B, 3, 3]`` frame (identity for the non-equivariant baselines).
        pseudo: pseudo channels, corrected by ``det O`` (module docstring); ``None``:
            every channel true (the paper).

    Returns:
        ``[B, N, S + 3 C + 3]``, zero on padding rows.
    """
    z = canonicalize(frame, inputs.vectors)
    scalars = inputs.scalars
    if pseudo is not None:
        hand = frame_handedness(frame)[:, None]  # [B, 1]: broadcast over nodes
        z, scalars = pseudo.correct_vectors(z, hand), pseudo.correct_scalars(scalars, hand)
    z = z.flatten(-2)
    n = scalars.shape[1]
    feats = torch.cat([scalars, z, stage_one_hot(inputs.stage, n, z.dtype)], dim=-1)
    return feats * inputs.node_mask[..., None].to(feats.dtype)


def packed_node_features(
    inputs: GraphInputs,
    frame: torch.Tensor,
    graph: PackedGraph,
    rows: torch.Tensor | None = None,
    pseudo: PseudoChannels | None = None,
) -> torch.Tensor:
    """``node_features`` on packed real nodes (the same values, without padding rows).

    Args:
        inputs: the graph observation.
        frame: ``[B, 3, 3]`` frame.
        graph: ``PackedGraph`` of ``inputs``.
        rows: optional packed rows to compute (default: all real nodes).
        pseudo: pseudo channels (as for ``node_features``).

    Returns:
        ``[R, S + 3 C + 3]`` for the packed rows.
    """
    vectors = graph.pack(inputs.vectors, rows)
    z = torch.einsum("rji,rjc->ric", graph.per_node(frame, rows), vectors)
    scalars = graph.pack(inputs.scalars, rows)
    if pseudo is not None:
        hand = graph.per_node(frame_handedness(frame), rows)
        z, scalars = pseudo.correct_vectors(z, hand), pseudo.correct_scalars(scalars, hand)
    z = z.flatten(-2)
    one_hot = torch.nn.functional.one_hot(graph.per_node(inputs.stage, rows).long(), NUM_STAGES).to(z.dtype)
    return torch.cat([scalars, z, one_hot], dim=-1)


def packed_design_features(inputs: GraphInputs, graph: PackedGraph) -> torch.Tensor:
    """The design heads' node input ``[h_i, one_hot(stage)]`` on packed real nodes.

    Args:
        inputs: the graph observation.
        graph: ``PackedGraph`` of ``inputs``.

    Returns:
        ``[R, S + 3]``.
    """
    one_hot = torch.nn.functional.one_hot(graph.per_node(inputs.stage).long(), NUM_STAGES)
    return torch.cat([graph.pack(inputs.scalars), one_hot.to(inputs.scalars.dtype)], dim=-1)
