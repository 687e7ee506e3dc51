"""Per-episode state of a task env that travels in the TensorDict (docs/design.md §4).

``TaskState`` is a mixin of ``MorphologyTaskEnv`` (``equievo.envs.tasks.task_env``). What a task
keeps from one step to the next, its task state under ``keys.TASK`` (default the world
target ``keys.TARGET``; a task adds entries by extending ``_task_state_specs`` and
``_task_state``) and the episode counters ``keys.CONTROL_STEPS`` and
``keys.GOALS_REACHED``, is declared in the observation and the state spec, written in
every output and read back from every step's input (``_load_carried_state``), as
TorchRL's own envs keep their state. The env's attributes are copies of the last
output, used only where the input lacks an entry. ``set_state`` places a body
explicitly (tests, demos) and returns the observation that carries the new state.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import TensorSpec, Unbounded

from equievo import keys


class TaskState:
    """The carried per-episode state of a ``MorphologyTaskEnv`` (mixin; see the module docstring)."""

    def _task_state_specs(self) -> dict[NestedKey, TensorSpec]:
        """Specs of the per-episode task state under ``keys.TASK`` (default: the target)."""
        return {keys.TARGET: Unbounded(shape=(self.batch_size[0], 3), dtype=torch.float32)}

    def _task_state(self) -> dict[NestedKey, torch.Tensor]:
        """The env's copies of the ``_task_state_specs`` entries (``[B, ...]``, same numel)."""
        return {keys.TARGET: self._target}

    def _carried_state(self) -> dict[NestedKey, torch.Tensor]:
        """Every entry the step input carries back: the task state and the episode counters."""
        return {**self._task_state(), keys.CONTROL_STEPS: self._steps, keys.GOALS_REACHED: self._goals_reached}

    def _load_carried_state(self, tensordict: TensorDictBase) -> None:
        """Reads the carried state back from a step's input into the env's copies.

        Raises:
            ValueError: an entry of the wrong size (names the key and both shapes).
        """
        for key, copy in self._carried_state().items():
            value = tensordict.get(key, None)
            if value is None:
                continue
            if value.numel() != copy.numel():
                expected = list(self.state_spec[key].shape)
                raise ValueError(f"{key}: expected shape {expected}, got {list(value.shape)}")
            value = value.detach().reshape(copy.shape).cpu()
            if key == keys.TARGET:
                moved = (value != copy).any(-1).nonzero().squeeze(-1).tolist()
                copy.copy_(value)
                self._move_goal_markers(moved)
            else:
                copy.copy_(value)

    def set_state(
        self,
        index: int,
        root_position: Sequence[float],
        root_quaternion: Sequence[float],
        joint_position: np.ndarray | None = None,
        target: Sequence[float] | None = None,
    ) -> TensorDict:
        """Sets element ``index``'s physics state explicitly (tests, demos) and returns the observation.

        The task state that depends on the body and the target (the navigation tasks'
        ``keys.TARGET_DISTANCE``) is recomputed, so the next step's reward measures
        progress from this state. The returned observation carries it: step with that
        TensorDict (a TensorDict observed before this call carries a distance from the
        old body state, which the navigation tasks refuse with a ``ValueError``).

        Args:
            index: batch element.
            root_position: root xyz (world).
            root_quaternion: root orientation, wxyz.
            joint_position: ``[N, 3]`` hinge angles (padding ignored); ``None``: zeros.
            target: world target position; ``None``: unchanged.

        Returns:
            The observation TensorDict of the whole batch.
        """
        data, idx = self._physics.datas[index], self._physics.indices[index]
        adr = idx.root_qpos_adr
        data.qpos[adr : adr + 3] = np.asarray(root_position, dtype=np.float64)
        data.qpos[adr + 3 : adr + 7] = np.asarray(root_quaternion, dtype=np.float64)
        data.qvel[:] = 0.0
        valid = idx.qpos_adr >= 0
        data.qpos[idx.qpos_adr[valid]] = 0.0 if joint_position is None else np.asarray(joint_position)[valid]
        if target is not None:
            self._target[index] = torch.as_tensor(target, dtype=torch.float32)
        self._physics.forward([index])
        self._on_target_changed([index])
        return self.observe()

    def _on_target_changed(self, ids: Sequence[int]) -> None:
        """Called after the targets or root positions of elements ``ids`` changed.

        Moves their goal markers to their targets (rendering only); a task that keeps
        state derived from the target (a previous distance) extends it.
        """
        self._move_goal_markers(ids)

    def _move_goal_markers(self, ids: Sequence[int]) -> None:
        """Moves the goal markers of elements ``ids`` to their targets (rendering only)."""
        for i in ids:
            mocap = int(self._goal_mocap[i])
            if mocap >= 0:
                goal = self._target[i].tolist()
                self._physics.datas[i].mocap_pos[mocap] = (goal[0], goal[1], self.scene_options.goal_size)


__all__ = ["TaskState"]
