"""The co-evolution actor: a TorchRL probabilistic policy with one head per stage.

``CoEvolutionActor`` is a tensordict ``ProbabilisticTensorDictSequential`` of three
modules (paper Eqs. 3, 13; Algorithm 1; docs/design.md §5):

1. :class:`StageHeads` (the networks) reads the graph observation and writes the
   distribution parameters ``keys.LOC``, ``keys.SCALE``, ``keys.STRUCTURE_LOGITS``,
   ``keys.ATTRIBUTE_LOC``, ``keys.ATTRIBUTE_SCALE`` and the frame ``keys.LRF``;
2. a ``ProbabilisticTensorDictModule`` over :func:`equievo.modules.heads.stage_distribution`,
   a ``CompositeDistribution`` of a ``MaskedNodeCategorical`` (structure) and two
   ``MaskedNormal`` (attribute, control) heads, samples ``keys.STRUCTURE_ACTION``,
   ``keys.ATTRIBUTE_SAMPLE``, ``keys.ACTION_SAMPLE`` and writes their log-probabilities
   (``keys.STRUCTURE_LOG_PROB``, ``keys.ATTRIBUTE_LOG_PROB``, ``keys.CONTROL_LOG_PROB``);
3. :class:`StageActions` clamps the samples into ``keys.ACTION`` and
   ``keys.ATTRIBUTE_ACTION`` (the env's ``[-1, 1]``) and writes ``keys.LOG_PROB`` ``[B]``,
   the sum of the heads' log-probabilities.

Each head's mask includes "the sample is in my stage", so per sample only the active
stage's head decides the action (the others sample zeros) and the log-probability;
padding nodes, absent hinges and attribute entries outside ``keys.ATTRIBUTE_MASK``
contribute exactly zero. ``actor.get_dist(td)`` returns the composite distribution of
stored transitions, so TorchRL's losses (``CoEvolutionPPOLoss``, ``ClipPPOLoss``) work
with it as with any probabilistic policy.

Reads ``keys.NODE_SCALARS`` ``[B, N, S]``, ``keys.NODE_VECTORS`` ``[B, N, 3, C]``,
``keys.NODE_POSITIONS`` ``[B, N, 3]``, ``keys.GRAVITY`` ``[B, 3]``, ``keys.GOAL`` ``[B, 3]``,
``keys.NODE_MASK``, ``keys.PARENT`` ``[B, N]``, ``keys.ACTUATOR_MASK`` ``[B, N, 3]``,
``keys.STAGE`` ``[B]`` (missing means CONTROL), ``keys.STRUCTURE_MASK`` ``[B, N, 3]``
(missing: every choice valid) and ``keys.ATTRIBUTE_MASK`` ``[B, N, A]`` (missing: every
entry of the real nodes). Any batch shape works.

Sampling follows tensordict's interaction type (torchrl's ``set_exploration_type``):
``RANDOM`` (also the default outside any context) samples; ``DETERMINISTIC``, ``MODE``
and ``MEAN`` take the means and the most likely structure choices.
"""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType

import torch
from tensordict import TensorDictBase
from tensordict.nn import (
    InteractionType,
    ProbabilisticTensorDictModule,
    ProbabilisticTensorDictSequential,
    TensorDictModuleBase,
    composite_lp_aggregate,
)
from tensordict.utils import NestedKey
from torch import distributions as D
from torch import nn
from torchrl.envs.utils import exploration_type

from equievo import keys
from equievo.episode import Stage
from equievo.modules import heads
from equievo.modules.graph_cache import GraphCache
from equievo.modules.graph_conv import JSMLP, GraphConvNet
from equievo.modules.inputs import (
    NUM_STAGES,
    GraphInputs,
    PseudoChannels,
    node_features,
    packed_design_features,
    packed_node_features,
    pad_nodes,
    read_graph,
    select_samples,
    trim_padding,
)
from equievo.modules.normalizer import GraphObsNormalizer
from equievo.modules.packed import PackedGraph

NUM_STRUCTURE_CHOICES = 3  # no-op, add child, remove
HINGES = 3
#: Where :func:`heads.stage_distribution` reads each argument.
DISTRIBUTION_KEYS: Mapping[str, NestedKey] = MappingProxyType(
    {
        "loc": keys.LOC,
        "scale": keys.SCALE,
        "actuator_mask": keys.ACTUATOR_MASK,
        "logits": keys.STRUCTURE_LOGITS,
        "structure_mask": keys.STRUCTURE_MASK,
        "attribute_loc": keys.ATTRIBUTE_LOC,
        "attribute_scale": keys.ATTRIBUTE_SCALE,
        "attribute_mask": keys.ATTRIBUTE_MASK,
        "node_mask": keys.NODE_MASK,
        "stage": keys.STAGE,
    }
)
#: The heads' log-probability keys, in the order of ``heads.STAGE_SAMPLE_KEYS``.
HEAD_LOG_PROB_KEYS = (keys.STRUCTURE_LOG_PROB, keys.ATTRIBUTE_LOG_PROB, keys.CONTROL_LOG_PROB)


class StageHeads(TensorDictModuleBase):
    """The networks of the stage-switched policy: distribution parameters per stage.

    Design heads are topological GNNs on the invariant node scalars and the stage
    (Transform2Act's design policies); the control head is a GraphConv GNN on the
    node scalars and the node vectors projected into ``frame`` (Eq. 12), with a
    Gaussian per actuated hinge. Each head (and the frame) runs only on the samples
    of its own stage; the other samples get neutral parameters: ``LOC`` and
    ``ATTRIBUTE_LOC`` zero, ``STRUCTURE_LOGITS`` uniform over the valid choices,
    ``LRF`` the identity (scales are state-independent, so always the learned ones).

    Args:
        num_scalars: ``S``.
        num_vectors: ``C``.
        attribute_dim: ``A``, attribute action width (0: no attribute head).
        max_nodes: ``N`` (needed by the JSMLP head).
        frame: frame module (``LocalReferenceFrame``, ``GoalFrame``, ``HeadingFrame``,
            ``IdentityFrame``).
        control_hidden: control GNN widths (Table 2: (64, 64, 64)).
        structure_hidden: structure GNN widths (Table 2: (64, 64, 64)).
        attribute_hidden: attribute GNN widths (Table 2: (64, 64, 64)).
        jsmlp: use a JSMLP output head for control instead of a shared linear map.
        jsmlp_hidden: hidden widths of the JSMLP.
        init_log_std: initial state-independent log standard deviation of the control
            Gaussian (and of the attribute Gaussian unless ``attribute_init_log_std``).
        attribute_init_log_std: initial log standard deviation of the attribute
            Gaussian; ``None`` uses ``init_log_std`` (both reference codebases: -2.3).
        normalizer: optional ``GraphObsNormalizer`` (``update_normalizer`` feeds it).
        trim_padding: run the networks on the node rows up to the batch's last real
            node only (``equievo.modules.inputs.trim_padding``) and pad back; same
            outputs, less work when the batch's morphologies are smaller than ``N``.
        packed: run the frame and the GNNs on the packed real nodes
            (``equievo.modules.packed``, the fast path); ``False`` runs the padded
            reference. Both give the same outputs (tested in float64); every head's
            per-node output is zero on padding rows either way.
        pseudo: pseudo channels of the observation, whose control features are
            multiplied by the frame's handedness (docs/design.md "Reflections");
            ``None``: the paper's treatment. Hinge controls are true scalars under
            the mirror construction used, so the action needs no sign.
        graph_cache: packed graphs (and their plans) kept for calls without an autograd
            graph (the collector's), keyed on the exact content of ``keys.PARENT`` and
            ``keys.NODE_MASK`` (``equievo.modules.graph_cache``): during the control steps
            of a body they are the same at every step. Entries kept (each head that runs
            on a batch with mixed stages has its own sub-batch, so one per head and one
            spare); ``0`` builds them at every call.
    """

    def __init__(
        self,
        num_scalars: int,
        num_vectors: int,
        attribute_dim: int,
        max_nodes: int,
        frame: nn.Module,
        control_hidden: tuple[int, ...] = (64, 64, 64),
        structure_hidden: tuple[int, ...] = (64, 64, 64),
        attribute_hidden: tuple[int, ...] = (64, 64, 64),
        jsmlp: bool = False,
        jsmlp_hidden: tuple[int, ...] = (64,),
        init_log_std: float = -1.0,
        attribute_init_log_std: float | None = None,
        normalizer: GraphObsNormalizer | None = None,
        trim_padding: bool = True,
        packed: bool = True,
        pseudo: PseudoChannels | None = None,
        graph_cache: int = 4,
    ) -> None:
        super().__init__()
        self.pseudo = pseudo
        self.graph_cache = GraphCache(graph_cache)
        self.in_keys = list(keys.ACTOR_INPUTS)
        self.out_keys = [
            keys.LOC,
            keys.SCALE,
            keys.STRUCTURE_LOGITS,
            keys.ATTRIBUTE_LOC,
            keys.ATTRIBUTE_SCALE,
            keys.LRF,
        ]
        self.attribute_dim = attribute_dim
        self.trim_padding = trim_padding
        self.packed = packed
        self.frame = frame
        self.normalizer = normalizer
        design_in = num_scalars + NUM_STAGES
        self.control_gnn = GraphConvNet(num_scalars + 3 * num_vectors + NUM_STAGES, control_hidden)
        width = self.control_gnn.out_features
        self.control_out = JSMLP(max_nodes, width, jsmlp_hidden, HINGES) if jsmlp else nn.Linear(width, HINGES)
        self.control_log_std = nn.Parameter(torch.full((HINGES,), float(init_log_std)))
        self.structure_gnn = GraphConvNet(design_in, structure_hidden)
        self.structure_out = nn.Linear(self.structure_gnn.out_features, NUM_STRUCTURE_CHOICES)
        if attribute_dim > 0:
            self.attribute_gnn = GraphConvNet(design_in, attribute_hidden)
            self.attribute_out = nn.Linear(self.attribute_gnn.out_features, attribute_dim)
            attr_std = init_log_std if attribute_init_log_std is None else attribute_init_log_std
            self.attribute_log_std = nn.Parameter(torch.full((attribute_dim,), float(attr_std)))

    # --- parameters -----------------------------------------------------------------
    def distribution_params(self, td: TensorDictBase) -> dict[str, torch.Tensor]:
        """Computes every head's distribution parameters (batch flattened to ``[B]``).

        Args:
            td: observation TensorDict (see the module docstring).

        Returns:
            Dict from out key to value: ``keys.LOC``, ``keys.SCALE``,
            ``keys.STRUCTURE_LOGITS`` (invalid choices at ``heads.INVALID_LOGIT``),
            ``keys.ATTRIBUTE_LOC``, ``keys.ATTRIBUTE_SCALE`` (``[B, N, ...]``, padded
            back to ``N`` rows) and ``keys.LRF`` (``[B, 3, 3]``).
        """
        inputs = read_graph(td, self.normalizer, trim=self.trim_padding)
        flat = td.reshape(-1) if td.batch_dims != 1 else td
        node_mask = flat.get(keys.NODE_MASK)
        b, num_nodes = node_mask.shape
        dtype = inputs.scalars.dtype
        eye = torch.eye(3, dtype=dtype, device=node_mask.device).expand(b, 3, 3)
        zeros = inputs.scalars.new_zeros(b, num_nodes, HINGES)
        loc, frame = self._on_stage(inputs, Stage.CONTROL, self._control_head, (zeros, eye), num_nodes)
        scale = self.control_log_std.exp().expand_as(loc)
        (logits,) = self._on_stage(inputs, Stage.STRUCTURE, self._structure_head, (zeros,), num_nodes)
        valid = flat.get(keys.STRUCTURE_MASK, None)
        if valid is None:
            valid = torch.ones_like(logits, dtype=torch.bool)
        logits = heads.masked_logits(logits, valid & node_mask[..., None])
        if self.attribute_dim > 0:
            neutral = inputs.scalars.new_zeros(b, num_nodes, self.attribute_dim)
            (attr_loc,) = self._on_stage(inputs, Stage.ATTRIBUTE, self._attribute_head, (neutral,), num_nodes)
            attr_scale = self.attribute_log_std.exp().expand_as(attr_loc)
        else:
            attr_loc = loc.new_zeros(b, num_nodes, 0)
            attr_scale = loc.new_ones(b, num_nodes, 0)
        return {
            keys.LOC: loc,
            keys.SCALE: scale,
            keys.STRUCTURE_LOGITS: logits,
            keys.ATTRIBUTE_LOC: attr_loc,
            keys.ATTRIBUTE_SCALE: attr_scale,
            keys.LRF: frame,
        }

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        """Writes the distribution parameters and the frame, shaped like ``td``'s batch.

        Args:
            td: observation TensorDict (module docstring), any batch shape.

        Returns:
            ``td`` with ``out_keys`` written.
        """
        for key, value in self.distribution_params(td).items():
            td.set(key, value.reshape(*td.batch_size, *value.shape[1:]))
        return td

    def _on_stage(self, inputs: GraphInputs, stage: Stage, head, neutral: tuple, num_nodes: int) -> tuple:
        """Runs ``head`` on the samples of ``stage`` only and scatters into ``neutral``.

        Args:
            inputs: the whole batch (node rows possibly trimmed).
            stage: the stage whose samples the head serves.
            head: ``head(sub_inputs, num_nodes) -> tuple`` of ``[K, ...]`` tensors.
            neutral: ``[B, ...]`` values written for the samples of the other stages.
            num_nodes: ``N``, node rows of the outputs.

        Returns:
            Tuple of ``[B, ...]`` tensors (the head's outputs where the stage matches).
        """
        is_stage = inputs.stage == int(stage)
        if bool(is_stage.all()):
            return head(inputs, num_nodes)
        index = is_stage.nonzero().squeeze(-1)
        if index.numel() == 0 and not torch.is_grad_enabled():
            # no sample of this stage and no graph (the collector's call): the head's outputs are the
            # neutral values. With a graph the head runs on the empty batch, so that its parameters
            # get zero gradients (not None) as before.
            return tuple(t.clone(memory_format=torch.contiguous_format) for t in neutral)
        sub = select_samples(inputs, index)
        if self.trim_padding:
            sub = trim_padding(sub)
        outs = head(sub, num_nodes)
        return tuple(full.index_copy(0, index, out) for full, out in zip(neutral, outs, strict=True))

    def _packed_graph(self, inputs: GraphInputs) -> PackedGraph:
        """The batch's packed graph: from the cache when no autograd graph is built."""
        if torch.is_grad_enabled():
            return PackedGraph.from_padded(inputs.parent, inputs.node_mask)
        return self.graph_cache.graph(inputs.parent, inputs.node_mask)

    def _control_head(self, inputs: GraphInputs, num_nodes: int) -> tuple[torch.Tensor, torch.Tensor]:
        graph = self._packed_graph(inputs) if self.packed else None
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
            control = self.control_gnn(node_features(inputs, frame, self.pseudo), inputs.parent, inputs.node_mask)
            return self._node_output(self.control_out, control, inputs.node_mask, num_nodes), frame
        plan = graph.plan(len(self.control_gnn.layers), "all")
        control = self.control_gnn.forward_packed(packed_node_features(inputs, frame, graph, pseudo=self.pseudo), plan)
        if isinstance(self.control_out, JSMLP):  # slot-indexed weights: needs the padded grid
            return self._node_output(self.control_out, graph.unpack(control), inputs.node_mask, num_nodes), frame
        return graph.unpack(self.control_out(control), num_nodes), frame

    def _design_head(self, gnn: GraphConvNet, out: nn.Module, inputs: GraphInputs, num_nodes: int) -> torch.Tensor:
        if not self.packed:
            h = gnn(self._design_input(inputs), inputs.parent, inputs.node_mask)
            return self._node_output(out, h, inputs.node_mask, num_nodes)
        graph = self._packed_graph(inputs)
        h = gnn.forward_packed(packed_design_features(inputs, graph), graph.plan(len(gnn.layers), "all"))
        return graph.unpack(out(h), num_nodes)

    def _structure_head(self, inputs: GraphInputs, num_nodes: int) -> tuple[torch.Tensor]:
        return (self._design_head(self.structure_gnn, self.structure_out, inputs, num_nodes),)

    def _attribute_head(self, inputs: GraphInputs, num_nodes: int) -> tuple[torch.Tensor]:
        return (self._design_head(self.attribute_gnn, self.attribute_out, inputs, num_nodes),)

    @staticmethod
    def _node_output(out: nn.Module, h: torch.Tensor, node_mask: torch.Tensor, num_nodes: int) -> torch.Tensor:
        """``out`` on node features padded to ``num_nodes`` rows, zero on padding rows."""
        mask = pad_nodes(node_mask[..., None].to(h.dtype), num_nodes)
        return out(pad_nodes(h, num_nodes)) * mask

    @staticmethod
    def _design_input(inputs: GraphInputs) -> torch.Tensor:
        n = inputs.scalars.shape[1]
        one_hot = nn.functional.one_hot(inputs.stage.long(), NUM_STAGES).to(inputs.scalars.dtype)
        feats = torch.cat([inputs.scalars, one_hot[:, None].expand(-1, n, -1)], -1)
        return feats * inputs.node_mask[..., None].to(feats.dtype)

    @torch.no_grad()
    def update_normalizer(self, td: TensorDictBase) -> None:
        """Feeds a batch of observations to the normaliser (no-op without one).

        Args:
            td: observation TensorDict, any batch shape.
        """
        if self.normalizer is not None:
            raw = read_graph(td)
            self.normalizer.update(raw.scalars, raw.vectors, raw.positions, raw.goal, raw.node_mask)


class StageActions(TensorDictModuleBase):
    """Clamps the sampled actions into the env's box and sums the heads' log-probabilities.

    Writes ``keys.ACTION`` and ``keys.ATTRIBUTE_ACTION`` (the samples ``keys.ACTION_SAMPLE``
    and ``keys.ATTRIBUTE_SAMPLE`` clamped to [-1, 1], or copied when ``clamp`` is off)
    and ``keys.LOG_PROB``, the sum of ``HEAD_LOG_PROB_KEYS`` (the log-probability of
    the unclamped sample of each sample's own stage). The log-probabilities are left
    out when absent (``return_log_prob`` off).

    Args:
        clamp: clamp to [-1, 1].
    """

    def __init__(self, clamp: bool = True) -> None:
        super().__init__()
        self.clamp = clamp
        self.in_keys = [keys.ACTION_SAMPLE, keys.ATTRIBUTE_SAMPLE, *HEAD_LOG_PROB_KEYS]
        self.out_keys = [keys.ACTION, keys.ATTRIBUTE_ACTION, keys.LOG_PROB]

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        """Writes the clamped actions and the summed log-probability into ``td``."""
        for sample_key, action_key in (
            (keys.ACTION_SAMPLE, keys.ACTION),
            (keys.ATTRIBUTE_SAMPLE, keys.ATTRIBUTE_ACTION),
        ):
            sample = td.get(sample_key)
            td.set(action_key, sample.clamp(-1.0, 1.0) if self.clamp else sample)
        head_lps = [td.get(key, None) for key in HEAD_LOG_PROB_KEYS]
        if all(lp is not None for lp in head_lps):
            td.set(keys.LOG_PROB, sum(head_lps[1:], head_lps[0]))
        return td


class CoEvolutionActor(ProbabilisticTensorDictSequential):
    """Stage-switched probabilistic policy (paper Eqs. 3, 13; Algorithm 1).

    ``StageHeads`` (networks) -> ``ProbabilisticTensorDictModule`` over
    :func:`heads.stage_distribution` -> ``StageActions``; see the module docstring.
    ``get_dist(td)`` builds the composite distribution from the networks' parameters
    (without sampling); ``log_prob(td)`` evaluates stored samples under TorchRL's
    ``composite_lp_aggregate`` convention.

    Args:
        num_scalars: ``S``.
        num_vectors: ``C``.
        attribute_dim: ``A``, attribute action width (0: no attribute head).
        max_nodes: ``N`` (needed by the JSMLP head).
        frame: frame module (``LocalReferenceFrame``, ``GoalFrame``, ``HeadingFrame``,
            ``IdentityFrame``).
        clamp_actions: clamp ``ACTION`` / ``ATTRIBUTE_ACTION`` to [-1, 1].
        direct_sampling: sample the heads directly in calls that build no autograd graph and
            sample at random (the collector's; :meth:`forward`), instead of through tensordict's
            ``ProbabilisticTensorDictModule``: the same distributions, samples (the same
            random draws in the same order), log-probabilities and keys, without the
            composite's tensordict bookkeeping. ``False``: always tensordict's path.
        **head_kwargs: the other :class:`StageHeads` arguments (``control_hidden``,
            ``structure_hidden``, ``attribute_hidden``, ``jsmlp``, ``jsmlp_hidden``,
            ``init_log_std``, ``attribute_init_log_std``, ``normalizer``,
            ``trim_padding``, ``packed``).
    """

    def __init__(
        self,
        num_scalars: int,
        num_vectors: int,
        attribute_dim: int,
        max_nodes: int,
        frame: nn.Module,
        clamp_actions: bool = True,
        direct_sampling: bool = True,
        **head_kwargs,
    ) -> None:
        networks = StageHeads(num_scalars, num_vectors, attribute_dim, max_nodes, frame, **head_kwargs)
        distribution = ProbabilisticTensorDictModule(
            in_keys=dict(DISTRIBUTION_KEYS),
            out_keys=list(heads.STAGE_SAMPLE_KEYS),
            distribution_class=heads.stage_distribution,
            return_log_prob=True,
            default_interaction_type=InteractionType.RANDOM,
        )
        super().__init__(networks, distribution, StageActions(clamp_actions))
        self.direct_sampling = direct_sampling
        # The state dict keeps the single-network layout (``frame.*``, ``normalizer.*``, ...):
        # the other two modules hold no state, and checkpoints load across versions.
        self.register_state_dict_post_hook(_network_state_dict_keys)
        self._register_load_state_dict_pre_hook(_sequence_state_dict_keys)

    @property
    def networks(self) -> StageHeads:
        """The :class:`StageHeads` module (the parameters)."""
        return self.module[0]

    def __getattr__(self, name: str):
        """Attributes of the networks (``actor.frame``, ``actor.normalizer``, ``actor.control_log_std``,
        ``actor.packed`` ...) read through to :class:`StageHeads`."""
        try:
            return super().__getattr__(name)
        except AttributeError:
            if name.startswith("_") or name in ("module", "networks"):
                raise
            return getattr(self.networks, name)

    def forward(self, *args, **kwargs) -> TensorDictBase:
        """Networks, sampling and actions (tensordict's ``ProbabilisticTensorDictSequential.forward``).

        A call on one tensordict that builds no autograd graph and samples at random
        (the interaction type, torchrl's ``exploration_type()``, unset or ``RANDOM``, per-head log-probabilities: the
        collector's call) samples the heads of :func:`heads.stage_heads` directly when
        ``direct_sampling`` is on (:meth:`_samples_directly`); every other call runs tensordict's path.
        Both write the same keys and values (tested).
        """
        if len(args) == 1 and not kwargs and isinstance(args[0], TensorDictBase) and self._samples_directly():
            return self._sample_directly(args[0])
        return super().forward(*args, **kwargs)

    def _samples_directly(self) -> bool:
        """Whether this call may bypass tensordict's sampling module (same result, see ``forward``)."""
        if not self.__dict__.get("direct_sampling", False) or torch.is_grad_enabled():
            return False
        if exploration_type() not in (None, InteractionType.RANDOM) or composite_lp_aggregate(nowarn=True):
            return False
        prob = self.module[1]
        return (
            prob.default_interaction_type is InteractionType.RANDOM
            and prob.return_log_prob
            and prob.num_samples is None
            and getattr(prob, "_generator", None) is None
            and getattr(prob, "_generator_key", None) is None
            and list(prob.log_prob_keys) == list(HEAD_LOG_PROB_KEYS)
            and list(prob.dist_sample_keys) == list(heads.STAGE_SAMPLE_KEYS)
            and self.return_composite
            and self.inplace is None
            and not self._select_before_return
        )

    def _sample_directly(self, td: TensorDictBase) -> TensorDictBase:
        """What tensordict's path does at random without a graph, minus its bookkeeping: the
        composite samples each head (``dist.sample(())``, in ``STAGE_SAMPLE_KEYS`` order) and
        writes the samples and their log-probabilities (``HEAD_LOG_PROB_KEYS``)."""
        td = self.module[0](td)
        dists = heads.stage_heads(**{name: td.get(key, None) for name, key in DISTRIBUTION_KEYS.items()})
        no_shape = torch.Size(())
        samples = {key: dist.sample(no_shape) for key, dist in dists.items()}
        for key, value in samples.items():
            td.set(key, value)
        for (key, dist), lp_key in zip(dists.items(), HEAD_LOG_PROB_KEYS, strict=True):
            td.set(lp_key, dist.log_prob(samples[key]))
        return self.module[2](td)

    def get_dist(
        self, tensordict: TensorDictBase, tensordict_out: TensorDictBase | None = None, **kwargs
    ) -> D.Distribution:
        """The heads' composite distribution for ``tensordict`` (nothing is sampled).

        Args:
            tensordict: observations (and any stored actions), any batch shape.
            tensordict_out: unused (TorchRL's signature).
            **kwargs: unused.

        Returns:
            The ``CompositeDistribution`` of :func:`heads.stage_distribution`.
        """
        params = self.networks(tensordict.copy())
        return self.module[1].get_dist(params)

    def update_normalizer(self, td: TensorDictBase) -> None:
        """Feeds a batch of observations to the normaliser (no-op without one).

        Args:
            td: observation TensorDict, any batch shape.
        """
        self.networks.update_normalizer(td)


def _network_state_dict_keys(module, state_dict, prefix, local_metadata) -> None:
    """``module.0.frame.*`` -> ``frame.*``: the actor's state is its networks' state."""
    inner = prefix + "module.0."
    for key in [k for k in state_dict if k.startswith(inner)]:
        state_dict[prefix + key[len(inner) :]] = state_dict.pop(key)


def _sequence_state_dict_keys(state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys, error_msgs):
    """``frame.*`` -> ``module.0.frame.*`` before loading (keys already under ``module.`` are kept)."""
    for key in [k for k in state_dict if k.startswith(prefix) and not k.startswith(prefix + "module.")]:
        state_dict[prefix + "module.0." + key[len(prefix) :]] = state_dict.pop(key)
