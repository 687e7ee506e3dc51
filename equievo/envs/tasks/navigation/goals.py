"""The navigation goal process shared by the 3DS-MB navigation tasks (paper §4.1).

A goal is drawn at a horizontal distance ``U(goal_distance)`` in a uniformly random
direction from the agent's root, on the floor (``z = 0``); it counts as reached when the
root's horizontal distance to it falls below ``goal_radius``, and a new goal is then
drawn from the current root position. ``GoalProcess.sample`` draws the radius first and
the angle second. Ant and Humanoid Navigation both use it.

``heading_velocity`` is the forward reward's ``heading . velocity`` (Humanoid
Navigation; Ant Navigation's forward variant): the root's x axis projected on the
horizontal plane and normalised, dotted with the root's world velocity. Both factors
are world-frame vectors, so the product is invariant under rotations about gravity.
A vertical x axis (horizontal norm at most ``HORIZONTAL_EPS``) has no heading and gives
0, rather than a division of a near-zero vector by the clamped norm.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import torch

HORIZONTAL_EPS = 1e-6
"""Smallest horizontal norm of the heading before normalising (a vertical x axis gives 0)."""


@dataclass(frozen=True)
class GoalProcess:
    """Where navigation goals appear and when they count as reached.

    Attributes:
        goal_distance: ``(low, high)`` horizontal distance of a new goal from the root (m).
        goal_radius: horizontal distance under which a goal counts as reached (m).
    """

    goal_distance: tuple[float, float] = (3.0, 4.0)
    goal_radius: float = 0.5

    def __post_init__(self) -> None:
        low, high = (float(v) for v in self.goal_distance)
        if not (math.isfinite(low) and math.isfinite(high) and 0 <= low <= high):
            raise ValueError(
                f"argument 'goal_distance': expected finite (low, high) with 0 <= low <= high, got {self.goal_distance}"
            )
        if not (math.isfinite(self.goal_radius) and self.goal_radius > 0):
            raise ValueError(f"argument 'goal_radius': expected a finite positive value, got {self.goal_radius!r}")
        object.__setattr__(self, "goal_distance", (low, high))
        object.__setattr__(self, "goal_radius", float(self.goal_radius))

    def sample(self, root: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
        """Draws one goal per root position.

        Args:
            root: ``[k, 3]`` (or ``[k, 2]``) root positions, world frame.
            generator: the env's generator (radius drawn first, then angle).

        Returns:
            ``[k, 3]`` float32 goals on the floor (``z = 0``).
        """
        k = root.shape[0]
        low, high = self.goal_distance
        radius = low + (high - low) * torch.rand(k, generator=generator)
        angle = (torch.rand(k, generator=generator) * 2 - 1) * math.pi
        goal = torch.zeros(k, 3)
        goal[:, 0] = root[:, 0] + radius * torch.cos(angle)
        goal[:, 1] = root[:, 1] + radius * torch.sin(angle)
        return goal

    def reached(self, distance: torch.Tensor) -> torch.Tensor:
        """Bool mask: the horizontal ``distance`` is below ``goal_radius``."""
        return distance < self.goal_radius


def horizontal_distance(target: torch.Tensor, root: torch.Tensor) -> torch.Tensor:
    """``[...]`` horizontal (xy) distance between ``target [..., >=2]`` and ``root [..., >=2]``."""
    return (target[..., :2] - root[..., :2]).norm(dim=-1)


def heading_velocity(rotation: torch.Tensor, velocity: torch.Tensor) -> torch.Tensor:
    """``heading . velocity`` with heading the root x axis made horizontal and unit.

    Args:
        rotation: ``[B, 3, 3]`` root frames (columns are the body axes in world).
        velocity: ``[B, 3]`` root linear velocity, world frame.

    Returns:
        ``[B]``; 0 where the x axis has no horizontal part (``< HORIZONTAL_EPS``).
    """
    heading = rotation[..., :2, 0]
    norm = heading.norm(dim=-1, keepdim=True)
    heading = torch.where(norm > HORIZONTAL_EPS, heading / norm.clamp_min(HORIZONTAL_EPS), 0.0)
    return (heading * velocity[..., :2]).sum(dim=-1)


def reward_weights(terms: Mapping[str, tuple[str, float]]) -> dict[str, float]:
    """Checks reward weights given as ``{term: (argument, value)}`` and keys them by term.

    Args:
        terms: one entry per reward term: the env argument that set it (named in the
            error) and its value, a finite float.

    Returns:
        ``{term: weight}``.

    Raises:
        ValueError: a weight is not finite (names the argument).
    """
    for argument, value in terms.values():
        if not math.isfinite(value):
            raise ValueError(f"argument {argument!r}: expected a finite float, got {value!r}")
    return {term: float(value) for term, (_, value) in terms.items()}


__all__ = ["GoalProcess", "HORIZONTAL_EPS", "heading_velocity", "horizontal_distance", "reward_weights"]
