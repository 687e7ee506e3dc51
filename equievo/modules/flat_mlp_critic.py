"""The value of the paper's code's fixed-body baselines: an MLP on the flattened state
(``equievo.modules.flat_mlp``'s docstring; ``custom/models/dev_critic.py``, ``mlp: [64, 64, 64]``)."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from equievo import keys
from equievo.modules.flat_mlp import VALUE_HIDDEN, flat_features, tanh_mlp
from equievo.modules.inputs import NUM_STAGES, read_graph
from equievo.modules.normalizer import GraphObsNormalizer


class FlatMLPCritic(TensorDictModuleBase):
    """``V = MLP(flattened state)`` (module docstring); writes ``keys.STATE_VALUE`` ``[..., 1]``.

    Args:
        num_scalars: ``S``.
        num_vectors: ``C``.
        max_nodes: ``N``.
        hidden: MLP widths (the code: (64, 64, 64)).
        normalizer: optional ``GraphObsNormalizer``.
    """

    def __init__(
        self,
        num_scalars: int,
        num_vectors: int,
        max_nodes: int,
        hidden: tuple[int, ...] = VALUE_HIDDEN,
        normalizer: GraphObsNormalizer | None = None,
    ) -> None:
        super().__init__()
        self.in_keys = list(keys.CRITIC_INPUTS)
        self.out_keys = [keys.STATE_VALUE]
        self.max_nodes = max_nodes
        self.normalizer = normalizer
        self.mlp = tanh_mlp(max_nodes * (num_scalars + 3 * num_vectors + NUM_STAGES), tuple(hidden), 1)

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        """Writes ``keys.STATE_VALUE``."""
        flat = td.reshape(-1) if td.batch_dims != 1 else td
        x, node_mask = flat_features(flat, self.normalizer)
        if node_mask.shape[1] != self.max_nodes:
            raise ValueError(
                f"{keys.NODE_MASK}: expected {self.max_nodes} node rows (max_nodes), got {node_mask.shape[1]}"
            )
        td.set(keys.STATE_VALUE, self.mlp(x).reshape(*td.batch_size, 1))
        return td

    @torch.no_grad()
    def update_normalizer(self, td: TensorDictBase) -> None:
        """Feeds a batch of observations to the normaliser (no-op without one)."""
        if self.normalizer is not None:
            raw = read_graph(td)
            self.normalizer.update(raw.scalars, raw.vectors, raw.positions, raw.goal, raw.node_mask)


__all__ = ["FlatMLPCritic"]
