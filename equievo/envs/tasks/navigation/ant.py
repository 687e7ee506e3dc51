"""Ant Navigation (3DS-MB, paper §4.1, App. E.1; docs/design.md §9).

Each element starts at a random position and yaw and must reach a goal drawn at a
horizontal distance ``U(goal_distance)`` in a random direction from its root. Reaching
it (horizontal distance below ``goal_radius``) pays ``success_reward`` and draws a new
goal from the current root position. Reward terms, each also written under
``(keys.REWARD_TERMS, name)``:

* ``success``: ``success_reward`` on the step a goal is reached;
* ``distance``: ``distance_weight * (d_prev - d) / dt``, the decrease of the horizontal
  distance to the goal per second of control time (``dt = timestep * frame_skip``);
* ``control``: ``-ctrl_cost_weight * sum(a^2)`` over the actuated hinges;
* ``survive``: ``survive_reward`` per control step;
* ``forward``: ``forward_reward_weight * heading . velocity`` with ``heading`` the root's x
  axis projected onto the horizontal plane (unit; zero when the x axis is vertical) and
  ``velocity`` the root's world velocity (paper Fig. 9 uses weight 5; default 0).
  Why the default is 0: the paper's code's reward is ``5 * forward + 10 * distance
  - 0.01 * sum(a^2) + 1``, but its ``forward`` is always 0. ``before_step`` keeps
  ``get_body_com("0")[:2]`` (``evo_ant_turn.py``), a view into MuJoCo's data taken
  without ``.copy()``, so after the physics step the "before" position has moved with
  the body and the difference is ``[0, 0]``. The forward-reward variant of Fig. 9
  (``evo_ant_turn_fr.py``) differs only by that ``.copy()``; it is ``forward_reward_weight=5``
  here. The distance term is not affected (its "before" distance is a float).

Goals, horizontal distances and the heading velocity come from
``equievo.envs.tasks.navigation.goals``, the goal bookkeeping and the task state from
``equievo.envs.tasks.navigation.task.NavigationTask``, both shared with Humanoid Navigation.

An episode terminates when the state is non-finite or the torso height leaves
``healthy_z`` and is truncated after ``max_control_steps`` control steps.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor

from equievo.envs.morphology.observation import BodyState
from equievo.envs.morphology.tree import Morphology
from equievo.envs.tasks.navigation.goals import GoalProcess, heading_velocity, horizontal_distance, reward_weights
from equievo.envs.tasks.navigation.task import NavigationTask


class AntNavigation(NavigationTask):
    """Batched Ant Navigation as a TorchRL ``EnvBase`` with ``batch_size=[B]``.

    Args:
        batch_size: ``[B]``.
        morphology: ``"ant"`` (default), another preset name, a ``Morphology`` or a list
            of ``B`` of them.
        success_reward: reward for reaching a goal.
        distance_weight: weight of the distance-decrease rate.
        ctrl_cost_weight: weight of the squared-action cost.
        survive_reward: reward per control step.
        forward_reward_weight: weight of the heading-velocity reward.
        goal_distance: ``(low, high)`` horizontal distance of a new goal from the root.
        goal_radius: horizontal distance under which a goal counts as reached.
        healthy_z: ``(low, high)`` torso height outside which the episode terminates.
        start_height: root height at the start of control (m; the paper's code: 0.75,
            with no noise on the joints: the body is not reset after design).
        init_noise: half-width of the uniform noise on hinge positions and velocities
            (Transform2Act: 0.1, with ``start_height=0.4, start_height_noise=0.1``).
        **kwargs: further ``MorphologyTaskEnv`` arguments, with its defaults:
            ``max_nodes`` (``N``, 32), ``timestep`` (0.003 s), ``frame_skip`` (5),
            ``max_control_steps`` (control steps before truncation, 1000), ``num_threads``,
            ``device``, ``seed``, ``start_xy_range``, ``start_height_noise``,
            ``start_lift``, ``integrator``, ``scene_options``.

    Example:
        >>> env = AntNavigation(batch_size=[2], seed=0)
        >>> td = env.rollout(3)
        >>> td["next", "reward"].shape
        torch.Size([2, 3, 1])
    """

    reward_terms = ("success", "distance", "control", "survive", "forward")

    def __init__(
        self,
        batch_size: Sequence[int] | torch.Size = (1,),
        morphology: str | Morphology | Sequence[Morphology | str] = "ant",
        *,
        success_reward: float = 1000.0,
        distance_weight: float = 10.0,
        ctrl_cost_weight: float = 0.01,
        survive_reward: float = 1.0,
        forward_reward_weight: float = 0.0,
        goal_distance: tuple[float, float] = (3.0, 4.0),
        goal_radius: float = 0.5,
        healthy_z: tuple[float, float] = (0.28, 0.8),
        start_height: float = 0.75,
        init_noise: float = 0.0,
        **kwargs,
    ):
        weights = reward_weights(
            {
                "success": ("success_reward", success_reward),
                "distance": ("distance_weight", distance_weight),
                "control": ("ctrl_cost_weight", ctrl_cost_weight),
                "survive": ("survive_reward", survive_reward),
                "forward": ("forward_reward_weight", forward_reward_weight),
            }
        )
        super().__init__(
            batch_size,
            morphology,
            weights=weights,
            goals=GoalProcess(goal_distance, goal_radius),
            healthy_z=healthy_z,
            start_height=start_height,
            init_noise=init_noise,
            **kwargs,
        )

    def _draw_goals(self, ids: torch.Tensor, root: torch.Tensor) -> None:
        """Draws new goals for elements ``ids`` around their root positions ``root [k, 3]``."""
        self._target[ids] = self.goals.sample(root, self._rng)
        self._on_target_changed(ids.tolist())

    def _on_target_changed(self, ids: Sequence[int]) -> None:
        """Moves the goal markers and restarts the distance measure of elements ``ids``.

        The previous distance must follow the target and the root (``env.set_state``), or
        the next step pays for a jump it did not make. It is measured from the root in
        ``qpos`` (float64, exact for the free root), so it holds whether or not
        kinematics were refreshed after ``set_state`` moved the body.
        """
        super()._on_target_changed(ids)
        for i in ids:
            data, index = self._physics.datas[i], self._physics.indices[i]
            adr = index.root_qpos_adr
            root = torch.as_tensor(data.qpos[adr : adr + 2])
            self._prev_distance[i] = float(horizontal_distance(self._target[i], root))

    def _navigation_terms(
        self, state: BodyState, action: Tensor, stepped: Tensor, distance: Tensor, reached: Tensor
    ) -> dict[str, Tensor]:
        w = self.weights
        progress = (self._prev_distance - distance) / self.control_dt
        if w["forward"] != 0.0:
            forward = heading_velocity(state.rotation[:, 0], state.linear_velocity[:, 0]) * w["forward"]
        else:
            forward = torch.zeros_like(distance)
        return {
            "success": reached.float() * w["success"],
            "distance": progress * w["distance"],
            "control": -w["control"] * action.square().flatten(1).sum(dim=1),
            "survive": torch.full_like(distance, w["survive"]),
            "forward": forward,
        }


__all__ = ["AntNavigation"]
