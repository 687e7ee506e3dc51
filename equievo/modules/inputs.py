"""Reading the graph observation (docs/design.md §2) into tensors for the networks.

``read_graph`` flattens any batch shape to ``[B]`` and returns plain tensors;
``node_features`` builds the invariant per-node input of the topological GNNs:
the node scalars, the node vectors projected into a frame (Eq. 12) and flattened,
and a one-hot of the stage.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey

from equievo import keys
from equievo.envs.stage import Stage
from equievo.modules.frames import canonicalize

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


def read_graph(td: TensorDictBase, normalizer: torch.nn.Module | None = None) -> GraphInputs:
    """Reads and (optionally) normalises the graph observation.

    Args:
        td: TensorDict with the keys of ``GRAPH_KEYS`` and any batch shape. A missing
            ``keys.STAGE`` means CONTROL.
        normalizer: optional ``GraphObsNormalizer``.

    Returns:
        ``GraphInputs`` with the batch flattened.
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
        raise ValueError(
            f"{keys.NODE_VECTORS!r}: expected [B, N, 3, C], got {list(inputs.vectors.shape)}"
        )
    if normalizer is not None:
        s, v, p, g = normalizer(inputs.scalars, inputs.vectors, inputs.positions, inputs.goal)
        inputs = inputs._replace(scalars=s, vectors=v, positions=p, goal=g)
    return inputs


def stage_one_hot(stage: torch.Tensor, num_nodes: int, dtype: torch.dtype) -> torch.Tensor:
    """``[B]`` stage ids -> ``[B, N, 3]`` one-hot, broadcast over nodes."""
    one_hot = torch.nn.functional.one_hot(stage.long(), NUM_STAGES).to(dtype)
    return one_hot[:, None, :].expand(-1, num_nodes, -1)


def node_features(inputs: GraphInputs, frame: torch.Tensor) -> torch.Tensor:
    """Invariant node input: ``[h_i, flatten(O^T z_i), one_hot(stage)]``.

    Args:
        inputs: the graph observation.
        frame: ``[B, 3, 3]`` frame (identity for the non-equivariant baselines).

    Returns:
        ``[B, N, S + 3 C + 3]``, zero on padding rows.
    """
    z = canonicalize(frame, inputs.vectors).flatten(-2)
    n = inputs.scalars.shape[1]
    feats = torch.cat([inputs.scalars, z, stage_one_hot(inputs.stage, n, z.dtype)], dim=-1)
    return feats * inputs.node_mask[..., None].to(feats.dtype)
