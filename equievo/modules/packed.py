"""Packed graphs: the real nodes of a padded ``[B, N]`` batch as one flat list.

The padded TensorDict is the contract between components (docs/design.md §1); the
graph networks pack at their edge. ``PackedGraph.from_padded`` lists the real rows of
the grid once per forward pass (no grad): row ``r`` of the packed list is grid cell
``flat_index[r]`` of sample ``sample[r]``, slot ``slot[r]`` (the root is slot 0), and
``parent[r]`` is the packed row of its parent (``-1`` for none). Every tree edge is
used in both directions; messages are gathered with ``index_select`` and summed into
their receivers with ``index_add``, so padding never enters a matmul.

``GraphPlan`` is the index plan of ``L`` message-passing layers. With ``read="all"``
every layer updates every node. With ``read="root"`` (the LRF and the critic read
their network at the root only) layer ``l`` of ``L`` updates only the nodes within
``L - l`` edges of the root: the last layer the root alone, the one before the root
and its neighbours, and so on; the inputs are needed within ``L`` edges. Both plans
give the root the same output (tested against each other and the padded layers).
"""

from __future__ import annotations

import dataclasses
from typing import Literal

import torch


@dataclasses.dataclass(frozen=True)
class GraphLevel:
    """The index plan of one layer: which input rows get an output, which edges carry messages.

    Attributes:
        keep: ``[R_out]`` rows of the layer input that the layer updates (``None``: all).
        senders: ``[E]`` layer-input rows sending a message.
        receivers: ``[E]`` layer-output rows receiving it (targets of ``index_add``).
        receiver_inputs: ``[E]`` the receivers as layer-input rows (``keep[receivers]``).
        num_out: ``R_out``.
    """

    keep: torch.Tensor | None
    senders: torch.Tensor
    receivers: torch.Tensor
    receiver_inputs: torch.Tensor
    num_out: int

    def kept(self, x: torch.Tensor) -> torch.Tensor:
        """The layer-input rows that get an output (``x`` itself when all do)."""
        return x if self.keep is None else x.index_select(0, self.keep)


@dataclasses.dataclass(frozen=True)
class GraphPlan:
    """Index plans of ``L`` stacked layers over a ``PackedGraph``.

    Attributes:
        input_rows: ``[R_0]`` packed rows whose features the first layer reads.
        levels: one ``GraphLevel`` per layer.
        output_rows: ``[R_L]`` packed rows the last layer outputs, in packed order.
    """

    input_rows: torch.Tensor
    levels: tuple[GraphLevel, ...]
    output_rows: torch.Tensor


@dataclasses.dataclass(frozen=True)
class PackedGraph:
    """Real nodes of a padded morphology batch, with their tree edges as index lists.

    Attributes:
        batch_size: ``B``.
        num_nodes: ``N``, rows per sample of the padded grid.
        flat_index: ``[R]`` grid cells ``b * N + i`` of the real nodes, ascending.
        sample: ``[R]`` sample of each real node.
        slot: ``[R]`` row of each real node inside its sample (0: the root).
        parent: ``[R]`` packed row of the parent, ``-1`` for none.
        child_rows: ``[E]`` packed rows that have a parent (one per tree edge).
        parent_rows: ``[E]`` their parents' packed rows.
    """

    batch_size: int
    num_nodes: int
    flat_index: torch.Tensor
    sample: torch.Tensor
    slot: torch.Tensor
    parent: torch.Tensor
    child_rows: torch.Tensor
    parent_rows: torch.Tensor
    #: ``plan``'s results by ``(num_layers, read)``: a graph is immutable, so are its plans.
    _plans: dict = dataclasses.field(default_factory=dict, init=False, repr=False, compare=False)

    @classmethod
    @torch.no_grad()
    def from_padded(cls, parent: torch.Tensor, node_mask: torch.Tensor) -> PackedGraph:
        """Lists the real nodes and edges of a padded batch.

        Args:
            parent: ``[B, N]`` int64 parent rows, ``-1`` for the root and padding.
            node_mask: ``[B, N]`` bool, real nodes.

        Returns:
            The ``PackedGraph``. A real node whose parent row is padding has no edge.
        """
        if parent.shape != node_mask.shape or parent.ndim != 2:
            raise ValueError(
                f"PackedGraph: parent and node_mask must both be [B, N], got {list(parent.shape)} "
                f"and {list(node_mask.shape)}"
            )
        b, n = node_mask.shape
        flat_index = node_mask.reshape(-1).nonzero().squeeze(-1)
        sample = torch.div(flat_index, n, rounding_mode="floor") if n else flat_index
        slot = flat_index - sample * n
        position = torch.full((b * n,), -1, dtype=torch.long, device=parent.device)
        position[flat_index] = torch.arange(flat_index.numel(), device=parent.device)
        parent_slot = parent.reshape(-1).index_select(0, flat_index)
        parent_row = position.index_select(0, (sample * n + parent_slot.clamp(min=0)))
        parent_row = torch.where(parent_slot >= 0, parent_row, torch.full_like(parent_row, -1))
        child_rows = (parent_row >= 0).nonzero().squeeze(-1)
        return cls(b, n, flat_index, sample, slot, parent_row, child_rows, parent_row.index_select(0, child_rows))

    @property
    def num_real(self) -> int:
        """``R``, the number of real nodes."""
        return self.flat_index.numel()

    def pack(self, x: torch.Tensor, rows: torch.Tensor | None = None) -> torch.Tensor:
        """``[B, N, ...]`` padded features -> ``[R, ...]`` (or the packed ``rows`` only)."""
        index = self.flat_index if rows is None else self.flat_index.index_select(0, rows)
        return x.reshape(self.batch_size * self.num_nodes, *x.shape[2:]).index_select(0, index)

    def per_node(self, x: torch.Tensor, rows: torch.Tensor | None = None) -> torch.Tensor:
        """``[B, ...]`` per-sample features -> ``[R, ...]``, each node's sample's row."""
        index = self.sample if rows is None else self.sample.index_select(0, rows)
        return x.index_select(0, index)

    def unpack(self, x: torch.Tensor, num_nodes: int | None = None) -> torch.Tensor:
        """``[R, ...]`` packed features -> ``[B, N', ...]``, zero on padding (``N'``: ``num_nodes`` or ``N``)."""
        width = self.num_nodes if num_nodes is None else num_nodes
        if width < self.num_nodes:
            raise ValueError(f"PackedGraph.unpack: expected num_nodes >= {self.num_nodes}, got {width}")
        index = self.flat_index if width == self.num_nodes else self.sample * width + self.slot
        out = x.new_zeros(self.batch_size * width, *x.shape[1:])
        return out.index_copy(0, index, x).reshape(self.batch_size, width, *x.shape[1:])

    def at_roots(self, x: torch.Tensor, rows: torch.Tensor) -> torch.Tensor:
        """Per-sample root values from values of some packed rows.

        Args:
            x: ``[K, ...]`` values of the packed ``rows`` (ascending, e.g. a plan's
                ``output_rows``).
            rows: ``[K]`` packed rows.

        Returns:
            ``[B, ...]``: each sample's root (slot 0) value, zero for a sample without one.
        """
        is_root = self.slot.index_select(0, rows) == 0
        if rows.numel() != self.batch_size or not bool(is_root.all()):
            x, rows = x[is_root], rows[is_root]
        if rows.numel() == self.batch_size:  # one root per sample, in sample order
            return x
        samples = self.sample.index_select(0, rows)
        return x.new_zeros(self.batch_size, *x.shape[1:]).index_copy(0, samples, x)

    @torch.no_grad()
    def plan(self, num_layers: int, read: Literal["all", "root"] = "all") -> GraphPlan:
        """Index plans of ``num_layers`` layers reading every node or only the roots.

        Args:
            num_layers: ``L``.
            read: ``"all"``: every layer updates every node; ``"root"``: layer ``l``
                updates only the nodes within ``L - l`` edges of their root (slot 0).

        Returns:
            The ``GraphPlan`` (built once per graph and ``(num_layers, read)``, then reused).
        """
        key = (num_layers, read)
        plan = self._plans.get(key)
        if plan is None:
            plan = self._plans[key] = self._build_plan(num_layers, read)
        return plan

    def _build_plan(self, num_layers: int, read: str) -> GraphPlan:
        src = torch.cat([self.parent_rows, self.child_rows])  # every edge, both directions
        dst = torch.cat([self.child_rows, self.parent_rows])
        if read == "all":
            everyone = torch.arange(self.num_real, device=self.flat_index.device)
            level = GraphLevel(None, src, dst, dst, self.num_real)
            return GraphPlan(everyone, (level,) * num_layers, everyone)
        if read != "root":
            raise ValueError(f"PackedGraph.plan: read expected 'all' or 'root', got {read!r}")
        within = [self.slot == 0]  # within[k]: at most k edges below the root
        has_parent = self.parent >= 0
        safe_parent = self.parent.clamp(min=0)
        for _ in range(num_layers):
            within.append(within[-1] | (has_parent & within[-1].index_select(0, safe_parent)))
        rows = [w.nonzero().squeeze(-1) for w in within]
        local = []
        for r in rows:
            loc = torch.full((self.num_real,), -1, dtype=torch.long, device=r.device)
            loc[r] = torch.arange(r.numel(), device=r.device)
            local.append(loc)
        levels = []
        for layer in range(num_layers):
            k_in, k_out = num_layers - layer, num_layers - layer - 1
            used = within[k_out].index_select(0, dst)
            s, d = src[used], dst[used]
            levels.append(
                GraphLevel(
                    local[k_in].index_select(0, rows[k_out]),
                    local[k_in].index_select(0, s),
                    local[k_out].index_select(0, d),
                    local[k_in].index_select(0, d),
                    rows[k_out].numel(),
                )
            )
        return GraphPlan(rows[num_layers], tuple(levels), rows[0])


def sum_messages(messages: torch.Tensor, level: GraphLevel) -> torch.Tensor:
    """Sums edge messages into their receivers (Eq. 44 / the GraphConv neighbour sum).

    Args:
        messages: ``[E, ...]`` one message per edge of ``level``.
        level: the layer's plan.

    Returns:
        ``[R_out, ...]``: row ``i`` holds the sum of the messages received by ``i``.
    """
    out = messages.new_zeros(level.num_out, *messages.shape[1:])
    return out.index_add(0, level.receivers, messages)
