"""``DesignStage``: the counter logic the design stages of co-evolution share, as a TorchRL transform.

The stages themselves: ``equievo.envs.stages.structure.StructureStage`` and
``equievo.envs.stages.attribute.AttributeStage`` (docs/design.md §3; paper §3.2).

``TransformedEnv(task_env, Compose(StructureStage(5), AttributeStage(1)))`` makes every
episode 5 structure steps, then 1 attribute step, then control. Drop ``StructureStage``
for attribute-only evolution; drop both for the plain control env.

The mechanism is split as docs/design.md §3 fixes it: a stage sets its counter on reset
and, in the inverse pass (before the task env steps), edits the morphology of the
elements whose *input* ``STAGE`` is its own and decrements their counter. The task
env runs no physics for design elements, rebuilds the model of an element whose
counters both reach 0 and derives the next ``STAGE`` from the counters. The inverse
pass writes into fresh sub-TensorDicts, so the caller's TensorDict keeps the
pre-action morphology of every transition.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Bounded, Composite
from torchrl.envs.transforms import Transform

from equievo import keys
from equievo.envs.inputs import step_entry
from equievo.envs.morphology import design_ops
from equievo.envs.morphology.tree import NODE_MASK_KEY
from equievo.envs.stages.entries import group_shape, set_owned
from equievo.episode import Stage


def check_steps(owner: str, n_steps, allow_bool: bool = True) -> None:
    """Raises ``ValueError`` naming ``<owner>.n_steps`` unless ``n_steps`` is an int >= 1.

    Args:
        owner: the stage's class name.
        n_steps: the value to check.
        allow_bool: accept ``True`` as 1 (``AttributeStage`` and ``StructureStage`` do).
    """
    if not isinstance(n_steps, int) or (isinstance(n_steps, bool) and not allow_bool) or n_steps < 1:
        raise ValueError(f"{owner}.n_steps: expected an int >= 1, got {n_steps!r}")


class DesignStage(Transform):
    """Shared counter logic of the design stages (see the module docstring).

    The counter and the stage take the batch shape of the group that holds
    ``counter_key`` (``group_shape``), so a stage works per element (``[B]``) or per
    agent (``[B, M]`` under ``keys.AGENTS``); the rest-pose observation of a reset is
    decided per scene (the design mask reduced to the root batch) and limited to the
    scenes that one of ``reset_keys`` marks.
    """

    stage: Stage
    reset_keys: tuple[NestedKey, ...] = (keys.RESET,)
    """The partial-reset masks read on reset, the first one present wins."""

    def __init__(
        self,
        n_steps: int,
        counter_key: NestedKey,
        other_counter_key: NestedKey,
        action_key: NestedKey,
        stage_key: NestedKey,
        morphology_key: NestedKey,
        out_keys: list[NestedKey],
    ) -> None:
        check_steps(type(self).__name__, n_steps)
        super().__init__(in_keys=[], out_keys=out_keys)
        self.n_steps = n_steps
        self.counter_key = counter_key
        self.other_counter_key = other_counter_key
        self.action_key = action_key
        self.stage_key = stage_key
        self.morphology_key = morphology_key

    # --- hooks ----------------------------------------------------------------------
    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        shape = group_shape(tensordict_reset, self.counter_key)
        counter = torch.full(shape, self.n_steps, dtype=torch.int64, device=tensordict_reset.device)
        other = tensordict_reset.get(self.other_counter_key, None)
        other = torch.zeros_like(counter) if other is None else other
        stage = self._stage(counter, other)
        set_owned(tensordict_reset, self.counter_key, counter)
        set_owned(tensordict_reset, self.stage_key, stage)
        self._observe_rest_pose(tensordict, tensordict_reset, stage)
        return self._reset_extra(tensordict_reset)

    def _observe_rest_pose(
        self, tensordict: TensorDictBase | None, tensordict_reset: TensorDictBase, stage: torch.Tensor
    ) -> None:
        """Replaces the task env's start observation by the rest pose for elements that design.

        The task env's reset cannot know that design steps come first, so it returns a
        control start; docs/design.md §2 wants design steps to see the rest pose.
        """
        parent = self.parent
        base = getattr(parent, "base_env", parent)
        if base is None or not hasattr(base, "observe"):
            return
        # Only the stage an element starts in observes it, so a Compose of both stages
        # builds the rest-pose observation once per reset.
        design = stage == int(self.stage)
        root_dims = tensordict_reset.batch_dims
        if design.dim() > root_dims:
            design = design.flatten(root_dims).any(-1)  # a scene designs when one of its agents does
        for key in self.reset_keys if tensordict is not None else ():
            reset = tensordict.get(key, None)
            if reset is not None:
                design = design & reset.reshape(*design.shape, -1).any(-1).to(design.device)
                break
        if not bool(design.any()):
            return
        observation = base.observe(rest_pose=design).exclude(self.counter_key, self.other_counter_key, self.stage_key)
        tensordict_reset.update(observation.to(tensordict_reset.device))

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        stage = tensordict.get(self.stage_key, None)
        if stage is None:
            raise KeyError(f"{type(self).__name__}: input key {self.stage_key!r} (STAGE) missing; reset the env first")
        active = stage == int(self.stage)
        any_active = bool(active.any())
        morphology = tensordict.get(self.morphology_key, None)
        if morphology is None:
            if any_active:
                raise KeyError(f"{type(self).__name__}: input key {self.morphology_key!r} (MORPHOLOGY) missing")
        else:
            # a present action is checked in every step, so a wrong shape is named before it is used
            node_shape = morphology.get(NODE_MASK_KEY).shape
            step_entry(tensordict, self.action_key, self._action_shape(node_shape), required=any_active)
        counter = tensordict.get(self.counter_key)
        if any_active:
            edited = self._edit(tensordict, morphology, active)
            set_owned(tensordict, self.morphology_key, design_ops.select_elements(active, edited, morphology))
            set_owned(tensordict, self.counter_key, torch.where(active, (counter - 1).clamp_min(0), counter))
        return tensordict

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        # docs/design.md §3: the task env carries the counters; fill them in if it did not.
        if next_tensordict.get(self.counter_key, None) is None:
            set_owned(next_tensordict, self.counter_key, tensordict.get(self.counter_key))
        return self._step_extra(tensordict, next_tensordict)

    # --- specs ----------------------------------------------------------------------
    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        batch = group_shape(observation_spec, self.counter_key)
        device = observation_spec.device
        observation_spec[self.counter_key] = Bounded(
            low=0, high=self.n_steps, shape=batch, dtype=torch.int64, device=device
        )
        if self.stage_key not in observation_spec.keys(True):
            observation_spec[self.stage_key] = Bounded(
                low=0, high=int(Stage.CONTROL), shape=batch, dtype=torch.int64, device=device
            )
        return self._observation_spec_extra(observation_spec)

    def _node_shape(self, spec: Composite) -> torch.Size:
        key = (
            (*self.morphology_key, NODE_MASK_KEY)
            if isinstance(self.morphology_key, tuple)
            else (self.morphology_key, NODE_MASK_KEY)
        )
        node_spec = spec.get(key, None)
        if node_spec is None:
            raise KeyError(f"{type(self).__name__}: the env's observation spec has no {key!r} (NODE_MASK)")
        return node_spec.shape

    def _parent_observation_spec(self) -> Composite:
        parent = self.parent
        if parent is None:
            raise RuntimeError(f"{type(self).__name__} needs a parent env to build its action spec")
        return parent.full_observation_spec

    # --- stage-specific parts -------------------------------------------------------
    def _stage(self, counter: torch.Tensor, other: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def _action_shape(self, node_shape: torch.Size) -> tuple[int, ...]:
        """The shape of ``action_key`` for a morphology whose ``NODE_MASK`` has ``node_shape``."""
        raise NotImplementedError

    def _edit(self, tensordict: TensorDictBase, morphology: TensorDictBase, active: torch.Tensor) -> TensorDictBase:
        raise NotImplementedError

    def _reset_extra(self, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return tensordict_reset

    def _step_extra(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        return next_tensordict

    def _carry_mask(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> None:
        """Writes the stage's action mask (``self.mask_key``, from ``self._mask``) into ``next_tensordict``.

        Only design elements change their morphology: in an all-control step the
        morphology, hence the mask, carries over from ``tensordict`` without recomputing.
        """
        mask = tensordict.get(self.mask_key, None)
        stage = tensordict.get(self.stage_key, None)
        if mask is None or stage is None or bool((stage != int(Stage.CONTROL)).any()):
            mask = self._mask(next_tensordict)
        set_owned(next_tensordict, self.mask_key, mask)

    def _observation_spec_extra(self, observation_spec: Composite) -> Composite:
        return observation_spec


__all__ = ["DesignStage", "check_steps"]
