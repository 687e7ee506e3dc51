"""Ants Sumo outcome and reward terms as batched tensor functions (paper §4.1, App. E.1; docs/design.md §6).

Everything here is a fixed set of tensor ops over ``[B, 2, ...]`` (two agents per
scene, agent dim 1), with no physics: ``AntsSumo`` feeds it the gathered state and the
tests feed it numbers read straight from ``MjData``.

Outcome (per scene, per agent): an agent *is out* when its torso (root body origin)
leaves the ring (horizontal distance from the arena centre ``> radius``) or falls below
``arena_height + fall_height``. If exactly one agent is out, it loses and the other
wins; if both are out in the same step, or the time limit is reached with neither
out, it is a draw for both (never a double win: CompetEvo paid both agents the win in
that case, docs/design.md §9).

Reward terms per agent (each written under its own key):

* sparse: ``win`` ``+win_reward``, ``lose`` ``-lose_penalty``, ``draw`` ``-draw_penalty``
  on the step the outcome is decided;
* dense: ``control`` ``-ctrl_cost_weight * sum(a^2)`` over the agent's actuated hinges;
  ``push`` ``-push_weight * exp(-|p_opp|)`` with ``|p_opp|`` the opponent root's
  horizontal distance from the centre; ``move`` ``move_weight * max(v . u, 0)`` with
  ``v`` the agent root's horizontal velocity and ``u`` the horizontal unit vector from
  the agent's root to the opponent's; ``survive`` ``+survive_reward`` per control step.

Every term is a function of distances, norms and dot products of horizontal vectors
measured from the arena's centre axis, so it is invariant under rotations about that
axis and reflections through vertical planes containing it.

Dense-to-sparse annealing (CompetEvo's ``use_exploration_curriculum``): the total reward
is ``alpha * dense + (1 - alpha) * sparse`` with ``alpha = max(1 - epoch / T, 0)``
(``T = termination_epoch``, 1000 in the paper's configs); ``combine_terms`` with
``dense_weight=None`` sums all terms unweighted.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping
from dataclasses import dataclass

import torch

SPARSE_TERMS: tuple[str, ...] = ("win", "lose", "draw")
DENSE_TERMS: tuple[str, ...] = ("control", "push", "move", "survive")
REWARD_TERMS: tuple[str, ...] = SPARSE_TERMS + DENSE_TERMS
_EPS = 1e-8


class Outcome(enum.IntEnum):
    """Per-agent result of a sumo episode, written under ``keys.OUTCOME``."""

    RUNNING = 0
    WIN = 1
    LOSS = 2
    DRAW = 3


@dataclass(frozen=True)
class SumoRewardWeights:
    """Reward constants (paper App. E.1, CompetEvo's ``RoboSumoEvoEnv``).

    Attributes:
        win_reward: paid to the winner.
        lose_penalty: subtracted from the loser.
        draw_penalty: subtracted from both agents on a draw.
        ctrl_cost_weight: weight of ``sum(a^2)``.
        push_weight: weight of ``exp(-|p_opp|)``.
        move_weight: weight of the velocity towards the opponent.
        survive_reward: paid per control step.
    """

    win_reward: float = 2000.0
    lose_penalty: float = 2000.0
    draw_penalty: float = 1000.0
    ctrl_cost_weight: float = 0.1
    push_weight: float = 10.0
    move_weight: float = 10.0
    survive_reward: float = 2.0

    def __post_init__(self) -> None:
        for name in self.__dataclass_fields__:
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value)):
                raise ValueError(f"SumoRewardWeights field {name!r}: expected a finite float, got {value!r}")


def is_out(root: torch.Tensor, radius: torch.Tensor, arena_height: float, fall_height: float) -> torch.Tensor:
    """``[B, 2]`` bool: the torso left the ring or fell below ``arena_height + fall_height``.

    Args:
        root: ``[B, 2, 3]`` root positions, world frame, arena centre at ``x = y = 0``.
        radius: ``[B]`` arena radius of each scene.
        arena_height: height of the arena top.
        fall_height: lowest allowed torso height above the arena top (the paper's code: 0.29).
    """
    horizontal = root[..., :2].norm(dim=-1)
    return (horizontal > radius.unsqueeze(-1)) | (root[..., 2] < arena_height + fall_height)


def decide(out: torch.Tensor, time_up: torch.Tensor) -> torch.Tensor:
    """Per-agent ``Outcome`` ``[B, 2]`` from who is out and whether time ran out.

    Args:
        out: ``[B, 2]`` bool, agent is out this step (``is_out``).
        time_up: ``[B]`` bool, the step limit is reached this step.

    Returns:
        ``[B, 2]`` int64: WIN / LOSS when exactly one agent is out, DRAW for both when
        both are out or time is up with neither out, RUNNING otherwise.
    """
    other = out.flip(-1)
    result = torch.full_like(out, int(Outcome.RUNNING), dtype=torch.int64)
    result = torch.where(time_up.unsqueeze(-1), int(Outcome.DRAW), result)
    result = torch.where(out & other, int(Outcome.DRAW), result)
    result = torch.where(out & ~other, int(Outcome.LOSS), result)
    return torch.where(~out & other, int(Outcome.WIN), result)


def sparse_terms(outcome: torch.Tensor, weights: SumoRewardWeights) -> dict[str, torch.Tensor]:
    """``win``, ``lose``, ``draw`` ``[B, 2]`` float32 from the per-agent outcome."""
    return {
        "win": (outcome == int(Outcome.WIN)).float() * weights.win_reward,
        "lose": (outcome == int(Outcome.LOSS)).float() * -weights.lose_penalty,
        "draw": (outcome == int(Outcome.DRAW)).float() * -weights.draw_penalty,
    }


def dense_terms(
    root: torch.Tensor, root_velocity: torch.Tensor, action: torch.Tensor, weights: SumoRewardWeights
) -> dict[str, torch.Tensor]:
    """``control``, ``push``, ``move``, ``survive`` ``[B, 2]`` float32.

    Args:
        root: ``[B, 2, 3]`` root positions (world, arena centre at the origin in xy).
        root_velocity: ``[B, 2, 3]`` root linear velocities (world frame).
        action: ``[B, 2, ...]`` applied controls (zero on unactuated entries).
        weights: the reward constants.
    """
    p = root[..., :2]
    p_opp = p.flip(1)
    to_opp = p_opp - p
    unit = to_opp / to_opp.norm(dim=-1, keepdim=True).clamp_min(_EPS)
    towards = (root_velocity[..., :2] * unit).sum(-1)
    return {
        "control": -weights.ctrl_cost_weight * action.flatten(2).square().sum(-1).float(),
        "push": (-weights.push_weight * torch.exp(-p_opp.norm(dim=-1))).float(),
        "move": (weights.move_weight * towards.clamp_min(0.0)).float(),
        "survive": torch.full(p.shape[:-1], weights.survive_reward, dtype=torch.float32),
    }


def combine_terms(terms: Mapping[str, torch.Tensor], dense_weight: float | None = None) -> torch.Tensor:
    """The total reward: the plain sum, or CompetEvo's ``alpha * dense + (1 - alpha) * sparse``.

    Args:
        terms: every name of ``REWARD_TERMS`` mapped to a tensor of one shape.
        dense_weight: ``alpha`` in ``[0, 1]``; ``None``: the unweighted sum.
    """
    dense = sum(terms[name] for name in DENSE_TERMS)
    sparse = sum(terms[name] for name in SPARSE_TERMS)
    if dense_weight is None:
        return dense + sparse
    return dense_weight * dense + (1.0 - dense_weight) * sparse


def competevo_dense_weight(epoch: int, termination_epoch: int = 1000) -> float:
    """CompetEvo's annealing ``alpha = max((T - epoch) / T, 0)``: 1 at the start, 0 from ``T`` on.

    Args:
        epoch: the training iteration.
        termination_epoch: ``T``, the iteration at which only sparse rewards remain.
    """
    if termination_epoch < 1:
        raise ValueError(f"competevo_dense_weight argument 'termination_epoch': expected >= 1, got {termination_epoch}")
    return max((termination_epoch - epoch) / termination_epoch, 0.0)


__all__ = [
    "DENSE_TERMS",
    "Outcome",
    "REWARD_TERMS",
    "SPARSE_TERMS",
    "SumoRewardWeights",
    "combine_terms",
    "competevo_dense_weight",
    "decide",
    "dense_terms",
    "is_out",
    "sparse_terms",
]
