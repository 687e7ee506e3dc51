"""The co-evolution critic (paper Eq. 14): own frame, GraphConv GNN, MLP at the root.

Reads the same observation keys as ``CoEvolutionActor`` (see its module docstring)
and writes ``keys.STATE_VALUE`` ``[B, 1]``. Its frame network is separate from the
actor's (no weight sharing, §4.2); the stage enters as a one-hot node feature.

The networks run on the packed real nodes (``equievo.modules.packed``) and, since the
value is read at the root only, the GraphConv layers are root-pruned like the LRF's;
``packed=False`` is the padded reference (same value, tested in float64).
"""

from __future__ import annotations

from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import nn

from equievo import keys
from equievo.modules.activations import Tanh
from equievo.modules.graph_conv import GraphConvNet
from equievo.modules.inputs import NUM_STAGES, node_features, packed_node_features, read_graph
from equievo.modules.normalizer import GraphObsNormalizer
from equievo.modules.packed import PackedGraph
from equievo.modules.pseudo import PseudoChannels
from equievo.modules.subequivariant import make_mlp


class CoEvolutionCritic(TensorDictModuleBase):
    """``V = MLP(GraphConv(LRF(G))[root])``.

    Args:
        num_scalars: ``S``.
        num_vectors: ``C``.
        frame: frame module (as for the actor, but its own instance).
        gnn_hidden: GraphConv widths (Table 2: (64, 64, 64)).
        mlp_hidden: MLP widths (Table 2: (512, 256)).
        normalizer: optional ``GraphObsNormalizer``.
        trim_padding: run on the node rows up to the batch's last real node only
            (same value, less work; see ``equievo.modules.inputs.trim_padding``).
        packed: run on the packed real nodes (the fast path) instead of the padded grid.
        prune: with ``packed``, compute only what reaches the root.
        pseudo: pseudo channels of the observation (docs/design.md "Reflections"),
            corrected by the frame's handedness; ``None``: the paper's treatment.
    """

    def __init__(
        self,
        num_scalars: int,
        num_vectors: int,
        frame: nn.Module,
        gnn_hidden: tuple[int, ...] = (64, 64, 64),
        mlp_hidden: tuple[int, ...] = (512, 256),
        normalizer: GraphObsNormalizer | None = None,
        trim_padding: bool = True,
        packed: bool = True,
        prune: bool = True,
        pseudo: PseudoChannels | None = None,
    ) -> None:
        super().__init__()
        self.pseudo = pseudo
        self.in_keys = list(keys.CRITIC_INPUTS)
        self.out_keys = [keys.STATE_VALUE]
        self.frame = frame
        self.normalizer = normalizer
        self.trim_padding = trim_padding
        self.packed = packed
        self.prune = prune
        self.gnn = GraphConvNet(num_scalars + 3 * num_vectors + NUM_STAGES, gnn_hidden)
        self.mlp = make_mlp(self.gnn.out_features, mlp_hidden, 1, Tanh)

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        """Writes ``keys.STATE_VALUE``.

        Args:
            td: observation TensorDict, any batch shape.

        Returns:
            ``td`` with ``STATE_VALUE`` shaped ``[*batch, 1]``.
        """
        inputs = read_graph(td, self.normalizer, trim=self.trim_padding)
        graph = PackedGraph.from_padded(inputs.parent, inputs.node_mask) if self.packed else None
        frame = self.frame(
            inputs.vectors,
            inputs.scalars,
            inputs.positions,
            inputs.gravity,
            inputs.parent,
            inputs.node_mask,
            inputs.goal,
            graph=graph,
        )
        if graph is None:
            root = self.gnn(node_features(inputs, frame, self.pseudo), inputs.parent, inputs.node_mask)[:, 0]
        else:
            plan = graph.plan(len(self.gnn.layers), "root" if self.prune else "all")
            h = self.gnn.forward_packed(packed_node_features(inputs, frame, graph, plan.input_rows, self.pseudo), plan)
            root = graph.at_roots(h, plan.output_rows)
        value = self.mlp(root)
        td.set(keys.STATE_VALUE, value.reshape(*td.batch_size, 1))
        return td

    def update_normalizer(self, td: TensorDictBase) -> None:
        """Feeds a batch of observations to the normaliser (no-op without one).

        Args:
            td: observation TensorDict, any batch shape.
        """
        if self.normalizer is not None:
            raw = read_graph(td)
            self.normalizer.update(raw.scalars, raw.vectors, raw.positions, raw.goal, raw.node_mask)
