"""Humanoid Navigation (3DS-MB, paper §4.1, App. E.1; docs/design.md §9).

The ``gym_humanoid`` preset (the paper's code's body, ``equievo.envs.morphology.gym_humanoid``: limb
density 1000 kg/m^3, motors limited to ``ctrl_range`` 0.4, hinge damping 5 and armature
0.01) starts at a random position and yaw and must reach goals from the navigation goal
process (``equievo.envs.tasks.navigation.goals``: a goal at horizontal distance ``U(3, 4)`` in a
random direction, reached within 0.5 m, then a new one). Reward terms, each also written
under ``(keys.REWARD_TERMS, name)``:

* ``success``: ``success_reward`` on the step a goal is reached;
* ``forward``: ``forward_reward_weight * heading . velocity * dt / rate_dt``, heading the root's
  x axis made horizontal and unit, velocity the root's world velocity;
* ``distance``: ``distance_weight * (d_prev - d) / rate_dt``, the decrease of the
  horizontal goal distance over the control step (``dt = timestep * frame_skip``).
  ``rate_dt`` is ``time_base``'s: ``"timestep"`` (the default, the paper's code, its
  ``dev_humanoid.py`` divides both displacements by ``model.opt.timestep``, 0.003 s,
  although a control step lasts 5 of them: effective weights 6.25 and 5 per m/s) or
  ``"control"`` (``dt``, 0.015 s: a rate per second, 5x weaker terms; equievo before
  issue 18);
* ``control``: ``-ctrl_cost_weight * sum(a^2)`` over the actuated hinges;
* ``contact``: ``-min(contact_cost_weight * sum_b ||c_b||^2, contact_cost_max)`` with
  ``c_b`` the 6-vector ``cfrc_ext`` (torque, force) of each of the agent's bodies. The
  squared norm of each 6-vector is invariant under rotations of the scene (its two
  3-vectors rotate together); an element-wise ``abs`` or ``clip`` of the components, as
  old gym humanoids did, is not;
* ``survive``: ``survive_reward`` per control step.

MuJoCo computes ``cfrc_ext`` only in ``mj_rnePostConstraint``, which ``mj_step`` skips
without force sensors; this env calls it on every stepped element after the physics
step (after ``BatchedPhysics`` refreshed kinematics and velocities), so the forces are
those of the last substep's constraint solve, moved to the refreshed subtree centres
of mass. It is one extra RNE pass per element and control step, run serially in Python.

An episode terminates when the state is non-finite or the root (the torso of the
default ``gym_humanoid``, the pelvis of the older ``humanoid``) height leaves
``healthy_z`` and is truncated after ``max_control_steps`` control steps. The control start
is the base env's rule: the root at ``max(start_height, max(rest height,
healthy_z[0]) + start_lift)`` (``task=humanoid_navigation`` passes
``start_height=0``: the body stands on its rest pose, feet on the floor, raised by
``start_lift``), with ``U(-init_noise, init_noise)`` on hinge positions and velocities.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import mujoco
import numpy as np
import torch
from torch import Tensor

from equievo.envs.morphology.gym_humanoid import (
    GYM_HUMANOID_CTRL_RANGE,
    GYM_HUMANOID_JOINT_ARMATURE,
    GYM_HUMANOID_JOINT_DAMPING,
)
from equievo.envs.morphology.observation import BodyState
from equievo.envs.morphology.tree import Morphology
from equievo.envs.scene.builder import SceneOptions
from equievo.envs.tasks.navigation.goals import GoalProcess, heading_velocity, horizontal_distance, reward_weights
from equievo.envs.tasks.navigation.task import NavigationTask

TIME_BASES = ("timestep", "control")
"""``time_base`` values: what the forward and distance terms divide a step's displacement by."""

HUMANOID_DENSITY = 1000.0
"""Limb density of the ``humanoid`` preset (kg/m^3; about 70 kg, the preset's docstring)."""


def contact_cost(cfrc_ext: torch.Tensor, weight: float, cap: float) -> torch.Tensor:
    """``min(weight * sum ||c||^2, cap)`` over the last two dimensions of ``cfrc_ext``.

    Args:
        cfrc_ext: ``[..., K, 6]`` external forces of ``K`` bodies (padding rows zero).
        weight: factor on the summed squared norms.
        cap: upper bound of the cost.

    Returns:
        ``[...]`` non-negative cost, invariant under rotations applied to both 3-vector
        halves of every row.
    """
    return (weight * cfrc_ext.square().sum(dim=(-1, -2))).clamp_max(cap)


class HumanoidNavigation(NavigationTask):
    """Batched Humanoid Navigation as a TorchRL ``EnvBase`` with ``batch_size=[B]``.

    Args:
        batch_size: ``[B]``.
        morphology: ``"gym_humanoid"`` (default, 18 nodes), another preset name (the older
            ``"humanoid"``: use it with ``ctrl_range=None``, ``joint_damping=1``,
            ``joint_armature=1``, its old scene), a ``Morphology`` or a list of ``B`` of them.
        success_reward: reward for reaching a goal.
        forward_reward_weight: weight of ``heading . velocity``.
        distance_weight: weight of the distance-decrease rate.
        ctrl_cost_weight: weight of the squared-action cost.
        contact_cost_weight: weight of the summed squared external contact forces.
        contact_cost_max: cap of the contact cost.
        survive_reward: reward per control step.
        goal_distance: ``(low, high)`` horizontal distance of a new goal from the root.
        goal_radius: horizontal distance under which a goal counts as reached.
        healthy_z: ``(low, high)`` root height outside which the episode terminates.
        init_noise: half-width of the uniform noise on hinge positions and velocities
            (gymnasium's Humanoid: 0.01).
        density: limb density (kg/m^3); wins over ``scene_options.density``.
        time_base: ``"timestep"`` (the paper's code) or ``"control"``: what the forward
            and distance terms divide the step's displacement by (module docstring).
        ctrl_range: motor ``ctrlrange`` half-width (``None``: no limit beyond the env's
            ``[-1, 1]``); wins over ``scene_options.ctrl_range``.
        joint_damping: damping of every hinge; wins over ``scene_options``.
        joint_armature: armature of every hinge; wins over ``scene_options``.
        scene_options: further scene settings (``timestep``, ``integrator``,
            ``density``, ``ctrl_range``, ``joint_damping`` and ``joint_armature`` above win).
        **kwargs: further ``MorphologyTaskEnv`` arguments, with its defaults:
            ``max_nodes`` (``N``, 32), ``timestep`` (the paper's code: 0.003 s), ``frame_skip``
            (the paper's code: 5), ``max_control_steps`` (control steps before truncation, 1000),
            ``start_lift`` (height added to the rest height, feet on the floor, at the
            start: 0.02), ``num_threads``, ``device``, ``seed``, ``start_xy_range``,
            ``integrator``.

    Example:
        >>> env = HumanoidNavigation(batch_size=[2], seed=0)
        >>> td = env.rollout(3)
        >>> td["next", "reward_terms", "contact"].shape
        torch.Size([2, 3, 1])
    """

    reward_terms = ("success", "forward", "distance", "control", "contact", "survive")

    def __init__(
        self,
        batch_size: Sequence[int] | torch.Size = (1,),
        morphology: str | Morphology | Sequence[Morphology | str] = "gym_humanoid",
        *,
        success_reward: float = 1000.0,
        forward_reward_weight: float = 1.25,
        distance_weight: float = 1.0,
        ctrl_cost_weight: float = 0.1,
        contact_cost_weight: float = 0.5e-6,
        contact_cost_max: float = 10.0,
        survive_reward: float = 5.0,
        goal_distance: tuple[float, float] = (3.0, 4.0),
        goal_radius: float = 0.5,
        healthy_z: tuple[float, float] = (1.0, 2.0),
        init_noise: float = 0.01,
        density: float = HUMANOID_DENSITY,
        time_base: str = "timestep",
        ctrl_range: float | None = GYM_HUMANOID_CTRL_RANGE,
        joint_damping: float = GYM_HUMANOID_JOINT_DAMPING,
        joint_armature: float = GYM_HUMANOID_JOINT_ARMATURE,
        scene_options: SceneOptions | None = None,
        **kwargs,
    ):
        weights = reward_weights(
            {
                "success": ("success_reward", success_reward),
                "forward": ("forward_reward_weight", forward_reward_weight),
                "distance": ("distance_weight", distance_weight),
                "control": ("ctrl_cost_weight", ctrl_cost_weight),
                "contact": ("contact_cost_weight", contact_cost_weight),
                "survive": ("survive_reward", survive_reward),
            }
        )
        if not (math.isfinite(contact_cost_max) and contact_cost_max >= 0):
            raise ValueError(f"argument 'contact_cost_max': expected a finite value >= 0, got {contact_cost_max!r}")
        self.contact_cost_max = float(contact_cost_max)
        if time_base not in TIME_BASES:
            raise ValueError(f"argument 'time_base': expected one of {list(TIME_BASES)}, got {time_base!r}")
        self.time_base = time_base
        goals = GoalProcess(goal_distance, goal_radius)
        options = scene_options if scene_options is not None else SceneOptions()
        options = dataclasses.replace(
            options,
            density=float(density),
            ctrl_range=None if ctrl_range is None else float(ctrl_range),
            joint_damping=float(joint_damping),
            joint_armature=float(joint_armature),
        )  # SceneOptions checks the values
        super().__init__(
            batch_size,
            morphology,
            weights=weights,
            goals=goals,
            healthy_z=healthy_z,
            init_noise=init_noise,
            scene_options=options,
            **kwargs,
        )

    # ------------------------------------------------------------------ hooks
    def _navigation_terms(
        self, state: BodyState, action: Tensor, stepped: Tensor, distance: Tensor, reached: Tensor
    ) -> dict[str, Tensor]:
        w = self.weights
        rate_dt = self.scene_options.timestep if self.time_base == "timestep" else self.control_dt
        speed = heading_velocity(state.rotation[:, 0], state.linear_velocity[:, 0])
        return {
            "success": reached.float() * w["success"],
            "forward": w["forward"] * speed * (self.control_dt / rate_dt),
            "distance": w["distance"] * (self._prev_distance - distance) / rate_dt,
            "control": -w["control"] * action.square().flatten(1).sum(dim=1),
            "contact": self._contact_term(stepped),
            "survive": torch.full_like(distance, w["survive"]),
        }

    def _on_target_changed(self, ids: Sequence[int]) -> None:
        """Moves the goal markers and restarts the distance measure of elements ``ids``.

        Reads the root position from ``qpos`` (exact for the free root), so it holds
        whether or not kinematics were refreshed after ``set_state`` moved the body.
        """
        super()._on_target_changed(ids)
        for i in ids:
            data, index = self._physics.datas[i], self._physics.indices[i]
            adr = index.root_qpos_adr
            root = torch.as_tensor(data.qpos[adr : adr + 2]).float()
            self._prev_distance[i] = horizontal_distance(self._target[i], root)

    # ------------------------------------------------------------------ helpers
    def _draw_goals(self, ids: torch.Tensor, root: torch.Tensor) -> None:
        """Draws new goals for elements ``ids`` around their root positions ``root [k, 3]``."""
        self._target[ids] = self.goals.sample(root, self._rng)
        self._prev_distance[ids] = horizontal_distance(self._target[ids], root)
        super()._on_target_changed(ids.tolist())

    def _contact_term(self, stepped: torch.Tensor) -> torch.Tensor:
        """``-min(w ||cfrc_ext||^2, cap)`` per element; no RNE pass when the weight is 0."""
        if self.weights["contact"] == 0.0:
            return torch.zeros(stepped.shape[0])
        forces = self.external_forces(stepped)
        return -contact_cost(forces, self.weights["contact"], self.contact_cost_max).float()

    def external_forces(self, active: torch.Tensor | None = None) -> torch.Tensor:
        """``cfrc_ext`` of every node's body after ``mj_rnePostConstraint``.

        Args:
            active: ``[B]`` bool, elements to compute (others stay zero); ``None``: all.

        Returns:
            ``[B, N, 6]`` float64 (torque, force) per node, zero on padding rows.
        """
        b, n = self.batch_size[0], self.max_nodes
        out = np.zeros((b, n, 6))
        ids = range(b) if active is None else active.nonzero().squeeze(-1).tolist()
        models, datas, indices = self._physics.models, self._physics.datas, self._physics.indices
        for i in ids:
            model, data, body = models[i], datas[i], indices[i].body_id
            mujoco.mj_rnePostConstraint(model, data)
            valid = body >= 0
            out[i, valid] = data.cfrc_ext[body[valid]]
        return torch.from_numpy(out)


__all__ = ["HUMANOID_DENSITY", "TIME_BASES", "HumanoidNavigation", "contact_cost"]
