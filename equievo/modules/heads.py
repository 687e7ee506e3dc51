"""Masked per-node distributions used by the actor's heads.

All functions sum over the valid entries only, so padding nodes and absent hinges
contribute nothing to log-probabilities or entropies.
"""

from __future__ import annotations

import math

import torch

#: Logit given to invalid categorical choices (finite, so ``p log p`` stays 0, not NaN).
INVALID_LOGIT = -1.0e9
_LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)


def gaussian_log_prob(x: torch.Tensor, loc: torch.Tensor, scale: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Sum of diagonal-Gaussian log-densities over the masked entries.

    Args:
        x: ``[B, ...]`` values. loc: same shape. scale: broadcastable.
        mask: ``[B, ...]`` bool, entries that count.

    Returns:
        ``[B]`` summed log-probability.
    """
    lp = -0.5 * ((x - loc) / scale).square() - scale.log() - _LOG_SQRT_2PI
    return (lp * mask.to(lp.dtype)).flatten(1).sum(-1)


def gaussian_entropy(scale: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Sum of diagonal-Gaussian entropies over the masked entries.

    Args:
        scale: ``[B, ...]`` (broadcast to ``mask``). mask: ``[B, ...]`` bool.

    Returns:
        ``[B]``.
    """
    ent = (0.5 + _LOG_SQRT_2PI + scale.log()).expand(mask.shape)
    return (ent * mask.to(ent.dtype)).flatten(1).sum(-1)


def masked_logits(logits: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """Sets invalid choices to ``INVALID_LOGIT``; rows with no valid choice keep choice 0.

    Args:
        logits: ``[B, N, K]``. valid: ``[B, N, K]`` bool.

    Returns:
        ``[B, N, K]`` masked logits.
    """
    none_valid = ~valid.any(-1, keepdim=True)
    first = torch.zeros_like(valid)
    first[..., 0] = True
    valid = valid | (none_valid & first)
    return logits.masked_fill(~valid, INVALID_LOGIT)


def categorical_log_prob(logits: torch.Tensor, choice: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Sum over masked nodes of ``log softmax(logits)[choice]``.

    Args:
        logits: ``[B, N, K]`` masked logits. choice: ``[B, N]`` int64. mask: ``[B, N]`` bool.

    Returns:
        ``[B]``.
    """
    logp = torch.log_softmax(logits, -1).gather(-1, choice.clamp(0, logits.shape[-1] - 1).unsqueeze(-1))
    return (logp.squeeze(-1) * mask.to(logp.dtype)).sum(-1)


def categorical_entropy(logits: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Sum over masked nodes of the categorical entropy.

    Args:
        logits: ``[B, N, K]`` masked logits. mask: ``[B, N]`` bool.

    Returns:
        ``[B]``.
    """
    logp = torch.log_softmax(logits, -1)
    ent = -(logp.exp() * logp).sum(-1)
    return (ent * mask.to(ent.dtype)).sum(-1)
