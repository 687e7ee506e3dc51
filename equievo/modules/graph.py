"""Tree-graph helpers over padded morphology batches (docs/design.md §1).

A morphology batch is a ``[B, N]`` grid of node rows; ``parent[b, i]`` is the row of
node ``i``'s parent, ``-1`` for the root and for padding. Every real non-root node
``i`` defines one undirected edge ``(i, parent(i))``, used in both directions. All
helpers here work on the whole grid at once: the "down" edge of row ``i`` carries a
message from its parent to ``i``, the "up" edge of row ``i`` carries a message from
``i`` to its parent, and up messages are summed into their receivers. Both are
batched products with the one-hot parent matrix (``parent_matrix``).
"""

from __future__ import annotations

import math

import torch


def edge_mask(parent: torch.Tensor, node_mask: torch.Tensor) -> torch.Tensor:
    """Marks the rows that own an edge to their parent.

    Args:
        parent: ``[B, N]`` int64 parent rows, ``-1`` for the root and padding.
        node_mask: ``[B, N]`` bool, real nodes.

    Returns:
        ``[B, N]`` bool, true where row ``i`` is a real node with a parent.
    """
    return node_mask & (parent >= 0)


def parent_matrix(parent: torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
    """One-hot parent rows: ``P[b, i, j] = 1`` iff ``j`` is row ``i``'s parent (row 0 if none).

    Gathers and scatters over the tree are batched matrix products with ``P`` and its
    transpose: on the CPU they are several times faster than ``index_select`` /
    ``index_add_`` over the flattened rows (above all in the backward pass), and for
    ``N <= 64`` the ``[B, N, N]`` matrix is small.

    Args:
        parent: ``[B, N]`` int64 parent rows, ``-1`` where there is none.
        dtype: floating dtype of the features it will multiply.

    Returns:
        ``[B, N, N]`` matrix of zeros and ones.
    """
    return torch.nn.functional.one_hot(parent.clamp(min=0), parent.shape[-1]).to(dtype)


def gather_parent(x: torch.Tensor, parent: torch.Tensor) -> torch.Tensor:
    """Gathers the parent's features for every row (the root and padding get row 0).

    Args:
        x: ``[B, N, ...]`` node features.
        parent: ``[B, N]`` int64 parent rows, ``-1`` where there is none.

    Returns:
        ``[B, N, ...]`` features of each row's parent; rows without a parent hold
        row 0's features and must be masked by the caller.
    """
    return torch.bmm(parent_matrix(parent, x.dtype), _flat(x)).reshape(x.shape)


def sum_into_parents(x: torch.Tensor, parent: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Sums each row's features into its parent's row (a scatter as a matrix product).

    Args:
        x: ``[B, N, ...]`` per-row features (the "up" messages).
        parent: ``[B, N]`` int64 parent rows.
        mask: ``[B, N]`` bool, rows whose feature is sent (real nodes with a parent).

    Returns:
        ``[B, N, ...]``: row ``j`` holds the sum of ``x[i]`` over the masked children
        ``i`` of ``j``; zero elsewhere.
    """
    children = (parent_matrix(parent, x.dtype) * mask.unsqueeze(-1).to(x.dtype)).transpose(1, 2)
    return torch.bmm(children, _flat(x)).reshape(x.shape)


def neighbour_sum(x: torch.Tensor, parent: torch.Tensor, node_mask: torch.Tensor) -> torch.Tensor:
    """Sums the features of every node's tree neighbours (its parent and children).

    Args:
        x: ``[B, N, F]`` node features.
        parent: ``[B, N]`` int64 parent rows.
        node_mask: ``[B, N]`` bool, real nodes.

    Returns:
        ``[B, N, F]`` neighbour sums; zero on padding rows.
    """
    emask = edge_mask(parent, node_mask)
    from_parent = gather_parent(x, parent) * _expand(emask, x.ndim - 2).to(x.dtype)
    return from_parent + sum_into_parents(x, parent, emask)


def _flat(x: torch.Tensor) -> torch.Tensor:
    """``[B, N, ...] -> [B, N, F]`` (explicit sizes: also for an empty batch)."""
    return x.reshape(x.shape[0], x.shape[1], math.prod(x.shape[2:]))


def _expand(mask: torch.Tensor, extra_dims: int) -> torch.Tensor:
    return mask.reshape(*mask.shape, *([1] * extra_dims))
