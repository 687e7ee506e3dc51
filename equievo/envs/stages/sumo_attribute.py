"""``SumoAttributeStage``: the attribute design stage for multi-agent scenes (``keys.AGENTS``).

It is ``equievo.envs.stages.attribute.AttributeStage`` with the per-agent keys of
TorchRL's multi-agent layout as defaults: the per-agent entries live in the
``"agents"`` group of batch ``[B, M]``, and a single-agent actor run on ``td["agents"]``
reads its stage there. The design stages shape their counter and stage like the group
that holds ``counter_key`` (``equievo.envs.stages.entries.group_shape``: ``[B, M]`` here), decide the
rest-pose observation of a reset per scene (the ``[B, M]`` design mask reduced with
``any(-1)``) and read TorchRL's per-group partial reset ``keys.AGENT_RESET`` beside
``keys.RESET``; the edit, ``select_elements`` and the counter decrement are elementwise
over any batch shape. Two things differ from ``AttributeStage``: the default mode is
``"competevo"``, and ``n_steps`` must be a true int (``True`` is refused) and is checked
before the mode.

Mechanism (docs/design.md §3, per agent): on reset the counter of every agent is set
to ``n_steps`` and its stage to ATTRIBUTE, and the task env's observation of the reset
scenes is replaced by their rest pose; in the inverse pass the morphology of every
agent whose input stage is ATTRIBUTE is edited by its own ``ATTRIBUTE_ACTION`` row and
its counter decremented; the task env (``AntsSumo``) runs no physics for a scene whose
agents are not all in CONTROL and, once both agents' counters are 0, compiles the
edited pair and starts the match in the same step.

Layouts of the action (``A`` per node) are those of ``equievo.envs.morphology.design_ops``:
``mode="competevo"`` (default here, as the paper's code for sumo and humanoid): length
scale, radius scale and gear scale per hinge, ``1 + size_scale * s`` / ``1 + gear_scale * s`` (defaults
0.5 / 0.4: within +-50% / +-40% of the template) relative to the morphology at the
attribute step;
``mode="transform2act"``: bone, radius, gear with the smooth squash into bounds.
"""

from __future__ import annotations

from tensordict.utils import NestedKey

from equievo import keys
from equievo.envs.morphology.design_ops import AttributeBounds, AttributeMode
from equievo.envs.stages.attribute import AttributeStage
from equievo.envs.stages.design_stage import check_steps


class SumoAttributeStage(AttributeStage):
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
        >>> from equievo.envs.tasks.sumo.env import AntsSumo
        >>> env = TransformedEnv(AntsSumo(batch_size=[2]), SumoAttributeStage())  # doctest: +SKIP
    """

    reset_keys = (keys.RESET, keys.AGENT_RESET)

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
        check_steps(type(self).__name__, n_steps, allow_bool=False)  # before the mode, unlike AttributeStage
        super().__init__(
            n_steps,
            mode,
            bounds,
            edit_range,
            action_key=action_key,
            mask_key=mask_key,
            counter_key=counter_key,
            other_counter_key=other_counter_key,
            stage_key=stage_key,
            morphology_key=morphology_key,
        )


__all__ = ["SumoAttributeStage"]
