"""``StructureStage``: the structure design stage (add a child, remove a leaf, per node) as a TorchRL transform.

Its counter logic is ``equievo.envs.stages.design_stage.DesignStage``'s (docs/design.md §3);
the edits, rules and masks are ``equievo.envs.morphology.design_ops``'. At its first reset
it refuses a start body and rules whose grown bodies cannot start inside the task's
``healthy_z`` (``check_start_heights``, from ``grown_rest_heights``).
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Binary, Categorical, Composite, Unbounded

from equievo import keys
from equievo.envs.morphology import design_ops
from equievo.envs.morphology.design_ops import HipTemplate, StructureLimits
from equievo.envs.morphology.tree import Morphology
from equievo.envs.stages.design_stage import DesignStage
from equievo.envs.stages.entries import set_owned
from equievo.episode import Stage, stage_from_counters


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
    task's ``healthy_z`` (their episodes would end at the first control step).

    A task env starts control with the root at least ``start_lift`` above the body's rest
    height; above ``healthy_z[1]`` it terminates at once. E.g. ``AntNavigation``'s
    default body is the fixed ``ant``, whose ankles slope down: grown legs copy the slope
    and rest at about 0.95 m, above the 0.8 m bound. Tasks without ``healthy_z`` (any
    env that does not bound the root height) are not checked.

    Args:
        stage: the structure stage (its ``n_steps``, ``limits`` and ``hip``).
        morphology: the start bodies, ``[B]``.
        task: the base env (``healthy_z``, ``start_lift`` read when present), or ``None``.

    Raises:
        ValueError: naming the start body, the rules and the bound.
    """
    bounds = getattr(task, "healthy_z", None)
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
        f"with start_lift={lift} they start above {type(task).__name__}'s healthy_z[1]={high} m and their "
        f"episodes end at the first control step. Expected a design start such as morphology='four_leg' with "
        f"root_max_children=0, min_remove_depth=2 (the paper's code) or morphology='atomic' with the defaults "
        f"(equievo.envs.morphology.presets.START_STRUCTURE_RULES), or a higher healthy_z."
    )


class StructureStage(DesignStage):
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
        n_steps: structure steps per episode (paper §3.2's ``N_s``; the paper's code: 5).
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


__all__ = ["StructureStage", "check_start_heights", "grown_rest_heights"]
