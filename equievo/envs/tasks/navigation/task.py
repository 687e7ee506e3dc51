"""``NavigationTask``: the goal-reaching part shared by Ant and Humanoid Navigation (paper §4.1, App. E.1).

Both tasks put a goal marker in the scene, draw a goal around the root at every control
start (``navigation.GoalProcess``), pay for reaching it and then draw the next one from
the current root, and measure progress as the decrease of the horizontal distance to
the goal. The distance the next step's progress starts from is task state
(``keys.TARGET_DISTANCE``, carried in the TensorDict beside ``keys.TARGET``).

A task subclass checks its arguments, hands ``weights`` (``navigation.reward_weights``)
and ``goals`` to the constructor, and provides:

* ``_navigation_terms(state, action, stepped, distance, reached)``: its reward terms,
  given the new horizontal distance ``[B]`` and the ``[B]`` mask of goals reached (the
  previous distance is still ``_prev_distance``);
* ``_draw_goals(ids, root)``: draws new goals for elements ``ids`` around ``root [k, 3]``
  and restarts their distance measure;
* ``_on_target_changed(ids)`` (``MorphologyTaskEnv``'s hook): restarts the distance measure after
  ``set_state`` or a carried target moved a body or a goal.

How the two tasks measure a restarted distance differs (Ant in float64 from the root in
``qpos``, Humanoid in float32 from the gathered root), so those two hooks stay theirs.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torch import Tensor
from torchrl.data import TensorSpec, Unbounded

from equievo import keys
from equievo.envs.morphology.observation import BodyState
from equievo.envs.morphology.tree import Morphology
from equievo.envs.scene.builder import SceneOptions
from equievo.envs.tasks.navigation.goals import GoalProcess, horizontal_distance
from equievo.envs.tasks.task_env import MorphologyTaskEnv
from equievo.episode import Stage

#: Metres by which a carried ``keys.TARGET_DISTANCE`` may differ from the distance of the
#: body's root to the carried target (float32 rounding is ~1e-6 m at 10 m).
TARGET_DISTANCE_ATOL = 1e-4


class NavigationTask(MorphologyTaskEnv):
    """Goal navigation on ``MorphologyTaskEnv`` (base class; see the module docstring).

    Args:
        batch_size: ``[B]``.
        morphology: a preset name, a ``Morphology`` or a list of ``B`` of them.
        weights: the checked reward weights ``{term: weight}``.
        goals: where goals appear and when they count as reached.
        **kwargs: further ``MorphologyTaskEnv`` arguments.
    """

    def __init__(
        self,
        batch_size: Sequence[int] | torch.Size,
        morphology: str | Morphology | Sequence[Morphology | str],
        *,
        weights: dict[str, float],
        goals: GoalProcess,
        **kwargs,
    ):
        self.weights = weights
        self.goals = goals
        batch = torch.Size(batch_size)
        self._prev_distance = torch.zeros(batch[0] if len(batch) == 1 else 1)
        super().__init__(batch_size, morphology, **kwargs)

    @property
    def goal_distance(self) -> tuple[float, float]:
        """``(low, high)`` horizontal distance of a new goal from the root (``self.goals``)."""
        return self.goals.goal_distance

    @property
    def goal_radius(self) -> float:
        """Horizontal distance under which a goal counts as reached (``self.goals``)."""
        return self.goals.goal_radius

    # ------------------------------------------------------------------ hooks
    def _navigation_terms(
        self, state: BodyState, action: Tensor, stepped: Tensor, distance: Tensor, reached: Tensor
    ) -> dict[str, Tensor]:
        """The task's reward terms ``{name: [B]}`` (see the module docstring)."""
        raise NotImplementedError

    def _draw_goals(self, ids: torch.Tensor, root: torch.Tensor) -> None:
        """Draws new goals for elements ``ids`` around their root positions ``root [k, 3]``."""
        raise NotImplementedError

    # ------------------------------------------------------------------ MorphologyTaskEnv hooks
    def _task_scene_options(self, options: SceneOptions) -> SceneOptions:
        return dataclasses.replace(options, goal_marker=True)

    def _task_state_specs(self) -> dict[NestedKey, TensorSpec]:
        """The target and ``keys.TARGET_DISTANCE``, the distance the next step's progress starts from."""
        return {**super()._task_state_specs(), keys.TARGET_DISTANCE: Unbounded(shape=(self.batch_size[0], 1))}

    def _task_state(self) -> dict[NestedKey, torch.Tensor]:
        return {**super()._task_state(), keys.TARGET_DISTANCE: self._prev_distance}

    def _load_carried_state(self, tensordict: TensorDictBase) -> None:
        """Reads the carried state back, then refuses a distance that is not the one from
        the body to the target the step uses (:meth:`_check_target_distance`)."""
        super()._load_carried_state(tensordict)
        self._check_target_distance(tensordict)

    def _check_target_distance(self, tensordict: TensorDictBase) -> None:
        """Refuses a carried ``keys.TARGET_DISTANCE`` that is not the horizontal distance from
        the body's root (in the physics now) to the carried ``keys.TARGET``.

        The next step's progress is that distance minus the new one, so a goal edited
        without its distance, or a TensorDict observed before ``set_state`` moved the
        body, would pay for a jump the body never made (docs/design.md §4). Checked for
        the elements in the control stage with a finite root; tolerance
        :data:`TARGET_DISTANCE_ATOL` (float32 rounding of the carried value is far below it).

        Raises:
            ValueError: naming the key, the element, the carried and the true distance.
        """
        b = self.batch_size[0]
        stage = tensordict.get(keys.STAGE, None)
        stage = self._stage if stage is None else stage.reshape(b).cpu()
        ids = (stage == int(Stage.CONTROL)).nonzero().squeeze(-1).tolist()
        if not ids:
            return
        datas, indices = self._physics.datas, self._physics.indices
        roots = np.array([datas[i].qpos[indices[i].root_qpos_adr : indices[i].root_qpos_adr + 2] for i in ids])
        true = np.linalg.norm(self._target[ids, :2].double().numpy() - roots, axis=-1)
        carried = self._prev_distance[ids].double().numpy()
        bad = np.isfinite(true) & ~(np.abs(carried - true) <= TARGET_DISTANCE_ATOL)
        if bad.any():
            k = int(bad.nonzero()[0][0])
            i = ids[k]
            raise ValueError(
                f"{keys.TARGET_DISTANCE}: element {i} carries {carried[k]:.6g}, but its root is {true[k]:.6g} from "
                f"its {keys.TARGET} {self._target[i].tolist()}: the pair does not match the body (a goal edited "
                "without its distance, or a TensorDict observed before set_state). Step with the TensorDict "
                "set_state returned, or set both entries (the distance horizontal, root to target)."
            )

    def _reset_task(self, ids: torch.Tensor, state: BodyState) -> None:
        self._draw_goals(ids, state.position[ids, 0])

    def _task_rewards(self, state: BodyState, action: torch.Tensor, stepped: torch.Tensor) -> dict[str, torch.Tensor]:
        """The task's terms; then the distance measure advances and reached goals are counted and redrawn."""
        root = state.position[:, 0]
        distance = horizontal_distance(self._target, root)
        reached = stepped & self.goals.reached(distance)
        terms = self._navigation_terms(state, action, stepped, distance, reached)
        self._prev_distance = torch.where(stepped, distance, self._prev_distance)
        if bool(reached.any()):
            ids = reached.nonzero().squeeze(-1)
            self._goals_reached[ids] += 1
            self._draw_goals(ids, root[ids])
        return terms


__all__ = ["NavigationTask"]
