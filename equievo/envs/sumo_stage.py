"""``SumoAttributeStage``: the attribute design stage for multi-agent scenes (``keys.AGENTS``).

Why not ``equievo.envs.design_stages.AttributeStage`` with remapped keys: it shapes its
counter and stage like the env's batch (``[B]``) and writes them at the keys it is
given, but in TorchRL's multi-agent layout the per-agent entries live in the
``"agents"`` group of batch ``[B, M]``, and a single-agent actor run on ``td["agents"]``
must read its stage there (``[B, M]``). The change ``stages.py`` would need: in
``_DesignStage._reset`` and ``transform_observation_spec`` take the counter's shape
from the group that holds ``counter_key`` (``tensordict_reset.get(counter_key[:-2])``'s
batch size, and the spec's ``[B, M]``) instead of the root batch, and in
``_observe_rest_pose`` reduce the ``[B, M]`` design mask to ``[B]`` with ``any(-1)``
before comparing with ``"_reset"``. Everything else (the edit, ``select_elements``,
the counter decrement) is already elementwise over any batch shape.

Mechanism (docs/design.md §3, per agent): on reset the counter of every agent is set
to ``n_steps`` and its stage to ATTRIBUTE, and the task env's observation of the reset
scenes is replaced by their rest pose; in the inverse pass the morphology of every
agent whose input stage is ATTRIBUTE is edited by its own ``ATTRIBUTE_ACTION`` row and
its counter decremented; the task env (``AntsSumo``) runs no physics for a scene whose
agents are not all in CONTROL and, once both agents' counters are 0, compiles the
edited pair and starts the match in the same step.

Layouts of the action (``A`` per node) are those of ``equievo.envs.design_ops``:
``mode="competevo"`` (default here, as the paper's code for sumo and humanoid): length
scale, radius scale and gear scale per hinge, ``1 + size_scale * s`` / ``1 + gear_scale * s`` (defaults
0.5 / 0.4: within +-50% / +-40% of the template) relative to the morphology at the
attribute step;
``mode="transform2act"``: bone, radius, gear with the smooth squash into bounds.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Binary, Bounded, Composite
from torchrl.envs.transforms import Transform

from equievo import keys
from equievo.envs import design_ops
from equievo.envs.design_ops import AttributeBounds, AttributeMode
from equievo.envs.morphology import NODE_MASK_KEY
from equievo.episode import Stage, stage_from_counters
from equievo.envs.design_stages import set_owned
from equievo.envs.task_inputs import step_entry


class SumoAttributeStage(Transform):
    """Per-agent attribute stage over the ``"agents"`` group (see the module docstring).

    Keys read: ``stage_key``, ``counter_key``, ``action_key``, ``morphology_key``,
    ``other_counter_key`` (all ``[B, M, ...]``, under ``keys.AGENTS``).
    Keys written: on reset ``counter_key`` (= ``n_steps``), ``stage_key``, ``mask_key``
    and the rest-pose observation; in the inverse pass the edited morphology and
    ``counter_key - 1`` of the agents in ATTRIBUTE; after the step ``mask_key`` from the
    next morphology.
    Spec changes: action ``action_key`` ``Bounded(-1, 1)`` ``[B, M, N, A]``; observation
    ``counter_key`` ``[B, M]`` in ``[0, n_steps]``, ``mask_key`` bool ``[B, M, N, A]``
    (``design_ops.attribute_mask``: the entries that change the body).

    Args:
        n_steps: attribute steps per episode (1).
        mode: ``"competevo"`` (scaling) or ``"transform2act"`` (smooth squash into bounds).
        bounds: transform2act bounds, and in ``competevo`` mode the scale amplitudes
            ``size_scale`` / ``gear_scale`` (CompetEvo's 0.5 / 0.4 by default).
        edit_range: transform2act: also edit hinge ranges.
        action_key: the per-agent attribute action.
        mask_key: the per-agent mask of action entries that change the body.
        counter_key: per-agent attribute steps left.
        other_counter_key: per-agent structure steps left (read to derive the stage).
        stage_key: per-agent stage.
        morphology_key: per-agent morphology.

    Examples:
        >>> from torchrl.envs import TransformedEnv
        >>> from equievo.envs.sumo import AntsSumo
        >>> env = TransformedEnv(AntsSumo(batch_size=[2]), SumoAttributeStage())  # doctest: +SKIP
    """

    stage = Stage.ATTRIBUTE

    def __init__(
        self,
        n_steps: int = 1,
        mode: AttributeMode = "competevo",
        bounds: AttributeBounds | None = None,
        edit_range: bool = False,
        *,
        action_key: NestedKey = keys.AGENT_ATTRIBUTE_ACTION,
        mask_key: NestedKey = keys.AGENT_ATTRIBUTE_MASK,
        counter_key: NestedKey = keys.AGENT_ATTRIBUTE_STEPS_LEFT,
        other_counter_key: NestedKey = keys.AGENT_STRUCTURE_STEPS_LEFT,
        stage_key: NestedKey = keys.AGENT_STAGE,
        morphology_key: NestedKey = keys.AGENT_MORPHOLOGY,
    ) -> None:
        if not isinstance(n_steps, int) or isinstance(n_steps, bool) or n_steps < 1:
            raise ValueError(f"SumoAttributeStage.n_steps: expected an int >= 1, got {n_steps!r}")
        if mode not in ("transform2act", "competevo"):
            raise ValueError(f"SumoAttributeStage.mode: expected 'transform2act' or 'competevo', got {mode!r}")
        if mode == "competevo" and n_steps != 1:
            raise ValueError(f"SumoAttributeStage.n_steps: mode 'competevo' scales once, expected 1, got {n_steps!r}")
        if mode == "competevo" and edit_range:
            raise ValueError("SumoAttributeStage.edit_range: only mode 'transform2act' edits joint ranges")
        super().__init__(in_keys=[], out_keys=[counter_key, stage_key, mask_key])
        self.n_steps = n_steps
        self.mode = mode
        self.bounds = bounds if bounds is not None else AttributeBounds()
        self.edit_range = edit_range
        self.action_dim = design_ops.attribute_dim(mode, edit_range)
        self.action_key = action_key
        self.mask_key = mask_key
        self.counter_key = counter_key
        self.other_counter_key = other_counter_key
        self.stage_key = stage_key
        self.morphology_key = morphology_key

    # --- hooks ----------------------------------------------------------------------
    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        other = tensordict_reset.get(self.other_counter_key)
        counter = torch.full_like(other, self.n_steps)
        stage = stage_from_counters(other, counter)
        base = getattr(self.parent, "base_env", self.parent)
        design = (stage == int(self.stage)).any(-1)
        if tensordict is not None:
            for key in (keys.RESET, keys.AGENT_RESET):
                value = tensordict.get(key, None)
                if value is not None:
                    design = design & value.reshape(design.shape[0], -1).any(-1).to(design.device)
                    break
        if base is not None and hasattr(base, "observe") and bool(design.any()):
            observation = base.observe(rest_pose=design).exclude(self.counter_key, self.other_counter_key, self.stage_key)
            tensordict_reset.update(observation.to(tensordict_reset.device))
        set_owned(tensordict_reset, self.counter_key, counter)
        set_owned(tensordict_reset, self.stage_key, stage)
        set_owned(tensordict_reset, self.mask_key, self._mask(tensordict_reset))
        return tensordict_reset

    def _mask(self, td: TensorDictBase) -> torch.Tensor:
        return design_ops.attribute_mask(td.get(self.morphology_key), self.mode, self.bounds, self.edit_range)

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        stage = tensordict.get(self.stage_key, None)
        if stage is None:
            raise KeyError(f"SumoAttributeStage: input key {self.stage_key!r} (STAGE) missing; reset the env first")
        active = stage == int(self.stage)
        any_active = bool(active.any())
        morphology = tensordict.get(self.morphology_key, None)
        if morphology is None:
            if any_active:
                raise KeyError(f"SumoAttributeStage: input key {self.morphology_key!r} (MORPHOLOGY) missing")
            return tensordict
        # a present action is checked in every step, so a wrong shape is named before it is used
        shape = (*morphology.get(NODE_MASK_KEY).shape, self.action_dim)
        action = step_entry(tensordict, self.action_key, shape, required=any_active)
        if any_active:
            action = action.detach()
            if self.mode == "competevo":
                edited = design_ops.scale_attributes(morphology, action, self.bounds)
            else:
                edited = design_ops.apply_attributes(morphology, action, self.bounds, self.edit_range)
            counter = tensordict.get(self.counter_key)
            set_owned(tensordict, self.morphology_key, design_ops.select_elements(active, edited, morphology))
            set_owned(tensordict, self.counter_key, torch.where(active, (counter - 1).clamp_min(0), counter))
        return tensordict

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        if next_tensordict.get(self.counter_key, None) is None:
            set_owned(next_tensordict, self.counter_key, tensordict.get(self.counter_key))
        set_owned(next_tensordict, self.mask_key, self._mask(next_tensordict))
        return next_tensordict

    # --- specs ----------------------------------------------------------------------
    def _node_shape(self, spec: Composite) -> torch.Size:
        key = (*self.morphology_key, NODE_MASK_KEY) if isinstance(self.morphology_key, tuple) else (
            self.morphology_key, NODE_MASK_KEY
        )
        node_spec = spec.get(key, None)
        if node_spec is None:
            raise KeyError(f"SumoAttributeStage: the env's observation spec has no {key!r} (NODE_MASK)")
        return node_spec.shape

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        node_shape = self._node_shape(observation_spec)
        device = observation_spec.device
        observation_spec[self.counter_key] = Bounded(
            low=0, high=self.n_steps, shape=node_shape[:-1], dtype=torch.int64, device=device
        )
        observation_spec[self.mask_key] = Binary(
            n=self.action_dim, shape=(*node_shape, self.action_dim), dtype=torch.bool, device=device
        )
        return observation_spec

    def transform_action_spec(self, action_spec: Composite) -> Composite:
        parent = self.parent
        if parent is None:
            raise RuntimeError("SumoAttributeStage needs a parent env to build its action spec")
        node_shape = self._node_shape(parent.full_observation_spec)
        action_spec[self.action_key] = Bounded(
            low=-1.0, high=1.0, shape=(*node_shape, self.action_dim), dtype=torch.float32, device=action_spec.device
        )
        return action_spec


__all__ = ["SumoAttributeStage"]
