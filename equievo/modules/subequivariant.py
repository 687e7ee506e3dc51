"""The subequivariant function of paper Eq. 2.

``f_g(Z, h) = [Z, g] MLP([Z, g]^T [Z, g], h)``: the vector output is a linear
combination of the input vectors and gravity whose coefficients are predicted from
invariants only (the Gram matrix of ``[Z, g]`` and the scalars ``h``). Any
``R`` with ``R^T R = I`` and ``R g = g`` (the group ``O_g(3)``) leaves the Gram matrix
unchanged and maps ``[Z, g]`` to ``R [Z, g]``, so the vector output is
``O_g(3)``-equivariant and the scalar output invariant.
"""

from __future__ import annotations

import torch
from torch import nn


def make_mlp(
    in_features: int,
    hidden: tuple[int, ...],
    out_features: int,
    activation: type[nn.Module] = nn.SiLU,
    activate_last: bool = False,
) -> nn.Sequential:
    """Builds an MLP with a fresh activation instance after every hidden layer.

    Args:
        in_features: input width.
        hidden: hidden widths.
        out_features: output width.
        activation: activation class (instantiated per layer).
        activate_last: also apply the activation after the output layer.

    Returns:
        The ``nn.Sequential``.
    """
    layers: list[nn.Module] = []
    width = in_features
    for size in hidden:
        layers += [nn.Linear(width, size), activation()]
        width = size
    layers.append(nn.Linear(width, out_features))
    if activate_last:
        layers.append(activation())
    return nn.Sequential(*layers)


class _SignedLog1p(torch.autograd.Function):
    """``sign(x) log(1 + |x|)`` with its derivative ``1 / (1 + |x|)`` in one backward op.

    Autograd through ``abs`` / ``log1p`` / ``copysign`` stores and replays several
    full-size temporaries; this is the same function with a two-op backward (and the
    true derivative 1 at ``x = 0``, where the ``abs`` chain reported 0).
    """

    @staticmethod
    def forward(ctx, x: torch.Tensor) -> torch.Tensor:
        a = x.abs()
        ctx.save_for_backward(a)
        return torch.log1p(a).copysign(x)

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> torch.Tensor:
        (a,) = ctx.saved_tensors
        return grad / (1.0 + a)


def signed_log1p(x: torch.Tensor) -> torch.Tensor:
    """``sign(x) log(1 + |x|)`` elementwise (for invariants only, never on vectors)."""
    return _SignedLog1p.apply(x)


class SubequivariantFunction(nn.Module):
    """Eq. 2: ``f_g(Z, h) = [Z, g] MLP([Z, g]^T [Z, g], h)``.

    Optionally the ``m + 1`` vectors ``[Z, g]`` are first mixed by a learned
    bias-free linear map into ``basis_vectors`` vectors ``B = [Z, g] W`` (still
    equivariant); the Gram matrix ``B^T B = W^T ([Z, g]^T [Z, g]) W`` is then a learned
    linear compression of Eq. 2's Gram matrix and the output is ``B MLP(B^T B, h)``.
    This keeps the cost of wide inputs (messages stack ``2m + 1`` vectors, Eq. 41)
    bounded; ``basis_vectors=None`` is Eq. 2 verbatim. Only the upper triangle of the
    symmetric Gram matrix enters the MLP.

    Args:
        in_vectors: ``m``, vector channels of ``Z``.
        in_scalars: ``d``, width of ``h``.
        out_vectors: vector channels of the output.
        out_scalars: width of the scalar output.
        hidden: hidden widths of the MLP.
        basis_vectors: optional width of the equivariant linear mixing before the
            Gram matrix; ``None`` uses ``[Z, g]`` as is.
        activation: activation class of the MLP.
    """

    def __init__(
        self,
        in_vectors: int,
        in_scalars: int,
        out_vectors: int,
        out_scalars: int,
        hidden: tuple[int, ...] = (32,),
        basis_vectors: int | None = None,
        activation: type[nn.Module] = nn.SiLU,
    ) -> None:
        super().__init__()
        if in_vectors < 0 or in_scalars < 0 or out_vectors < 0 or out_scalars < 0:
            raise ValueError(
                f"channel counts must be >= 0, got in_vectors={in_vectors}, in_scalars={in_scalars}, "
                f"out_vectors={out_vectors}, out_scalars={out_scalars}"
            )
        self.in_vectors = in_vectors
        self.out_vectors = out_vectors
        self.out_scalars = out_scalars
        if basis_vectors is None:
            self.mix = None
            width = in_vectors + 1
        else:
            self.mix = nn.Parameter(torch.randn(in_vectors + 1, basis_vectors) / (in_vectors + 1) ** 0.5)
            width = basis_vectors
        self.basis_width = width
        rows, cols = torch.triu_indices(width, width)
        self.register_buffer("_triu", rows * width + cols, persistent=False)
        self.mlp = make_mlp(
            rows.numel() + in_scalars, hidden, width * out_vectors + out_scalars, activation
        )
        # Coefficients start at ~1/width so the output vectors start at the scale of one
        # input vector (a sum of ``width`` terms); keeps stacked layers well conditioned.
        last = self.mlp[-1]
        with torch.no_grad():
            last.weight[: width * out_vectors] /= width
            last.bias[: width * out_vectors] /= width

    def basis(self, z: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
        """The equivariant vectors the output is built from: ``[Z, g]`` (times ``W``).

        Args:
            z: ``[..., 3, m]`` vectors.
            g: ``[..., 3]`` gravity, broadcastable to ``z``'s leading dims.

        Returns:
            ``[..., 3, k]`` basis vectors.
        """
        g = g.expand(*z.shape[:-1]).unsqueeze(-1)
        zg = torch.cat([z, g], dim=-1)
        return zg if self.mix is None else zg @ self.mix

    def invariants(self, basis: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
        """The MLP input: upper triangle of ``basis^T basis`` and the scalars ``h``.

        Args:
            basis: ``[..., 3, k]`` basis vectors.
            h: ``[..., d]`` scalars.

        Returns:
            ``[..., k (k + 1) / 2 + d]`` invariant features. Gram entries pass through
            ``sign(x) log(1 + |x|)`` (an invariant map of invariants) so the
            coefficients, hence the output vectors, grow at most linearly with the
            input vectors and stacked layers stay bounded.
        """
        return torch.cat([self._gram(basis), h], dim=-1)

    def _gram(self, basis: torch.Tensor) -> torch.Tensor:
        gram = (basis.transpose(-1, -2) @ basis).flatten(-2).index_select(-1, self._triu)
        return signed_log1p(gram)

    def _mlp(self, basis: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
        """``mlp(invariants(basis, h))`` without concatenating: the first layer is
        split into its Gram and scalar column blocks (same weights, same sums)."""
        first = self.mlp[0]
        gram = self._gram(basis)
        t = gram.shape[-1]
        x = nn.functional.linear(h, first.weight[:, t:], first.bias)
        x = x + nn.functional.linear(gram, first.weight[:, :t])
        return self.mlp[1:](x)

    def forward(
        self, z: torch.Tensor, h: torch.Tensor, g: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Applies Eq. 2.

        Args:
            z: ``[..., 3, m]`` equivariant vectors.
            h: ``[..., d]`` invariant scalars.
            g: ``[..., 3]`` gravity direction (broadcastable).

        Returns:
            ``(vectors [..., 3, out_vectors], scalars [..., out_scalars])``.
        """
        if z.shape[-2] != 3 or z.shape[-1] != self.in_vectors:
            raise ValueError(f"z: expected [..., 3, {self.in_vectors}], got {list(z.shape)}")
        return self.from_basis(self.basis(z, g), h)

    def from_basis(self, basis: torch.Tensor, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Eq. 2 given the basis ``[Z, g] W`` (lets callers assemble it cheaply).

        Args:
            basis: ``[..., 3, k]`` output of ``basis`` (or an equal sum of its blocks).
            h: ``[..., d]`` scalars.

        Returns:
            ``(vectors [..., 3, out_vectors], scalars [..., out_scalars])``.
        """
        out = self._mlp(basis, h)
        coeff, scalars = out.split([self.basis_width * self.out_vectors, self.out_scalars], dim=-1)
        coeff = coeff.reshape(*out.shape[:-1], self.basis_width, self.out_vectors)
        return basis @ coeff, scalars
