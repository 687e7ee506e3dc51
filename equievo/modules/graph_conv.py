"""Invariant topological GNN (GraphConv, Table 2 sizes) and the JSMLP head.

``forward`` runs on the padded grid (the reference); ``forward_packed`` runs the same
layers on packed real nodes with a ``GraphPlan`` (``equievo.modules.packed``), so a
network read at the root only (the critic) can be root-pruned.
"""

from __future__ import annotations

import torch
from torch import nn

from equievo.modules.activations import Tanh
from equievo.modules.graph import neighbour_sum
from equievo.modules.packed import GraphLevel, GraphPlan, sum_messages


class GraphConvLayer(nn.Module):
    """``h_i' = act(W1 h_i + W2 sum_{j in N(i)} h_j)``, zero on padding.

    Args:
        in_features: input width.
        out_features: output width.
        activation: activation class (fresh instance).
    """

    def __init__(self, in_features: int, out_features: int, activation: type[nn.Module] = Tanh) -> None:
        super().__init__()
        self.self_weight = nn.Linear(in_features, out_features)
        self.neighbour_weight = nn.Linear(in_features, out_features, bias=False)
        self.act = activation()

    def forward(self, h: torch.Tensor, parent: torch.Tensor, node_mask: torch.Tensor) -> torch.Tensor:
        """Applies the layer.

        Args:
            h: ``[B, N, F]`` node features.
            parent: ``[B, N]`` parent rows.
            node_mask: ``[B, N]`` real nodes.

        Returns:
            ``[B, N, out_features]``.
        """
        h = h * node_mask[..., None].to(h.dtype)
        out = self.act(self.self_weight(h) + self.neighbour_weight(neighbour_sum(h, parent, node_mask)))
        return out * node_mask[..., None].to(out.dtype)

    def forward_packed(self, h: torch.Tensor, level: GraphLevel) -> torch.Tensor:
        """Applies the layer on packed nodes, to the rows ``level`` keeps.

        Args:
            h: ``[R, F]`` packed node features.
            level: the layer's plan.

        Returns:
            ``[R_out, out_features]``.
        """
        neighbours = sum_messages(h.index_select(0, level.senders), level)
        return self.act(self.self_weight(level.kept(h)) + self.neighbour_weight(neighbours))


class GraphConvNet(nn.Module):
    """A stack of ``GraphConvLayer`` (Table 2: (64, 64, 64)).

    Args:
        in_features: input width.
        hidden: output width of each layer.
        activation: activation class.
    """

    def __init__(
        self, in_features: int, hidden: tuple[int, ...] = (64, 64, 64), activation: type[nn.Module] = Tanh
    ) -> None:
        super().__init__()
        widths = (in_features, *hidden)
        self.layers = nn.ModuleList(
            GraphConvLayer(a, b, activation) for a, b in zip(widths[:-1], widths[1:], strict=True)
        )
        self.out_features = widths[-1]

    def forward(self, h: torch.Tensor, parent: torch.Tensor, node_mask: torch.Tensor) -> torch.Tensor:
        """Runs all layers.

        Args:
            h: ``[B, N, F]``. parent: ``[B, N]``. node_mask: ``[B, N]``.

        Returns:
            ``[B, N, hidden[-1]]``, zero on padding.
        """
        for layer in self.layers:
            h = layer(h, parent, node_mask)
        return h

    def forward_packed(self, h: torch.Tensor, plan: GraphPlan) -> torch.Tensor:
        """Runs all layers on packed nodes.

        Args:
            h: ``[R_0, F]`` features of ``plan.input_rows``.
            plan: one level per layer (``PackedGraph.plan``).

        Returns:
            ``[R_L, hidden[-1]]`` for ``plan.output_rows``.
        """
        if len(plan.levels) != len(self.layers):
            raise ValueError(f"GraphConvNet: plan has {len(plan.levels)} levels, expected {len(self.layers)}")
        for layer, level in zip(self.layers, plan.levels, strict=True):
            h = layer.forward_packed(h, level)
        return h


class JSMLP(nn.Module):
    """Joint-specific MLP head (Transform2Act's JSMLP): one weight set per node slot.

    Row ``n`` of the padded graph (the node's index in topological order) selects
    its own weights, so limbs in different positions of the tree get different
    output maps, applied to all rows at once with one ``einsum`` per layer. (Choice:
    weights are indexed by the node slot, not by a joint name, because a morphology
    that evolves has no stable joint names; slot order is the topological order.)

    Args:
        num_nodes: ``N``, padded node count.
        in_features: input width.
        hidden: hidden widths.
        out_features: output width.
        activation: activation class.
    """

    def __init__(
        self,
        num_nodes: int,
        in_features: int,
        hidden: tuple[int, ...],
        out_features: int,
        activation: type[nn.Module] = Tanh,
    ) -> None:
        super().__init__()
        widths = (in_features, *hidden, out_features)
        self.weights = nn.ParameterList(
            nn.Parameter(torch.randn(num_nodes, a, b) / a**0.5) for a, b in zip(widths[:-1], widths[1:], strict=True)
        )
        self.biases = nn.ParameterList(nn.Parameter(torch.zeros(num_nodes, b)) for b in widths[1:])
        self.acts = nn.ModuleList(activation() for _ in hidden)

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        """Applies each node slot's MLP.

        Args:
            h: ``[B, N, in_features]``.

        Returns:
            ``[B, N, out_features]``.
        """
        for k, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            h = torch.einsum("bni,nio->bno", h, w) + b
            if k < len(self.acts):
                h = self.acts[k](h)
        return h
