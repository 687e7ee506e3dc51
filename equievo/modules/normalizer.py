"""Observation normalisation that keeps equivariance (docs/design.md §9, observation normalisation).

Invariant scalars get a per-feature running mean and standard deviation. Vectors are
never normalised per coordinate: each vector channel is divided by the square root of
a running mean of its squared norm (no centring), which commutes with every rotation
and reflection. Statistics are over real nodes only and live in buffers (saved in the
``state_dict``). They change only through ``update``; ``forward`` never updates, so
an actor evaluated during collection and during the PPO update sees the same stats.

Pseudoscalar columns (``odd_scalars``: they change sign under a physical mirror,
docs/design.md "Reflections") are divided by their running root mean square and never
centred, so their normalised value is odd too and stays a pseudoscalar.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn


class GraphObsNormalizer(nn.Module):
    """Running statistics for node scalars, node vectors, positions and goal.

    Args:
        num_scalars: ``S``.
        num_vectors: ``C``.
        eps: variance floor.
        clip: scalars are clipped to ``[-clip, clip]`` after normalising (scalars only).
        odd_scalars: scalar columns scaled by their root mean square, not centred.
    """

    def __init__(
        self, num_scalars: int, num_vectors: int, eps: float = 1e-4, clip: float = 10.0, odd_scalars: Sequence[int] = ()
    ) -> None:
        super().__init__()
        self.eps, self.clip = eps, clip
        odd = torch.zeros(num_scalars, dtype=torch.bool)
        odd[list(odd_scalars)] = True
        self.register_buffer("odd_scalars", odd, persistent=False)
        self.register_buffer("count", torch.zeros((), dtype=torch.float64))
        self.register_buffer("scalar_mean", torch.zeros(num_scalars, dtype=torch.float64))
        self.register_buffer("scalar_m2", torch.zeros(num_scalars, dtype=torch.float64))
        self.register_buffer("vector_sq", torch.ones(num_vectors, dtype=torch.float64))
        self.register_buffer("position_sq", torch.ones((), dtype=torch.float64))
        self.register_buffer("goal_count", torch.zeros((), dtype=torch.float64))
        self.register_buffer("goal_sq", torch.ones((), dtype=torch.float64))

    @torch.no_grad()
    def update(
        self,
        scalars: torch.Tensor,
        vectors: torch.Tensor,
        positions: torch.Tensor,
        goal: torch.Tensor,
        node_mask: torch.Tensor,
    ) -> None:
        """Merges a batch into the running statistics (Chan et al. parallel update).

        Args:
            scalars: ``[B, N, S]``. vectors: ``[B, N, 3, C]``. positions: ``[B, N, 3]``.
            goal: ``[B, 3]``. node_mask: ``[B, N]``.
        """
        mask = node_mask.reshape(-1)
        s = scalars.reshape(-1, scalars.shape[-1])[mask].double()
        n = float(s.shape[0])
        if n == 0:
            return
        total = self.count + n
        mean = s.mean(0)
        delta = mean - self.scalar_mean
        self.scalar_m2 += ((s - mean) ** 2).sum(0) + delta**2 * self.count * n / total
        self.scalar_mean += delta * n / total
        v_sq = vectors.reshape(-1, *vectors.shape[-2:])[mask].double().square().sum(-2).mean(0)
        p_sq = positions.reshape(-1, 3)[mask].double().square().sum(-1).mean()
        self.vector_sq.copy_((self.vector_sq * self.count + v_sq * n) / total)
        self.position_sq.copy_((self.position_sq * self.count + p_sq * n) / total)
        self.count.copy_(total)
        g = goal.reshape(-1, 3).double()
        g_total = self.goal_count + g.shape[0]
        self.goal_sq.copy_((self.goal_sq * self.goal_count + g.square().sum(-1).sum()) / g_total)
        self.goal_count.copy_(g_total)

    def forward(
        self, scalars: torch.Tensor, vectors: torch.Tensor, positions: torch.Tensor, goal: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Normalises (never updates).

        Args:
            scalars: ``[..., S]``. vectors: ``[..., 3, C]``. positions: ``[..., 3]``. goal: ``[..., 3]``.

        Returns:
            ``(scalars, vectors, positions, goal)`` normalised, in the input dtype.
        """
        dtype = scalars.dtype
        if self.count > 1:
            var, mean = self.scalar_m2 / self.count, self.scalar_mean
            if bool(self.odd_scalars.any()):
                var = torch.where(self.odd_scalars, var + mean.square(), var)
                mean = torch.where(self.odd_scalars, 0.0, mean)
            var = var.clamp_min(self.eps)
            scalars = ((scalars - mean.to(dtype)) / var.sqrt().to(dtype)).clamp(-self.clip, self.clip)
        vec_scale = self.vector_sq.clamp_min(self.eps).sqrt().to(dtype)
        vectors = vectors / vec_scale
        positions = positions / self.position_sq.clamp_min(self.eps).sqrt().to(dtype)
        goal = goal / self.goal_sq.clamp_min(self.eps).sqrt().to(dtype)
        return scalars, vectors, positions, goal
