"""Objectives: the stage-aware PPO loss, GAE advantages and the guarded update step."""

from equievo.objectives.advantage import FlatBatchModule, make_advantage_module, standardise_advantage
from equievo.objectives.optim import (
    clip_grad_norm,
    is_finite_loss,
    make_optimizers,
    ppo_update,
    total_loss,
)
from equievo.objectives.ppo import STAGE_NAMES, CoEvolutionPPOLoss

__all__ = [
    "standardise_advantage",
    "STAGE_NAMES",
    "CoEvolutionPPOLoss",
    "FlatBatchModule",
    "clip_grad_norm",
    "is_finite_loss",
    "make_advantage_module",
    "make_optimizers",
    "ppo_update",
    "total_loss",
]
