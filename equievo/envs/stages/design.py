"""The design stages of co-evolution as TorchRL transforms (docs/design.md §3, SPEC §3).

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

import logging

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Binary, Bounded, Categorical, Composite, Unbounded
from torchrl.envs.transforms import Transform

from equievo import keys
from equievo.envs.morphology import design_ops
from equievo.envs.morphology.design_ops import AttributeBounds, AttributeMode, HipTemplate, StructureLimits
from equievo.envs.morphology.tree import NODE_MASK_KEY, Morphology
from equievo.envs.inputs import step_entry
from equievo.episode import Stage, stage_from_counters

logger = logging.getLogger(__name__)


def set_owned(td: TensorDictBase, key: NestedKey, value) -> None:
    """Sets ``key`` after replacing every sub-TensorDict on its path by a shallow copy.

    ``Transform.inv`` only shallow-copies the root, so setting a nested key in place
    would also change the caller's TensorDict.
    """
    if isinstance(key, tuple) and len(key) > 1:
        child = td.get(key[0], None)
        child = td.empty() if child is None else child.clone(recurse=False)
        set_owned(child, key[1:] if len(key) > 2 else key[1], value)
        td.set(key[0], child)
    else:
        td.set(key, value)


def check_steps(owner: str, n_steps, allow_bool: bool = True) -> None:
    """Raises ``ValueError`` naming ``<owner>.n_steps`` unless ``n_steps`` is an int >= 1.

    Args:
        owner: the stage's class name.
        n_steps: the value to check.
        allow_bool: accept ``True`` as 1 (``AttributeStage`` and ``StructureStage`` do).
    """
    if not isinstance(n_steps, int) or (isinstance(n_steps, bool) and not allow_bool) or n_steps < 1:
        raise ValueError(f"{owner}.n_steps: expected an int >= 1, got {n_steps!r}")


def group_shape(container: TensorDictBase | Composite, key: NestedKey) -> torch.Size:
    """The batch shape of the group that holds ``key`` in ``container`` (its own shape without one).

    In TorchRL's multi-agent layout a per-agent key such as ``keys.AGENT_STAGE`` lives in
    a group of batch ``[B, M]``; a single-agent key's group has the root batch ``[B]``.
    """
    group = container.get(key[:-1], None) if isinstance(key, tuple) and len(key) > 1 else None
    return (group if group is not None else container).shape


def grown_rest_heights(morphology: TensorDictBase, stage: StructureStage) -> torch.Tensor:
    """``[B]`` rest heights (m) of the bodies ``stage`` grows from ``morphology`` when every
    step adds a child to every node that may take one.

    A new child copies its parent's bone (a root child takes the hip template), so adding
    never raises a body's lowest point and removing never lowers it: this design is the
    lowest-reaching one (up to ``max_nodes``), its rest height the most any design of these
    rules reaches before the attribute stage scales the bones.
    """
    grown = morphology
    for _ in range(stage.n_steps):
        add = design_ops.structure_mask(grown, stage.limits)[..., design_ops.ADD]
        grown, _ = design_ops.apply_structure(grown, add.to(torch.int64) * design_ops.ADD, stage.limits, stage.hip)
    flat = grown.reshape(-1)
    return torch.tensor([Morphology.from_tensordict(flat[i]).rest_height() for i in range(flat.numel())])


def check_start_heights(stage: StructureStage, morphology: TensorDictBase, task) -> None:
    """Refuses a start body and structure rules whose grown bodies cannot start inside the
    task's ``height_bounds`` (their episodes would end at the first control step).

    A task env starts control with the root at least ``start_lift`` above the body's rest
    height; above ``height_bounds[1]`` it terminates at once. E.g. ``AntNavigation``'s
    default body is the fixed ``ant``, whose ankles slope down: grown legs copy the slope
    and rest at about 0.95 m, above the 0.8 m bound. Tasks without ``height_bounds`` (any
    env that does not bound the root height) are not checked.

    Args:
        stage: the structure stage (its ``n_steps``, ``limits`` and ``hip``).
        morphology: the start bodies, ``[B]``.
        task: the base env (``height_bounds``, ``start_lift`` read when present), or ``None``.

    Raises:
        ValueError: naming the start body, the rules and the bound.
    """
    bounds = getattr(task, "height_bounds", None)
    if bounds is None:
        return
    high, lift = float(bounds[1]), float(getattr(task, "start_lift", 0.0))
    heights = grown_rest_heights(morphology, stage)
    worst = int(heights.argmax())
    if float(heights[worst]) + lift <= high:
        return
    body = Morphology.from_tensordict(morphology.reshape(-1)[worst])
    limits = stage.limits
    raise ValueError(
        f"StructureStage: the start body of element {worst} ({body.num_nodes} nodes, rest height "
        f"{body.rest_height():.2f} m) under the rules n_steps={stage.n_steps}, max_depth={limits.max_depth}, "
        f"max_children={limits.max_children}, root_max_children={limits.root_max_children}, "
        f"min_remove_depth={limits.min_remove_depth} grows bodies that rest at up to {float(heights[worst]):.2f} m; "
        f"with start_lift={lift} they start above {type(task).__name__}'s height_bounds[1]={high} m and their "
        f"episodes end at the first control step. Expected a design start such as morphology='four_leg' with "
        f"root_max_children=0, min_remove_depth=2 (the paper's code) or morphology='atomic' with the defaults "
        f"(equievo.envs.morphology.presets.START_STRUCTURE_RULES), or a higher height_bounds."
    )


class _DesignStage(Transform):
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
        observation = base.observe(rest_pose=design).exclude(
            self.counter_key, self.other_counter_key, self.stage_key
        )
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


class StructureStage(_DesignStage):
    """Structure stage: per node {0 no-op, 1 add child, 2 remove} for ``n_steps`` steps.

    Rules, defaults and the hip template of new root children are those of
    ``equievo.envs.morphology.design_ops``. Invalid choices are applied as no-ops and counted.

    Keys read: ``stage_key``, ``counter_key``, ``action_key``, ``invalid_key``,
    ``morphology_key`` (input); ``morphology_key`` (next).
    Keys written: on reset ``counter_key`` (= ``n_steps``), ``stage_key``, ``mask_key``,
    ``invalid_key`` (= 0); in the inverse pass, for structure elements, the edited
    morphology, ``counter_key - 1`` and the updated ``invalid_key``; after the step
    ``mask_key`` from the next morphology and ``invalid_key``.
    Spec changes: action ``action_key`` ``Categorical(3)`` ``[B, N]``; observation
    ``mask_key`` bool ``[B, N, 3]``, ``invalid_key`` int64 ``[B]``, ``counter_key``
    int64 ``[B]`` in ``[0, n_steps]``.

    Args:
        n_steps: structure steps per episode (SPEC §3: 5).
        max_depth: most bodies on a root-to-leaf path, root included.
        max_children: most children of a non-root node.
        root_max_children: most children of the root (0 for the four-leg start).
        min_remove_depth: least depth of a removable leaf (2 for the four-leg start).
        hip: attributes of a new child of the root.
        freeze_first_child: the paper's code's first-child rule
            (``StructureLimits.freeze_first_child``; on for the four-leg start).
        masked: ``False`` (the default, the paper's code): ``mask_key`` allows every
            choice on real nodes (``design_ops.every_choice``), so a policy samples no-op,
            add and remove from an unmasked categorical and an invalid choice is applied as
            a no-op (and counted in ``invalid_key``); ``True``: ``mask_key`` holds the valid
            choices only (``design_ops.structure_mask``), so invalid ones have probability
            0 (a leg of the four-leg start then adds a child with probability 1/2, not 1/3).
        action_key: the structure action.
        mask_key: the valid-choice mask.
        invalid_key: the episode's count of invalid choices.
        counter_key: structure steps left.
        other_counter_key: attribute steps left (read to derive the stage on reset).
        stage_key: the stage id.
        morphology_key: the morphology sub-TensorDict.

    Examples:
        >>> from torchrl.envs import Compose, TransformedEnv
        >>> env = TransformedEnv(AntNavigation(batch_size=[4], morphology="atomic"),
        ...                      Compose(StructureStage(5), AttributeStage(1)))  # doctest: +SKIP
    """

    stage = Stage.STRUCTURE

    def __init__(
        self,
        n_steps: int = 5,
        max_depth: int = 4,
        max_children: int = 2,
        root_max_children: int = 4,
        hip: HipTemplate | None = None,
        min_remove_depth: int = 1,
        freeze_first_child: bool = False,
        masked: bool = False,
        *,
        action_key: NestedKey = keys.STRUCTURE_ACTION,
        mask_key: NestedKey = keys.STRUCTURE_MASK,
        invalid_key: NestedKey = keys.INVALID_ACTIONS,
        counter_key: NestedKey = keys.STRUCTURE_STEPS_LEFT,
        other_counter_key: NestedKey = keys.ATTRIBUTE_STEPS_LEFT,
        stage_key: NestedKey = keys.STAGE,
        morphology_key: NestedKey = keys.MORPHOLOGY,
    ) -> None:
        self.limits = StructureLimits(max_depth, max_children, root_max_children, min_remove_depth, freeze_first_child)
        self.hip = hip if hip is not None else HipTemplate()
        self.masked = bool(masked)
        self._start_checked = False
        self.mask_key = mask_key
        self.invalid_key = invalid_key
        super().__init__(
            n_steps,
            counter_key,
            other_counter_key,
            action_key,
            stage_key,
            morphology_key,
            out_keys=[counter_key, stage_key, mask_key, invalid_key],
        )

    def _stage(self, counter: torch.Tensor, other: torch.Tensor) -> torch.Tensor:
        return stage_from_counters(counter, other)

    def _action_shape(self, node_shape: torch.Size) -> tuple[int, ...]:
        return tuple(node_shape)

    def _mask(self, td: TensorDictBase) -> torch.Tensor:
        if self.masked:
            return design_ops.structure_mask(td.get(self.morphology_key), self.limits)
        return design_ops.every_choice(td.get(self.morphology_key))

    def _reset_extra(self, tensordict_reset: TensorDictBase) -> TensorDictBase:
        if not self._start_checked:  # the first reset holds every element's start body
            self._start_checked = True
            check_start_heights(self, tensordict_reset.get(self.morphology_key), getattr(self.parent, "base_env", None))
        set_owned(tensordict_reset, self.mask_key, self._mask(tensordict_reset))
        zeros = torch.zeros(tensordict_reset.batch_size, dtype=torch.int64, device=tensordict_reset.device)
        set_owned(tensordict_reset, self.invalid_key, zeros)
        return tensordict_reset

    def _edit(self, tensordict: TensorDictBase, morphology: TensorDictBase, active: torch.Tensor) -> TensorDictBase:
        action = tensordict.get(self.action_key).detach()
        edited, invalid = design_ops.apply_structure(morphology, action, self.limits, self.hip)
        total = tensordict.get(self.invalid_key, None)
        total = torch.zeros_like(invalid) if total is None else total
        set_owned(tensordict, self.invalid_key, total + torch.where(active, invalid, 0))
        return edited

    def _step_extra(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        self._carry_mask(tensordict, next_tensordict)
        total = tensordict.get(self.invalid_key, None)
        if total is None:
            total = torch.zeros(next_tensordict.batch_size, dtype=torch.int64, device=next_tensordict.device)
        set_owned(next_tensordict, self.invalid_key, total)
        return next_tensordict

    def _observation_spec_extra(self, observation_spec: Composite) -> Composite:
        node_shape = self._node_shape(observation_spec)
        device = observation_spec.device
        observation_spec[self.mask_key] = Binary(
            n=design_ops.NUM_STRUCTURE_CHOICES,
            shape=(*node_shape, design_ops.NUM_STRUCTURE_CHOICES),
            dtype=torch.bool,
            device=device,
        )
        observation_spec[self.invalid_key] = Unbounded(shape=observation_spec.shape, dtype=torch.int64, device=device)
        return observation_spec

    def transform_action_spec(self, action_spec: Composite) -> Composite:
        node_shape = self._node_shape(self._parent_observation_spec())
        action_spec[self.action_key] = Categorical(
            n=design_ops.NUM_STRUCTURE_CHOICES, shape=node_shape, dtype=torch.int64, device=action_spec.device
        )
        return action_spec


class AttributeStage(_DesignStage):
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
        n_steps: attribute steps per episode (SPEC §3: 1).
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


__all__ = ["AttributeStage", "StructureStage", "check_steps", "group_shape", "set_owned"]
