"""A bounded, content-keyed cache of packed graphs for calls without a graph (the collector's).

During the control steps of an episode the bodies do not change, so the batch's
``keys.PARENT`` and ``keys.NODE_MASK`` are the same at every step, and so are the
``PackedGraph`` of the batch and its ``GraphPlan`` index plans (``equievo.modules.packed``:
a few dozen small index ops per call). :class:`GraphCache` keeps the last few graphs
keyed on the exact content of ``(parent, node_mask)``: a lookup compares the stored
copies with ``torch.equal`` (shape, dtype and every value), so a hit returns the graph
that ``PackedGraph.from_padded`` would build, never an approximation; a miss builds it
and evicts the least recently used entry. The graph's plans are memoised on the graph
itself (``PackedGraph.plan``), so a cached graph also reuses them.

Callers use it only when no autograd graph is built (``torch.is_grad_enabled()`` false):
the PPO update's minibatches are random draws, where a cache would never hit.
"""

from __future__ import annotations

from collections import OrderedDict

import torch

from equievo.modules.packed import PackedGraph


class GraphCache:
    """The last ``size`` packed graphs, keyed on the content of ``(parent, node_mask)``.

    Args:
        size: entries kept (least recently used evicted first); ``0`` disables caching.

    Raises:
        ValueError: ``size`` is negative.
    """

    def __init__(self, size: int = 2) -> None:
        if size < 0:
            raise ValueError(f"GraphCache argument 'size': expected >= 0, got {size}")
        self.size = size
        self._entries: OrderedDict[int, tuple[torch.Tensor, torch.Tensor, PackedGraph]] = OrderedDict()
        self._next_id = 0
        self.hits = 0
        self.misses = 0

    def __len__(self) -> int:
        return len(self._entries)

    def clear(self) -> None:
        """Drops every entry (the hit and miss counts are kept)."""
        self._entries.clear()

    @torch.no_grad()
    def graph(self, parent: torch.Tensor, node_mask: torch.Tensor) -> PackedGraph:
        """``PackedGraph.from_padded(parent, node_mask)``, reused when an equal key is cached.

        Args:
            parent: ``[B, N]`` int64 parent rows.
            node_mask: ``[B, N]`` bool real nodes.

        Returns:
            The packed graph (the cached object on a hit: its tensors must not be written to).
        """
        for entry_id, (key_parent, key_mask, graph) in self._entries.items():
            if (
                key_parent.shape == parent.shape
                and key_parent.device == parent.device
                and key_parent.dtype == parent.dtype
                and key_mask.dtype == node_mask.dtype
                and torch.equal(key_mask, node_mask)
                and torch.equal(key_parent, parent)
            ):
                self._entries.move_to_end(entry_id)
                self.hits += 1
                return graph
        self.misses += 1
        graph = PackedGraph.from_padded(parent, node_mask)
        if self.size == 0:
            return graph
        self._entries[self._next_id] = (parent.clone(), node_mask.clone(), graph)
        self._next_id += 1
        while len(self._entries) > self.size:
            self._entries.popitem(last=False)
        return graph
