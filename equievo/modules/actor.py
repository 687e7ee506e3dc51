"""The co-evolution actor: structure, attribute and control heads picked by stage.

Contract (what any policy swapped in for ``CoEvolutionActor`` must satisfy; see
docs/design.md §2, §5). Reads:

* ``keys.NODE_SCALARS`` ``[B, N, S]``, ``keys.NODE_VECTORS`` ``[B, N, 3, C]``,
  ``keys.NODE_POSITIONS`` ``[B, N, 3]``, ``keys.GRAVITY`` ``[B, 3]``, ``keys.GOAL`` ``[B, 3]``;
* ``keys.NODE_MASK``, ``keys.PARENT`` ``[B, N]``; ``keys.ACTUATOR_MASK`` ``[B, N, 3]``;
* ``keys.STAGE`` ``[B]`` (missing means CONTROL) and ``keys.STRUCTURE_MASK``
  ``[B, N, 3]`` (missing means every choice valid).

Writes: ``keys.ACTION`` ``[B, N, 3]`` (clamped to [-1, 1]), ``keys.STRUCTURE_ACTION``
``[B, N]`` int64, ``keys.ATTRIBUTE_ACTION`` ``[B, N, A]`` (clamped), each zero for the
samples of the other stages and on invalid entries; the parameters ``keys.LOC``,
``keys.SCALE``, ``keys.STRUCTURE_LOGITS``, ``keys.ATTRIBUTE_LOC``, ``keys.ATTRIBUTE_SCALE``;
the unclamped samples ``keys.ACTION_SAMPLE`` and ``keys.ATTRIBUTE_SAMPLE``; ``keys.LRF``
``[B, 3, 3]``; and ``keys.LOG_PROB`` ``[B]``: the log-probability of the *unclamped*
sample of the sample's own stage, summed over that stage's valid entries (actuated
hinges for control, real nodes for design). For PPO it also offers
``log_prob_and_entropy(td) -> (log_prob [B], entropy [B])`` on stored actions
(``equievo.objectives.StageAwareActor``).

Deterministic mode (loc / argmax) is on when torchrl's
``set_exploration_type(ExplorationType.DETERMINISTIC)`` (or ``MODE`` / ``MEAN``) is set.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import nn
from torchrl.envs.utils import ExplorationType, exploration_type

from equievo import keys
from equievo.episode import Stage
from equievo.modules import heads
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

_DETERMINISTIC = (ExplorationType.DETERMINISTIC, ExplorationType.MODE, ExplorationType.MEAN)
NUM_STRUCTURE_CHOICES = 3  # no-op, add child, remove
HINGES = 3


class CoEvolutionActor(TensorDictModuleBase):
    """Stage-switched policy (paper Eqs. 3, 13; Algorithm 1).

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
        clamp_actions: clamp ``ACTION`` / ``ATTRIBUTE_ACTION`` to [-1, 1].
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
        clamp_actions: bool = True,
        trim_padding: bool = True,
        packed: bool = True,
        pseudo: PseudoChannels | None = None,
    ) -> None:
        super().__init__()
        self.pseudo = pseudo
        self.in_keys = [
            keys.NODE_SCALARS, keys.NODE_VECTORS, keys.NODE_POSITIONS, keys.GRAVITY, keys.GOAL,
            keys.NODE_MASK, keys.PARENT, keys.ACTUATOR_MASK, keys.STAGE, keys.STRUCTURE_MASK,
            keys.ATTRIBUTE_MASK,
        ]  # fmt: skip
        self.out_keys = [
            keys.ACTION, keys.ACTION_SAMPLE, keys.LOC, keys.SCALE,
            keys.STRUCTURE_ACTION, keys.STRUCTURE_LOGITS,
            keys.ATTRIBUTE_ACTION, keys.ATTRIBUTE_SAMPLE, keys.ATTRIBUTE_LOC, keys.ATTRIBUTE_SCALE,
            keys.LOG_PROB, keys.LRF,
        ]  # fmt: skip
        self.attribute_dim = attribute_dim
        self.clamp_actions = clamp_actions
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
            Dict with ``inputs`` (``GraphInputs``, node rows trimmed), ``node_mask``
            (``[B, N]``), ``frame``, ``loc``, ``scale``, ``logits`` (masked),
            ``attr_loc``, ``attr_scale``, ``actuator_mask``; every ``[B, N, ...]``
            output is padded back to ``N`` rows.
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
        actuator = flat.get(keys.ACTUATOR_MASK) & node_mask[..., None]
        attr_mask = node_mask[..., None].expand_as(attr_loc)
        changes_body = flat.get(keys.ATTRIBUTE_MASK, None)
        if changes_body is not None and self.attribute_dim > 0:
            if changes_body.shape != attr_loc.shape:
                raise ValueError(
                    f"{keys.ATTRIBUTE_MASK}: expected shape {list(attr_loc.shape)}, got {list(changes_body.shape)}"
                )
            attr_mask = attr_mask & changes_body
        return dict(
            inputs=inputs, node_mask=node_mask, frame=frame, loc=loc, scale=scale, logits=logits,
            attr_loc=attr_loc, attr_scale=attr_scale, attr_mask=attr_mask, actuator_mask=actuator,
        )  # fmt: skip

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
        sub = select_samples(inputs, index)
        if self.trim_padding:
            sub = trim_padding(sub)
        outs = head(sub, num_nodes)
        return tuple(full.index_copy(0, index, out) for full, out in zip(neutral, outs))

    def _control_head(self, inputs: GraphInputs, num_nodes: int) -> tuple[torch.Tensor, torch.Tensor]:
        graph = PackedGraph.from_padded(inputs.parent, inputs.node_mask) if self.packed else None
        frame = self.frame(
            inputs.vectors, inputs.scalars, inputs.positions, inputs.gravity,
            inputs.parent, inputs.node_mask, inputs.goal, graph=graph,
        )  # fmt: skip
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
        graph = PackedGraph.from_padded(inputs.parent, inputs.node_mask)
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

    # --- log-probabilities ------------------------------------------------------------
    def stage_log_probs(self, params: dict, control, structure, attribute) -> tuple[torch.Tensor, ...]:
        """Log-probabilities and entropies of each head, ``[B]`` each.

        Args:
            params: from ``distribution_params``.
            control: ``[B, N, 3]`` control sample. structure: ``[B, N]`` choices.
            attribute: ``[B, N, A]`` attribute sample.

        Returns:
            ``((lp_structure, lp_attribute, lp_control), (ent_structure, ent_attribute, ent_control))``.
        """
        node_mask, attr_mask = params["node_mask"], params["attr_mask"]
        lp = (
            heads.categorical_log_prob(params["logits"], structure, node_mask),
            heads.gaussian_log_prob(attribute, params["attr_loc"], params["attr_scale"], attr_mask),
            heads.gaussian_log_prob(control, params["loc"], params["scale"], params["actuator_mask"]),
        )
        ent = (
            heads.categorical_entropy(params["logits"], node_mask),
            heads.gaussian_entropy(params["attr_scale"], attr_mask),
            heads.gaussian_entropy(params["scale"], params["actuator_mask"]),
        )
        return lp, ent

    @staticmethod
    def select_stage(stage: torch.Tensor, per_stage: tuple[torch.Tensor, ...]) -> torch.Tensor:
        """Picks ``per_stage[stage[b]][b]`` for every sample (stage-id order)."""
        return torch.stack(per_stage, -1).gather(-1, stage.long().unsqueeze(-1)).squeeze(-1)

    def log_prob_and_entropy(self, td: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
        """Log-probability of the stored actions and entropy under the current parameters.

        Reads the unclamped samples (``keys.ACTION_SAMPLE``, ``keys.ATTRIBUTE_SAMPLE``)
        when present, else ``keys.ACTION`` / ``keys.ATTRIBUTE_ACTION``.

        Args:
            td: transitions with the observation and the stored actions.

        Returns:
            ``(log_prob, entropy)`` shaped like ``td.batch_size``, each the sample's own
            stage's value summed over that stage's valid entries.
        """
        params = self.distribution_params(td)
        flat = td.reshape(-1) if td.batch_dims != 1 else td
        control = flat.get(keys.ACTION_SAMPLE, None)
        control = flat.get(keys.ACTION) if control is None else control
        attribute = flat.get(keys.ATTRIBUTE_SAMPLE, None)
        if attribute is None:
            attribute = flat.get(keys.ATTRIBUTE_ACTION, None)
        if attribute is None:
            attribute = torch.zeros_like(params["attr_loc"])
        lp, ent = self.stage_log_probs(params, control, flat.get(keys.STRUCTURE_ACTION), attribute)
        stage = params["inputs"].stage
        return (
            self.select_stage(stage, lp).reshape(td.batch_size),
            self.select_stage(stage, ent).reshape(td.batch_size),
        )

    # --- acting -------------------------------------------------------------------------
    def forward(self, td: TensorDictBase) -> TensorDictBase:
        """Samples (or takes the mode of) every head and writes the stage's action.

        Args:
            td: observation TensorDict (module docstring).

        Returns:
            ``td`` with the out keys written.
        """
        params = self.distribution_params(td)
        deterministic = exploration_type() in _DETERMINISTIC
        loc, scale, logits = params["loc"], params["scale"], params["logits"]
        attr_loc, attr_scale = params["attr_loc"], params["attr_scale"]
        if deterministic:
            control, structure, attribute = loc, logits.argmax(-1), attr_loc
        else:
            control = loc + scale * torch.randn_like(loc)
            attribute = attr_loc + attr_scale * torch.randn_like(attr_loc)
            structure = torch.distributions.Categorical(logits=logits).sample()
        stage, node_mask = params["inputs"].stage, params["node_mask"]
        control = control * params["actuator_mask"].to(control.dtype)
        attribute = attribute * node_mask[..., None].to(attribute.dtype)
        structure = structure * node_mask.long()
        lp, _ = self.stage_log_probs(params, control, structure, attribute)
        log_prob = self.select_stage(stage, lp)
        is_c = (stage == int(Stage.CONTROL))[:, None, None].to(control.dtype)
        is_a = (stage == int(Stage.ATTRIBUTE))[:, None, None].to(attribute.dtype)
        control, attribute = control * is_c, attribute * is_a
        structure = structure * (stage == int(Stage.STRUCTURE)).long()[:, None]
        clamp = (lambda x: x.clamp(-1.0, 1.0)) if self.clamp_actions else (lambda x: x)
        shape = td.batch_size
        out = {
            keys.ACTION: clamp(control), keys.ACTION_SAMPLE: control, keys.LOC: loc, keys.SCALE: scale,
            keys.STRUCTURE_ACTION: structure, keys.STRUCTURE_LOGITS: logits,
            keys.ATTRIBUTE_ACTION: clamp(attribute), keys.ATTRIBUTE_SAMPLE: attribute,
            keys.ATTRIBUTE_LOC: attr_loc, keys.ATTRIBUTE_SCALE: attr_scale,
            keys.LOG_PROB: log_prob, keys.LRF: params["frame"],
        }  # fmt: skip
        for key, value in out.items():
            td.set(key, value.reshape(*shape, *value.shape[1:]))
        return td

    @torch.no_grad()
    def update_normalizer(self, td: TensorDictBase) -> None:
        """Feeds a batch of observations to the normaliser (no-op without one).

        Args:
            td: observation TensorDict, any batch shape.
        """
        if self.normalizer is not None:
            raw = read_graph(td)
            self.normalizer.update(raw.scalars, raw.vectors, raw.positions, raw.goal, raw.node_mask)
