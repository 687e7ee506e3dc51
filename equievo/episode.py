"""Stage ids and episode end reasons, shared by environments, transforms, policies and losses.

This module sits on the ground floor beside ``keys``: it imports only torch, so
``equievo.modules`` and ``equievo.objectives`` can use it without loading MuJoCo.
"""

from __future__ import annotations

import enum

import torch


class Stage(enum.IntEnum):
    """The phase an episode is in (paper §3.2, Algorithm 1)."""

    STRUCTURE = 0
    ATTRIBUTE = 1
    CONTROL = 2


class EndReason(enum.IntEnum):
    """Why an episode ended, recorded under ``keys.END_REASON``."""

    RUNNING = 0
    TRUNCATED = 1
    OUT_OF_BOUNDS = 2
    NON_FINITE_STATE = 3
    COMPILE_FAILED = 4
    NON_FINITE_ACTION = 5


def stage_from_counters(structure_steps_left: torch.Tensor, attribute_steps_left: torch.Tensor) -> torch.Tensor:
    """Derives the stage id from the two design counters (docs/design.md §3).

    Args:
        structure_steps_left: ``[B]`` int64, structure steps left in the episode.
        attribute_steps_left: ``[B]`` int64, attribute steps left in the episode.

    Returns:
        ``[B]`` int64 stage ids.
    """
    stage = torch.full_like(structure_steps_left, int(Stage.CONTROL))
    stage = torch.where(attribute_steps_left > 0, int(Stage.ATTRIBUTE), stage)
    return torch.where(structure_steps_left > 0, int(Stage.STRUCTURE), stage)
