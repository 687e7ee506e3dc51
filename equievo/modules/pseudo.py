"""Which observation channels are odd under a physical mirror (docs/design.md "Reflections").

Shared by the frames (:mod:`equievo.modules.frames`) and the input readers
(:mod:`equievo.modules.inputs`); it sits below both.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict.utils import NestedKey
from torch import nn

from equievo import keys


class PseudoChannels(nn.Module):
    """Which observation channels are odd under a physical mirror, and their invariant form.

    Holds no parameters (its buffers are not saved in the ``state_dict``).

    Args:
        scalar_parity: per ``keys.NODE_SCALARS`` column ``+1`` (scalar) or ``-1``
            (pseudoscalar), e.g. ``equievo.channels.channel_parity()[0]``.
        vector_parity: per ``keys.NODE_VECTORS`` channel ``+1`` (vector) or ``-1``
            (pseudovector).

    Raises:
        ValueError: an entry other than ``+1`` / ``-1``.
    """

    def __init__(self, scalar_parity: Sequence[int], vector_parity: Sequence[int]) -> None:
        super().__init__()
        for name, parity in (("scalar_parity", scalar_parity), ("vector_parity", vector_parity)):
            bad = [p for p in parity if p not in (1, -1)]
            if bad:
                raise ValueError(f"PseudoChannels argument {name!r}: expected entries +1 or -1, got {bad}")
        odd_s = torch.tensor([p < 0 for p in scalar_parity], dtype=torch.bool)
        odd_v = torch.tensor([p < 0 for p in vector_parity], dtype=torch.bool)
        self.register_buffer("odd_scalars", odd_s, persistent=False)
        self.register_buffer("odd_vectors", odd_v, persistent=False)
        self.register_buffer("true_scalar_index", (~odd_s).nonzero().squeeze(-1), persistent=False)
        self.register_buffer("true_vector_index", (~odd_v).nonzero().squeeze(-1), persistent=False)

    @property
    def num_true_scalars(self) -> int:
        """Scalar columns that are true scalars."""
        return int(self.true_scalar_index.numel())

    @property
    def num_true_vectors(self) -> int:
        """Vector channels that are true vectors."""
        return int(self.true_vector_index.numel())

    def _check(self, key: NestedKey, width: int, expected: int) -> None:
        if width != expected:
            raise ValueError(f"{key!r}: PseudoChannels expected {expected} channels, got {width}")

    def true_scalars(self, scalars: torch.Tensor) -> torch.Tensor:
        """The true-scalar columns of ``[..., S]``."""
        self._check(keys.NODE_SCALARS, scalars.shape[-1], self.odd_scalars.numel())
        return scalars.index_select(-1, self.true_scalar_index)

    def true_vectors(self, vectors: torch.Tensor) -> torch.Tensor:
        """The true-vector channels of ``[..., 3, C]``."""
        self._check(keys.NODE_VECTORS, vectors.shape[-1], self.odd_vectors.numel())
        return vectors.index_select(-1, self.true_vector_index)

    def correct_scalars(self, scalars: torch.Tensor, handedness: torch.Tensor) -> torch.Tensor:
        """Pseudoscalar columns of ``[..., S]`` times ``handedness`` ``[...]`` (broadcast over columns)."""
        self._check(keys.NODE_SCALARS, scalars.shape[-1], self.odd_scalars.numel())
        sign = torch.where(self.odd_scalars, handedness.unsqueeze(-1).to(scalars.dtype), 1.0)
        return scalars * sign

    def correct_vectors(self, vectors: torch.Tensor, handedness: torch.Tensor) -> torch.Tensor:
        """Pseudovector channels of ``[..., 3, C]`` times ``handedness`` ``[...]``."""
        self._check(keys.NODE_VECTORS, vectors.shape[-1], self.odd_vectors.numel())
        sign = torch.where(self.odd_vectors, handedness[..., None, None].to(vectors.dtype), 1.0)
        return vectors * sign


__all__ = ["PseudoChannels"]
