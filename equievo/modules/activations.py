"""``Tanh`` on the C kernel of ``equievo.modules.native`` (glibc's vector ``tanh``).

torch's CPU ``tanh`` runs at about 4.5 ns per float32 element on this project's machine
(AVX2), several times its ``sigmoid`` or ``exp``; it was about 4% of an equievo PPO step
(the GraphConv layers and the value MLP, issue 17). The kernel computes the same function
to about one ulp (tested against float64); the backward is torch's own formula,
``grad * (1 - y^2)``. Without the kernels it is ``torch.tanh``.
"""

from __future__ import annotations

import torch
from torch import nn

from equievo.modules import native


class _TanhFunction(torch.autograd.Function):
    """``tanh`` with the kernel's forward and the backward ``grad * (1 - y^2)`` from the saved output."""

    @staticmethod
    def forward(ctx, x: torch.Tensor) -> torch.Tensor:
        y = native.tanh(x)
        if y is None:
            y = torch.tanh(x)
        ctx.save_for_backward(y)
        return y

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> torch.Tensor:
        (y,) = ctx.saved_tensors
        return torch.ops.aten.tanh_backward(grad, y)


def tanh(x: torch.Tensor) -> torch.Tensor:
    """``torch.tanh(x)``, on the C kernel where it applies (float32/float64 CPU tensors)."""
    if not native.is_enabled():
        return torch.tanh(x)
    if torch.is_grad_enabled() and x.requires_grad:
        return _TanhFunction.apply(x)
    y = native.tanh(x)
    return torch.tanh(x) if y is None else y


class Tanh(nn.Tanh):
    """``nn.Tanh`` computed by :func:`tanh` (same values to about one ulp, same gradient formula)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return tanh(x)
