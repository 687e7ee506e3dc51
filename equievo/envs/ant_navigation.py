"""Ant Navigation (3DS-MB, paper §4.1, App. E.1; SPEC §7).

Each element starts at a random position and yaw and must reach a goal drawn at a
horizontal distance ``U(goal_distance)`` in a random direction from its root. Reaching
it (horizontal distance below ``goal_radius``) pays ``success_weight`` and draws a new
goal from the current root position. Reward terms, each also written under
``(keys.REWARD_TERMS, name)``:

* ``success``: ``success_weight`` on the step a goal is reached;
* ``distance``: ``distance_weight * (d_prev - d) / dt``, the decrease of the horizontal
  distance to the goal per second of control time (``dt = timestep * frame_skip``);
* ``control``: ``-control_weight * sum(a^2)`` over the actuated hinges;
* ``survive``: ``survive_weight`` per control step;
* ``forward``: ``forward_weight * heading . velocity`` with ``heading`` the root's x
  axis projected onto the horizontal plane (unit; zero when the x axis is vertical) and
  ``velocity`` the root's world velocity (paper Fig. 9 uses weight 5; default 0).

Goals, horizontal distances and the heading velocity come from
``equievo.envs.navigation``, shared with Humanoid Navigation.

An episode terminates when the state is non-finite or the torso height leaves
``height_bounds`` and is truncated after ``max_steps`` control steps.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import torch
from tensordict.utils import NestedKey
from torchrl.data import TensorSpec, Unbounded

from equievo import keys
from equievo.envs.base import MorphologyTaskEnv
from equievo.envs.builder import SceneOptions
from equievo.envs.morphology import Morphology
from equievo.envs.navigation import GoalProcess, heading_velocity, horizontal_distance, reward_weights
from equievo.envs.observation import BodyState


class AntNavigation(MorphologyTaskEnv):
    """Batched Ant Navigation as a TorchRL ``EnvBase`` with ``batch_size=[B]``.

    Args:
        batch_size: ``[B]``.
        morphology: ``"ant"`` (default), another preset name, a ``Morphology`` or a list
            of ``B`` of them.
        max_nodes: padded node count ``N``.
        timestep: physics timestep (s).
        frame_skip: physics substeps per control step.
        max_steps: control steps before truncation.
        success_weight: reward for reaching a goal.
        distance_weight: weight of the distance-decrease rate.
        control_weight: weight of the squared-action cost.
        survive_weight: reward per control step.
        forward_weight: weight of the heading-velocity reward.
        goal_distance: ``(low, high)`` horizontal distance of a new goal from the root.
        goal_radius: horizontal distance under which a goal counts as reached.
        height_bounds: ``(low, high)`` torso height outside which the episode terminates.
        start_height: root height at the start of control (m; the paper's code: 0.75,
            with no noise on the joints: the body is not reset after design).
        start_noise: half-width of the uniform noise on hinge positions and velocities
            (Transform2Act: 0.1, with ``start_height=0.4, start_height_noise=0.1``).
        num_threads: physics threads (``None``: all cores).
        device: device of the output tensors.
        seed: seed of the env's generator; ``None``: non-deterministic.
        **kwargs: further ``MorphologyTaskEnv`` arguments (``start_xy_range``,
            ``start_height_noise``, ``start_lift``, ``integrator``, ``scene_options``).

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
        max_nodes: int = 32,
        timestep: float = 0.003,
        frame_skip: int = 5,
        max_steps: int = 1000,
        success_weight: float = 1000.0,
        distance_weight: float = 10.0,
        control_weight: float = 0.01,
        survive_weight: float = 1.0,
        forward_weight: float = 0.0,
        goal_distance: tuple[float, float] = (3.0, 4.0),
        goal_radius: float = 0.5,
        height_bounds: tuple[float, float] = (0.28, 0.8),
        start_height: float = 0.75,
        start_noise: float = 0.0,
        num_threads: int | None = None,
        device: str | torch.device = "cpu",
        seed: int | None = None,
        **kwargs,
    ):
        self.weights = reward_weights(
            success_weight=success_weight, distance_weight=distance_weight, control_weight=control_weight,
            survive_weight=survive_weight, forward_weight=forward_weight,
        )  # fmt: skip
        self.goals = GoalProcess(goal_distance, goal_radius)
        batch = torch.Size(batch_size)
        b = batch[0] if len(batch) == 1 else 1
        self._prev_distance = torch.zeros(b)
        super().__init__(
            batch_size,
            morphology,
            max_nodes=max_nodes,
            timestep=timestep,
            frame_skip=frame_skip,
            max_steps=max_steps,
            height_bounds=height_bounds,
            start_height=start_height,
            start_noise=start_noise,
            num_threads=num_threads,
            device=device,
            seed=seed,
            **kwargs,
        )

    @property
    def goal_distance(self) -> tuple[float, float]:
        """``(low, high)`` horizontal distance of a new goal from the root (``self.goals``)."""
        return self.goals.goal_distance

    @property
    def goal_radius(self) -> float:
        """Horizontal distance under which a goal counts as reached (``self.goals``)."""
        return self.goals.goal_radius

    def _task_scene_options(self, options: SceneOptions) -> SceneOptions:
        return dataclasses.replace(options, goal_marker=True)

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

    def _task_state_specs(self) -> dict[NestedKey, TensorSpec]:
        """The target and ``keys.TARGET_DISTANCE``, the distance the next step's progress starts from."""
        return {**super()._task_state_specs(), keys.TARGET_DISTANCE: Unbounded(shape=(self.batch_size[0], 1))}

    def _task_state(self) -> dict[NestedKey, torch.Tensor]:
        return {**super()._task_state(), keys.TARGET_DISTANCE: self._prev_distance}

    def _reset_task(self, ids: torch.Tensor, state: BodyState) -> None:
        self._draw_goals(ids, state.position[ids, 0])

    def _task_rewards(self, state: BodyState, action: torch.Tensor, stepped: torch.Tensor) -> dict[str, torch.Tensor]:
        w = self.weights
        root = state.position[:, 0]
        distance = horizontal_distance(self._target, root)
        progress = (self._prev_distance - distance) / self.control_dt
        if w["forward"] != 0.0:
            forward = heading_velocity(state.rotation[:, 0], state.linear_velocity[:, 0]) * w["forward"]
        else:
            forward = torch.zeros_like(distance)
        reached = stepped & self.goals.reached(distance)
        terms = {
            "success": reached.float() * w["success"],
            "distance": progress * w["distance"],
            "control": -w["control"] * action.square().flatten(1).sum(dim=1),
            "survive": torch.full_like(distance, w["survive"]),
            "forward": forward,
        }
        self._prev_distance = torch.where(stepped, distance, self._prev_distance)
        if bool(reached.any()):
            ids = reached.nonzero().squeeze(-1)
            self._goals_reached[ids] += 1
            self._draw_goals(ids, root[ids])
        return terms


__all__ = ["AntNavigation"]
