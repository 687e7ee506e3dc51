"""``BatchedSceneEnv``: what the batched MuJoCo task envs share, however many agents a scene holds.

``MorphologyTaskEnv`` (``equievo.envs.tasks.task_env``, one agent per scene) and ``AntsSumo``
(``equievo.envs.tasks.sumo.env``, two) both step ``B`` independent MuJoCo scenes with one
``BatchedPhysics``, draw from a ``torch.Generator`` they own, rebuild the model of a
scene whose design episode ends, observe without stepping and render a scene
offscreen. This base holds those parts; ``mask_control`` and ``end_reasons`` are the
shared pieces of their ``_step``. The constructor keeps the common settings and creates the generator ``_rng``; a
subclass checks its arguments first, then sets ``_physics``, ``_renderer``,
``_morph`` (``[B, ...]`` morphology TensorDict), ``_stage``, ``_structure_left`` and
``_attribute_left`` (``[B]``, or ``[B, M]`` per agent) and ``reward_terms``, and provides
the hooks:

* ``_adopt_design(i, row)``: compiles scene ``i``'s morphology ``row`` and gives the
  model to the physics (raises ``MorphologyError`` or ``ValueError`` if it does not compile);
* ``_start_control(ids)``: draws the start states of scenes ``ids`` and resets their episode;
* ``_state()``: the gathered physics state (non-finite scenes zeroed) and the ``[B]`` finite mask;
* ``_output(state, rest)``: the output TensorDict (``rest``: ``[B]`` scenes observed in
  their rest pose, or ``None``);
* ``_default_camera(index)``: the camera of ``render(camera=None)``.
"""

from __future__ import annotations

import logging

import mujoco
import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.envs import EnvBase

from equievo import keys
from equievo.envs.morphology.tree import MorphologyError
from equievo.episode import EndReason, Stage
from equievo.keys import leaf

logger = logging.getLogger(__name__)


def mask_control(
    action: torch.Tensor, joint_mask: torch.Tensor, control: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The controls a step applies, and which scenes step.

    Args:
        action: ``[B, ..., 3]`` float32 action (one row of 3 per node and agent).
        joint_mask: bool mask of the real hinges, ``action``'s shape.
        control: ``[B]`` bool, scenes in CONTROL.

    Returns:
        ``(ctrl, bad_action, stepped)``: the action zeroed on padding and non-finite
        entries and clamped to ``[-1, 1]``; ``[B]`` scenes in CONTROL whose action on a
        real hinge is not finite; ``[B]`` scenes in CONTROL that step.
    """
    masked = torch.where(joint_mask, action, 0.0)
    finite_action = torch.isfinite(masked)
    bad_action = control & ~finite_action.flatten(1).all(dim=1)
    stepped = control & ~bad_action
    ctrl = torch.where(finite_action, masked, 0.0).clamp_(-1.0, 1.0)
    return ctrl, bad_action, stepped


def end_reasons(
    truncated: torch.Tensor,
    task_end: torch.Tensor,
    task_reason: torch.Tensor | int,
    non_finite: torch.Tensor,
    bad_action: torch.Tensor,
    compile_failed: torch.Tensor | None = None,
) -> torch.Tensor:
    """``[B]`` int64 ``EndReason`` of a step, the later causes winning over the earlier ones.

    Args:
        truncated: ``[B]`` the step limit ended the episode.
        task_end: ``[B]`` the task ended it (``task_reason``: why, per scene or one value).
        task_reason: ``EndReason`` of ``task_end``.
        non_finite: ``[B]`` the physics state became non-finite.
        bad_action: ``[B]`` the action was not finite.
        compile_failed: ``[B]`` the designed morphology did not compile; ``None``: nowhere.
    """
    reason = torch.where(truncated, int(EndReason.TRUNCATED), 0)
    reason = torch.where(task_end, task_reason, reason)
    reason = torch.where(non_finite, int(EndReason.NON_FINITE_STATE), reason)
    reason = torch.where(bad_action, int(EndReason.NON_FINITE_ACTION), reason)
    if compile_failed is not None:
        reason = torch.where(compile_failed, int(EndReason.COMPILE_FAILED), reason)
    return reason


class BatchedSceneEnv(EnvBase):
    """Shared machinery of the batched MuJoCo task envs (base class; see the module docstring)."""

    _has_frame_skip = True  # substeps run natively in C: no FrameSkipTransform
    _scene_name = "element"
    """How log messages name a batch entry."""

    def __init__(
        self,
        batch_size: torch.Size,
        *,
        max_nodes: int,
        timestep: float,
        frame_skip: int,
        max_control_steps: int,
        device: str | torch.device,
        seed: int | None,
    ):
        """Sets the settings every task keeps and the env's generator (arguments checked by the subclass).

        Args:
            batch_size: ``[B]``.
            max_nodes: padded node count ``N`` (per agent).
            timestep: physics timestep (s).
            frame_skip: physics substeps per control step.
            max_control_steps: control steps before the episode ends.
            device: device of the output tensors (physics runs on the CPU).
            seed: seed of the env's ``torch.Generator``; ``None``: non-deterministic.
        """
        super().__init__(device=device, batch_size=batch_size)
        self.max_nodes = max_nodes
        self.frame_skip = frame_skip
        self.max_control_steps = max_control_steps
        self.control_dt = timestep * frame_skip
        self._rng = torch.Generator()
        self._set_seed(seed)

    # ------------------------------------------------------------------ hooks
    def _adopt_design(self, i: int, row: TensorDictBase) -> None:
        """Compiles scene ``i``'s morphology ``row`` and gives its model to the physics."""
        raise NotImplementedError

    def _start_control(self, ids: list[int]):
        """Draws the start states of scenes ``ids`` (models adopted) and resets their episode."""
        raise NotImplementedError

    def _state(self):
        """The gathered physics state (non-finite scenes zeroed) and its ``[B]`` finite mask."""
        raise NotImplementedError

    def _output(self, state, rest: torch.Tensor | None) -> TensorDict:
        """The output TensorDict of the whole batch (``rest``: scenes observed in their rest pose)."""
        raise NotImplementedError

    def _default_camera(self, index: int) -> int | mujoco.MjvCamera:
        """The camera ``render`` uses for scene ``index`` when none is given."""
        raise NotImplementedError

    # ------------------------------------------------------------------ shared steps
    def _set_seed(self, seed: int | None) -> None:
        if seed is None:
            self._rng.seed()
        else:
            self._rng.manual_seed(int(seed))

    def _rebuild(self, ids: list[int]) -> torch.Tensor:
        """Compiles the current morphology of scenes ``ids`` and starts their control episode.

        Returns:
            ``[B]`` bool, scenes whose morphology failed to compile.
        """
        failed = torch.zeros(self.batch_size[0], dtype=torch.bool)
        started = []
        for i in ids:
            try:
                self._adopt_design(i, self._morph[i])
            except (MorphologyError, ValueError) as error:
                name = self._scene_name
                logger.warning("%s %d: morphology failed to compile, ending its episode: %s", name, i, error)
                failed[i] = True
                continue
            started.append(i)
        if started:
            self._start_control(started)
        return failed

    def _term_entries(self, terms: dict[str, torch.Tensor] | None) -> dict[str, torch.Tensor]:
        """The ``keys.REWARD_TERMS`` entries, ``[*stage shape, 1]`` each (zeros at reset: ``terms=None``)."""
        if terms is None:
            zeros = torch.zeros(*self._stage.shape, 1)
            return {name: zeros for name in self.reward_terms}
        return {name: terms[name].unsqueeze(-1) for name in self.reward_terms}

    def _design_entries(self) -> dict[str, torch.Tensor]:
        """The ``keys.DESIGN`` entries: copies of the stage and the design counters."""
        return {
            leaf(keys.STAGE): self._stage.clone(),
            leaf(keys.STRUCTURE_STEPS_LEFT): self._structure_left.clone(),
            leaf(keys.ATTRIBUTE_STEPS_LEFT): self._attribute_left.clone(),
        }

    def _design_scenes(self) -> torch.Tensor:
        """``[B]`` bool, scenes with an agent not in CONTROL."""
        return (self._stage != int(Stage.CONTROL)).view(self.batch_size[0], -1).any(-1)

    # ------------------------------------------------------------------ user helpers
    def observe(self, rest_pose: torch.Tensor | None = None) -> TensorDict:
        """The current observation of the whole batch, without stepping.

        Args:
            rest_pose: ``[B]`` bool, scenes whose agents are observed in the rest pose of
                their current morphology (design stages, no task entries); ``None``: the
                stage decides (scenes with an agent not in CONTROL observe the rest pose).

        Returns:
            The observation entries (as at reset: reward terms 0, no reward or done).
        """
        if rest_pose is None:
            rest_pose = self._design_scenes()
        rest_pose = rest_pose.reshape(self.batch_size[0]).cpu().bool()
        return self._output(self._state()[0], rest_pose if bool(rest_pose.any()) else None)

    @property
    def generator(self) -> torch.Generator:
        """The env's own random generator (start states, goals, radii); save ``get_state()`` to resume."""
        return self._rng

    def render(
        self,
        index: int = 0,
        width: int = 320,
        height: int = 240,
        camera: int | str | mujoco.MjvCamera | None = None,
    ) -> np.ndarray:
        """Renders scene ``index`` offscreen (``MUJOCO_GL=egl``) to ``uint8 [height, width, 3]``.

        Args:
            index: batch element.
            width: image width (at most ``scene_options.offscreen_size[0]``).
            height: image height.
            camera: camera id or name (``"agent0/track"``...), an ``MjvCamera``, or ``None``
                for the task's view: the agent's tracking camera (one agent per scene) or
                ``arena_camera()`` (Ants Sumo).
        """
        if not 0 <= index < self.batch_size[0]:
            raise ValueError(f"render argument 'index': expected 0 <= index < {self.batch_size[0]}, got {index}")
        model, data = self._physics.models[index], self._physics.datas[index]
        if camera is None:
            camera = self._default_camera(index)
        return self._renderer.render(model, data, width=width, height=height, camera=camera)

    def close(self, *, raise_if_closed: bool = True) -> None:
        """Closes the renderers and the physics thread pool."""
        self._renderer.close()
        self._physics.close()
        super().close(raise_if_closed=raise_if_closed)


__all__ = ["BatchedSceneEnv", "end_reasons", "mask_control"]
