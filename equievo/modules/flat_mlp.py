"""MLP policy and value on the flattened state: the paper's code's fixed-body baselines.

The paper's code trains its fixed-morphology baselines (``turn-to-goal-ant-v0``: the
``plain`` method here) with ``DevPolicy`` / ``DevValue`` and ``egnn: False``, i.e. no
graph network: the control mean is an MLP (tanh, ``control_mlp: [64, 128, 64]``) of the
flattened observation of all bodies, with a linear output scaled by 0.1 at
initialisation, and the value an MLP (tanh, ``mlp: [64, 64, 64]``) with a linear output
scaled by 0.1 (``custom/models/dev_actor.py``, ``dev_critic.py``; widths from its yaml).
:class:`FlatMLPActor` and :class:`~equievo.modules.flat_mlp_critic.FlatMLPCritic` are those networks on equievo's
observation: the per-node features the plain GNN reads (``inputs.node_features`` with
the identity frame: scalars, world-frame vectors, the stage one-hot; zero on padding)
of all ``N`` node rows, concatenated. The actor keeps :class:`CoEvolutionActor`'s
interface (keys, composite distribution, ``StageActions``, state-dict layout), so the
loss, the collector and the checkpoints treat it as any actor; its structure and
attribute heads are neutral (a fixed body has no design stage).
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import (
    InteractionType,
    ProbabilisticTensorDictModule,
    ProbabilisticTensorDictSequential,
    TensorDictModuleBase,
)
from torch import nn

from equievo import keys
from equievo.modules import heads
from equievo.modules.activations import Tanh
from equievo.modules.actor import (
    DISTRIBUTION_KEYS,
    HINGES,
    NUM_STRUCTURE_CHOICES,
    CoEvolutionActor,
    StageActions,
    _network_state_dict_keys,
    _sequence_state_dict_keys,
)
from equievo.modules.frames import IdentityFrame
from equievo.modules.inputs import NUM_STAGES, node_features, read_graph
from equievo.modules.normalizer import GraphObsNormalizer

#: The code's control MLP widths (``dev_policy_specs.control_mlp``).
POLICY_HIDDEN = (64, 128, 64)
#: The code's value MLP widths (``dev_value_specs.mlp``).
VALUE_HIDDEN = (64, 64, 64)
#: Scale of the output layer's initial weights (the code: ``weight.data.mul_(0.1)``, bias 0).
OUTPUT_INIT_SCALE = 0.1


def tanh_mlp(in_features: int, hidden: tuple[int, ...], out_features: int) -> nn.Sequential:
    """``Linear -> tanh`` per hidden width, then a linear output scaled by ``OUTPUT_INIT_SCALE``, bias 0."""
    layers: list[nn.Module] = []
    width = in_features
    for h in hidden:
        layers += [nn.Linear(width, h), Tanh()]
        width = h
    out = nn.Linear(width, out_features)
    with torch.no_grad():
        out.weight.mul_(OUTPUT_INIT_SCALE)
        out.bias.zero_()
    return nn.Sequential(*layers, out)


def flat_features(td: TensorDictBase, normalizer: GraphObsNormalizer | None) -> tuple[torch.Tensor, torch.Tensor]:
    """The flattened state ``[B, N (S + 3 C + 3)]`` and the node mask ``[B, N]`` (batch flattened)."""
    inputs = read_graph(td, normalizer, trim=False)
    b = inputs.node_mask.shape[0]
    eye = torch.eye(3, dtype=inputs.scalars.dtype, device=inputs.scalars.device).expand(b, 3, 3)
    return node_features(inputs, eye).flatten(1), inputs.node_mask


class FlatMLPHeads(TensorDictModuleBase):
    """Distribution parameters from an MLP of the flattened state (module docstring).

    Args:
        num_scalars: ``S``.
        num_vectors: ``C``.
        max_nodes: ``N``.
        hidden: MLP widths (the code: (64, 128, 64)).
        init_log_std: initial state-independent log standard deviation of the control
            Gaussian (one per hinge slot, as ``StageHeads``).
        normalizer: optional ``GraphObsNormalizer`` (``update_normalizer`` feeds it).
        attribute_dim: ``A`` of the env's attribute action (an Ants Sumo arena whose
            other side evolves); the attribute head is neutral (mean 0, scale 1) and a
            fixed-body side's attribute action is replaced by zeros anyway
            (``SelfPlayPolicy``).
    """

    def __init__(
        self,
        num_scalars: int,
        num_vectors: int,
        max_nodes: int,
        hidden: tuple[int, ...] = POLICY_HIDDEN,
        init_log_std: float = 0.0,
        normalizer: GraphObsNormalizer | None = None,
        attribute_dim: int = 0,
    ) -> None:
        super().__init__()
        self.in_keys = list(keys.ACTOR_INPUTS)
        self.out_keys = [
            keys.LOC,
            keys.SCALE,
            keys.STRUCTURE_LOGITS,
            keys.ATTRIBUTE_LOC,
            keys.ATTRIBUTE_SCALE,
            keys.LRF,
        ]
        self.max_nodes = max_nodes
        self.attribute_dim = int(attribute_dim)
        self.normalizer = normalizer
        self.frame = IdentityFrame()  # the world frame (no parameters): what ``actor.frame`` reads
        self.mlp = tanh_mlp(max_nodes * (num_scalars + 3 * num_vectors + NUM_STAGES), tuple(hidden), max_nodes * HINGES)
        self.control_log_std = nn.Parameter(torch.full((HINGES,), float(init_log_std)))
        if self.attribute_dim > 0:  # the neutral attribute head's scale (StageHeads' layout; no network)
            self.attribute_log_std = nn.Parameter(torch.zeros(self.attribute_dim))

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        """Writes ``out_keys``, shaped like ``td``'s batch."""
        flat = td.reshape(-1) if td.batch_dims != 1 else td
        x, node_mask = flat_features(flat, self.normalizer)
        b, n = node_mask.shape
        if n != self.max_nodes:
            raise ValueError(f"{keys.NODE_MASK}: expected {self.max_nodes} node rows (max_nodes), got {n}")
        loc = self.mlp(x).reshape(b, n, HINGES) * node_mask[..., None].to(x.dtype)
        valid = flat.get(keys.STRUCTURE_MASK, None)
        valid = torch.ones(b, n, NUM_STRUCTURE_CHOICES, dtype=torch.bool, device=x.device) if valid is None else valid
        logits = heads.masked_logits(x.new_zeros(b, n, NUM_STRUCTURE_CHOICES), valid & node_mask[..., None])
        out = {
            keys.LOC: loc,
            keys.SCALE: self.control_log_std.exp().expand_as(loc),
            keys.STRUCTURE_LOGITS: logits,
            keys.ATTRIBUTE_LOC: x.new_zeros(b, n, self.attribute_dim),
            keys.ATTRIBUTE_SCALE: (
                self.attribute_log_std.exp().expand(b, n, -1) if self.attribute_dim else x.new_ones(b, n, 0)
            ),
            keys.LRF: torch.eye(3, dtype=x.dtype, device=x.device).expand(b, 3, 3),
        }
        for key, value in out.items():
            td.set(key, value.reshape(*td.batch_size, *value.shape[1:]))
        return td

    @torch.no_grad()
    def update_normalizer(self, td: TensorDictBase) -> None:
        """Feeds a batch of observations to the normaliser (no-op without one)."""
        if self.normalizer is not None:
            raw = read_graph(td)
            self.normalizer.update(raw.scalars, raw.vectors, raw.positions, raw.goal, raw.node_mask)


class FlatMLPActor(CoEvolutionActor):
    """:class:`CoEvolutionActor` with :class:`FlatMLPHeads` as its networks.

    Args:
        num_scalars: ``S``.
        num_vectors: ``C``.
        max_nodes: ``N``.
        clamp_actions: clamp ``ACTION`` to [-1, 1].
        **head_kwargs: :class:`FlatMLPHeads` arguments (``hidden``, ``init_log_std``,
            ``normalizer``, ``attribute_dim``).
    """

    def __init__(self, num_scalars: int, num_vectors: int, max_nodes: int, clamp_actions: bool = True, **head_kwargs):
        networks = FlatMLPHeads(num_scalars, num_vectors, max_nodes, **head_kwargs)
        distribution = ProbabilisticTensorDictModule(
            in_keys=dict(DISTRIBUTION_KEYS),
            out_keys=list(heads.STAGE_SAMPLE_KEYS),
            distribution_class=heads.stage_distribution,
            return_log_prob=True,
            default_interaction_type=InteractionType.RANDOM,
        )
        ProbabilisticTensorDictSequential.__init__(self, networks, distribution, StageActions(clamp_actions))
        self.register_state_dict_post_hook(_network_state_dict_keys)
        self._register_load_state_dict_pre_hook(_sequence_state_dict_keys)


__all__ = ["FlatMLPActor", "FlatMLPHeads", "POLICY_HIDDEN", "VALUE_HIDDEN", "flat_features", "tanh_mlp"]
