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

from equievo.modules import native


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


class _GramTriangle(torch.autograd.Function):
    """``signed_log1p`` of the upper triangle of ``basis^T basis`` as one autograd node.

    Autograd through ``matmul`` / ``index_select`` / ``signed_log1p`` spends two
    batched products, a zero fill and a scatter of the triangle's gradient in the
    backward pass. With ``G = B^T B`` and ``D`` the upper-triangular matrix holding
    the triangle's gradient, ``dL/dB = B (D + D^T)``: one gather of the triangle's
    gradient into the symmetric ``D + D^T`` (diagonal doubled) and one batched product.
    Where the C kernels of ``equievo.modules.native`` apply (``[..., 3, k]`` float
    bases on the CPU), the forward (triangle, signed log, slope) and the backward each
    run as one kernel instead.
    """

    @staticmethod
    def forward(ctx, basis, triu, sym_index, diag_scale):
        k = basis.shape[-1]
        fused = native.gram_slog(basis.reshape(-1, 3, k), ctx.needs_input_grad[0]) if basis.shape[-2] == 3 else None
        if fused is not None:  # the C kernel: triangle, signed log and slope in one pass
            out, slope = fused
            if ctx.needs_input_grad[0]:
                ctx.save_for_backward(basis, slope, sym_index, diag_scale)
            return out.reshape(*basis.shape[:-2], out.shape[-1])
        gram = (basis.transpose(-1, -2) @ basis).flatten(-2).index_select(-1, triu)
        a = gram.abs()
        if ctx.needs_input_grad[0]:  # d/dx of signed_log1p (the diagonal's factor 2 is applied below)
            ctx.save_for_backward(basis, 1.0 / (1.0 + a), sym_index, diag_scale)
        return torch.log1p(a).copysign(gram)

    @staticmethod
    def backward(ctx, grad):
        basis, slope, sym_index, diag_scale = ctx.saved_tensors
        k = basis.shape[-1]
        out = native.gram_slog_backward(
            basis.reshape(-1, 3, k), grad.reshape(-1, grad.shape[-1]), slope.reshape(-1, slope.shape[-1])
        )
        if out is not None:
            return out.reshape(basis.shape), None, None, None
        sym = (grad * slope * diag_scale).index_select(-1, sym_index)
        return basis @ sym.unflatten(-1, (k, k)), None, None, None


class _ApplyBasis(torch.autograd.Function):
    """``basis @ coeff`` (``[E, 3, k] x [E, k, m]``) on the C kernels of ``equievo.modules.native``:
    the product, its basis gradient ``grad @ coeff^T`` and its coefficient gradient
    ``basis^T @ grad`` (a contraction over 3, where the batched GEMM is slowest); each falls back
    to ``matmul`` where a kernel does not apply."""

    @staticmethod
    def forward(ctx, basis, coeff):
        ctx.save_for_backward(basis, coeff)
        out = native.basis_apply(basis, coeff)
        return basis @ coeff if out is None else out

    @staticmethod
    def backward(ctx, grad):
        basis, coeff = ctx.saved_tensors
        need_basis, need_coeff = ctx.needs_input_grad
        grad_basis = grad_coeff = None
        if need_basis:
            grad_basis = native.basis_grad(grad, coeff)
            if grad_basis is None:
                grad_basis = grad @ coeff.transpose(-1, -2)
        if need_coeff:
            grad_coeff = native.basis_outer(basis, grad)
            if grad_coeff is None:
                grad_coeff = basis.transpose(-1, -2) @ grad
        return grad_basis, grad_coeff


def apply_basis(basis: torch.Tensor, coeff: torch.Tensor) -> torch.Tensor:
    """``basis @ coeff``, the vector output of Eq. 2, for ``[..., 3, k]`` and ``[..., k, m]`` of equal leading dims.

    The product and its gradients run in the C kernels of ``equievo.modules.native``
    where they apply (same numbers as ``matmul`` and its backward, tested in float64);
    otherwise this is ``matmul``.
    """
    lead = basis.shape[:-2]
    if basis.shape[-2] != 3 or coeff.shape[:-2] != lead or not native.is_enabled():
        return basis @ coeff
    k, m = basis.shape[-1], coeff.shape[-1]
    flat_basis, flat_coeff = basis.reshape(-1, 3, k), coeff.reshape(-1, k, m)
    if torch.is_grad_enabled() and (basis.requires_grad or coeff.requires_grad):
        out = _ApplyBasis.apply(flat_basis, flat_coeff)
    else:  # no graph to build (inference, GAE): the kernel alone
        out = native.basis_apply(flat_basis, flat_coeff)
        if out is None:
            return basis @ coeff
    return out.reshape(*lead, 3, m)


def gram_triangle(basis: torch.Tensor, width: int | None = None) -> torch.Tensor:
    """``signed_log1p`` of the upper triangle of ``basis^T basis`` (row-major order).

    Args:
        basis: ``[..., 3, k]`` vectors.
        width: ``k`` (default: ``basis.shape[-1]``).

    Returns:
        ``[..., k (k + 1) / 2]``, same values as the plain composition
        ``signed_log1p((basis^T basis).flatten(-2)[..., triu])``.
    """
    k = basis.shape[-1] if width is None else width
    triu, sym_index, sym_scale = _triangle_indices(k, basis.device, basis.dtype)
    return _GramTriangle.apply(basis, triu, sym_index, sym_scale)


def _triangle_indices(k: int, device, dtype) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Flat upper-triangle cells of a ``k x k`` matrix (row-major), the triangle entry of
    each of the ``k^2`` cells (``D + D^T``'s layout) and each entry's weight in
    ``D + D^T`` (2 on the diagonal, 1 off it)."""
    rows, cols = torch.triu_indices(k, k, device=device)
    entry = torch.empty(k, k, dtype=torch.long, device=device)
    order = torch.arange(rows.numel(), device=device)
    entry[rows, cols] = order
    entry[cols, rows] = order
    scale = torch.where(rows == cols, 2.0, 1.0).to(dtype)
    return rows * k + cols, entry.flatten(), scale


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
        triu, sym_index, sym_scale = _triangle_indices(width, None, torch.get_default_dtype())
        self.register_buffer("_triu", triu, persistent=False)
        self.register_buffer("_sym_index", sym_index, persistent=False)
        self.register_buffer("_diag_scale", sym_scale, persistent=False)
        self.num_gram = triu.numel()
        self.mlp = make_mlp(self.num_gram + in_scalars, hidden, width * out_vectors + out_scalars, activation)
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
        if basis.requires_grad and torch.is_grad_enabled():
            return _GramTriangle.apply(basis, self._triu, self._sym_index, self._diag_scale)
        k = basis.shape[-1]
        fused = native.gram_slog(basis.reshape(-1, 3, k), False) if basis.shape[-2] == 3 else None
        if fused is not None:  # no graph to build (inference): the C kernel
            return fused[0].reshape(*basis.shape[:-2], fused[0].shape[-1])
        gram = (basis.transpose(-1, -2) @ basis).flatten(-2).index_select(-1, self._triu)
        return torch.log1p(gram.abs()).copysign(gram)

    def scalar_weight(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The first MLP layer's columns and bias acting on the scalars ``h``.

        Returns:
            ``(weight [hidden, d], bias [hidden])``: ``scalar_part(h) = h weight^T + bias``.
            Since that part is linear, callers may compute it per node and gather it
            per edge (``coefficients`` then adds the Gram part).
        """
        first = self.mlp[0]
        return first.weight[:, self.num_gram :], first.bias

    def _mlp(self, basis: torch.Tensor, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``mlp(invariants(basis, h))`` without concatenating: the first layer is
        split into its Gram and scalar column blocks (same weights, same sums)."""
        weight, bias = self.scalar_weight()
        return self.coefficients(basis, nn.functional.linear(h, weight, bias))

    def coefficients(self, basis: torch.Tensor, scalar_part: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The MLP output given the first layer's scalar part (see ``scalar_weight``).

        The last layer is applied as two products, one per output block, so neither
        the forward nor the backward pass copies a split or a concatenation.

        Args:
            basis: ``[..., 3, k]`` basis vectors.
            scalar_part: ``[..., hidden]``, ``h weight^T + bias`` (or an equal sum).

        Returns:
            ``(coeff [..., k, out_vectors], scalars [..., out_scalars])``: the MLP
            output ``mlp(invariants(basis, h))`` split into the coefficients of the
            basis and the scalar output.
        """
        x = scalar_part + nn.functional.linear(self._gram(basis), self.mlp[0].weight[:, : self.num_gram])
        _, *middle, last = self.mlp  # (iterating is cheap; slicing builds a Sequential)
        for layer in middle:
            x = layer(x)
        split = self.basis_width * self.out_vectors
        coeff = nn.functional.linear(x, last.weight[:split], last.bias[:split])
        scalars = nn.functional.linear(x, last.weight[split:], last.bias[split:])
        return coeff.unflatten(-1, (self.basis_width, self.out_vectors)), scalars

    def forward(self, z: torch.Tensor, h: torch.Tensor, g: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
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
        coeff, scalars = self._mlp(basis, h)
        return apply_basis(basis, coeff), scalars
