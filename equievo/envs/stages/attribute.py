"""``AttributeStage``: the attribute design stage (continuous edits of every node's attributes) as a TorchRL transform.

Its counter logic is ``equievo.envs.stages.design_stage.DesignStage``'s (docs/design.md §3);
the layouts, bounds and edits are ``equievo.envs.morphology.design_ops``'. The per-agent
variant for Ants Sumo is ``equievo.envs.stages.sumo_attribute.SumoAttributeStage``.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Binary, Bounded, Composite

from equievo import keys
from equievo.envs.morphology import design_ops
from equievo.envs.morphology.design_ops import AttributeBounds, AttributeMode
from equievo.envs.stages.design_stage import DesignStage
from equievo.envs.stages.entries import set_owned
from equievo.episode import Stage, stage_from_counters


class AttributeStage(DesignStage):
    """Attribute stage: per node continuous edits in ``[-1, 1]^A`` for ``n_steps`` steps.

    Layouts (``A``), bounds and the squash are those of ``equievo.envs.morphology.design_ops``:
    ``mode="transform2act"``: bone (3), radius (1), gear per hinge (3), and with
    ``edit_range`` range centre and half-width per hinge (6); ``mode="competevo"``:
    length scale (1), radius scale (1), gear scale per hinge (3), relative to the
    morphology at the attribute step (one step only).

    Keys read: ``stage_key``, ``counter_key``, ``action_key``, ``morphology_key``.
    Keys written: on reset ``counter_key`` (= ``n_steps``), ``stage_key`` and ``mask_key``;
    in the inverse pass, for attribute elements, the edited morphology and
    ``counter_key - 1``; after the step ``mask_key`` from the next morphology.
    Spec changes: action ``action_key`` ``Bounded(-1, 1)`` ``[B, N, A]``; observation
    ``counter_key`` int64 ``[B]`` in ``[0, n_steps]``, ``mask_key`` bool ``[B, N, A]``
    (``design_ops.attribute_mask``: the entries that change the body; a policy's
    attribute log-probability should sum only those).

    Args:
        n_steps: attribute steps per episode (paper §3.2's ``N_a``; the paper's code: 1).
        mode: ``"transform2act"`` (smooth squash into bounds) or ``"competevo"`` (scaling).
        bounds: transform2act bounds.
        edit_range: transform2act: also edit hinge ranges.
        action_key: the attribute action.
        mask_key: the mask of action entries that change the body.
        counter_key: attribute steps left.
        other_counter_key: structure steps left (read to derive the stage on reset).
        stage_key: the stage id.
        morphology_key: the morphology sub-TensorDict.
    """

    stage = Stage.ATTRIBUTE

    def __init__(
        self,
        n_steps: int = 1,
        mode: AttributeMode = "transform2act",
        bounds: AttributeBounds | None = None,
        edit_range: bool = False,
        *,
        action_key: NestedKey = keys.ATTRIBUTE_ACTION,
        mask_key: NestedKey = keys.ATTRIBUTE_MASK,
        counter_key: NestedKey = keys.ATTRIBUTE_STEPS_LEFT,
        other_counter_key: NestedKey = keys.STRUCTURE_STEPS_LEFT,
        stage_key: NestedKey = keys.STAGE,
        morphology_key: NestedKey = keys.MORPHOLOGY,
    ) -> None:
        if mode not in ("transform2act", "competevo"):
            raise ValueError(f"{type(self).__name__}.mode: expected 'transform2act' or 'competevo', got {mode!r}")
        if mode == "competevo" and n_steps != 1:
            name = type(self).__name__
            raise ValueError(f"{name}.n_steps: mode 'competevo' scales once, expected 1, got {n_steps!r}")
        if mode == "competevo" and edit_range:
            raise ValueError(f"{type(self).__name__}.edit_range: only mode 'transform2act' edits joint ranges")
        self.mode = mode
        self.bounds = bounds if bounds is not None else AttributeBounds()
        self.edit_range = edit_range
        self.action_dim = design_ops.attribute_dim(mode, edit_range)
        self.mask_key = mask_key
        super().__init__(
            n_steps,
            counter_key,
            other_counter_key,
            action_key,
            stage_key,
            morphology_key,
            out_keys=[counter_key, stage_key, mask_key],
        )

    def _stage(self, counter: torch.Tensor, other: torch.Tensor) -> torch.Tensor:
        return stage_from_counters(other, counter)

    def _action_shape(self, node_shape: torch.Size) -> tuple[int, ...]:
        return (*node_shape, self.action_dim)

    def _mask(self, td: TensorDictBase) -> torch.Tensor:
        return design_ops.attribute_mask(td.get(self.morphology_key), self.mode, self.bounds, self.edit_range)

    def _reset_extra(self, tensordict_reset: TensorDictBase) -> TensorDictBase:
        set_owned(tensordict_reset, self.mask_key, self._mask(tensordict_reset))
        return tensordict_reset

    def _step_extra(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        self._carry_mask(tensordict, next_tensordict)
        return next_tensordict

    def _observation_spec_extra(self, observation_spec: Composite) -> Composite:
        node_shape = self._node_shape(observation_spec)
        observation_spec[self.mask_key] = Binary(
            n=self.action_dim,
            shape=(*node_shape, self.action_dim),
            dtype=torch.bool,
            device=observation_spec.device,
        )
        return observation_spec

    def _edit(self, tensordict: TensorDictBase, morphology: TensorDictBase, active: torch.Tensor) -> TensorDictBase:
        action = tensordict.get(self.action_key).detach()
        if self.mode == "competevo":
            edited = design_ops.scale_attributes(morphology, action, self.bounds)
        else:
            edited = design_ops.apply_attributes(morphology, action, self.bounds, self.edit_range)
        return design_ops.keep_frozen(edited, morphology, design_ops.frozen_nodes(morphology, self.bounds))

    def transform_action_spec(self, action_spec: Composite) -> Composite:
        node_shape = self._node_shape(self._parent_observation_spec())
        action_spec[self.action_key] = Bounded(
            low=-1.0, high=1.0, shape=(*node_shape, self.action_dim), dtype=torch.float32, device=action_spec.device
        )
        return action_spec


__all__ = ["AttributeStage"]
