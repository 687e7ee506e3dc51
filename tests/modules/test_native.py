"""The C kernels of ``equievo.modules.native`` compute what the plain torch ops compute.

Float64 (and float32 at its precision), values and gradients: the fused Gram triangle,
signed log and slope against ``signed_log1p`` of ``index_select`` of ``B^T B``; its
backward against ``B (D + D^T)``; whole packed networks (LRF, actor, critic) with the
kernels on and off; the split over threads; and the fallback without a compiler.
"""

from __future__ import annotations

import logging

import pytest
import torch
from module_helpers import C, N, S, build_actor, build_critic

from equievo import keys
from equievo.modules import native
from equievo.modules.subequivariant import apply_basis, signed_log1p
from equievo.testing import random_graph_batch

pytestmark = pytest.mark.skipif(native.library() is None, reason="no C compiler: the kernels are not built")

TOL = dict(atol=1e-12, rtol=1e-10)


def _plain(basis: torch.Tensor):
    k = basis.shape[-1]
    rows, cols = torch.triu_indices(k, k)
    gram = (basis.transpose(-1, -2) @ basis).flatten(-2).index_select(-1, rows * k + cols)
    return signed_log1p(gram), 1.0 / (1.0 + gram.abs())


def _basis(n, k, dtype, seed=0):
    gen = torch.Generator().manual_seed(seed)
    basis = torch.randn(n, 3, k, generator=gen, dtype=dtype) * torch.logspace(-3, 2, n, dtype=dtype)[:, None, None]
    basis[0] = 0.0  # sign(0), slope 1
    return basis


@pytest.mark.parametrize("k", [1, 4, 16, 33])
def test_gram_slog_matches_plain_float64(k):
    basis = _basis(50, k, torch.float64)
    out, slope = native.gram_slog(basis, True)
    ref, ref_slope = _plain(basis)
    torch.testing.assert_close(out, ref, **TOL)
    torch.testing.assert_close(slope, ref_slope, **TOL)
    torch.testing.assert_close(native.gram_slog(basis, False)[0], ref, **TOL)


def test_gram_slog_float32_at_its_precision():
    basis = _basis(200, 16, torch.float32)
    out, slope = native.gram_slog(basis, True)
    ref, ref_slope = _plain(basis.double())
    torch.testing.assert_close(out.double(), ref, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(slope.double(), ref_slope, atol=1e-6, rtol=1e-5)


@pytest.mark.parametrize("k", [1, 5, 16])
def test_gram_slog_backward_matches_plain(k):
    basis = _basis(40, k, torch.float64).requires_grad_()
    ref, _ = _plain(basis)
    grad = torch.randn(ref.shape, dtype=torch.float64, generator=torch.Generator().manual_seed(1))
    (expected,) = torch.autograd.grad((ref * grad).sum(), basis)
    _, slope = native.gram_slog(basis.detach(), True)
    torch.testing.assert_close(native.gram_slog_backward(basis.detach(), grad, slope), expected, **TOL)
    # negative control: the diagonal counted once is a different gradient
    rows, cols = torch.triu_indices(k, k)
    once = torch.where(rows == cols, 0.5, 1.0).to(grad.dtype)
    wrong = native.gram_slog_backward(basis.detach(), grad * once, slope)
    assert not torch.allclose(wrong, expected)


def test_not_applicable_returns_none():
    assert native.gram_slog(torch.randn(4, 2, 5, dtype=torch.float64), True) is None  # not 3-vectors
    assert native.gram_slog(torch.randn(4, 3, 5).to(torch.bfloat16), True) is None
    assert native.gram_slog(torch.randn(4, 3, native.KMAX + 1, dtype=torch.float64), True) is None
    with native.disabled():
        assert native.gram_slog(torch.randn(4, 3, 5, dtype=torch.float64), True) is None


def test_split_over_threads_matches_one_call():
    basis = _basis(native.SPLIT_MIN_ROWS * 2 + 3, 16, torch.float64)
    grad = torch.randn(basis.shape[0], 136, dtype=torch.float64)
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        one, slope = native.gram_slog(basis, True)
        one_bwd = native.gram_slog_backward(basis, grad, slope)
        torch.set_num_threads(3)
        split, split_slope = native.gram_slog(basis, True)
        split_bwd = native.gram_slog_backward(basis, grad, split_slope)
    finally:
        torch.set_num_threads(before)
    assert torch.equal(one, split) and torch.equal(slope, split_slope) and torch.equal(one_bwd, split_bwd)


def _network_outputs(net, td, key):
    out = net(td.clone()).get(key)
    params = [p for p in net.parameters() if p.requires_grad]
    weight = torch.linspace(-1, 1, out.numel(), dtype=out.dtype).reshape(out.shape)
    grads = torch.autograd.grad((out * weight).sum(), params, allow_unused=True, materialize_grads=True)
    return out.detach(), grads


@pytest.mark.parametrize("which", ["actor", "critic"])
def test_networks_match_with_kernels_off(which):
    td = random_graph_batch(
        6,
        N,
        S,
        C,
        stage=torch.tensor([2, 2, 2, 2, 0, 1]),
        generator=torch.Generator().manual_seed(3),
        dtype=torch.float64,
    )
    if which == "actor":
        net, key = build_actor("equievo").networks, keys.LRF
    else:
        net, key = build_critic("equievo"), keys.STATE_VALUE
    fast, fast_grads = _network_outputs(net, td, key)
    with native.disabled():
        plain, plain_grads = _network_outputs(net, td, key)
    torch.testing.assert_close(fast, plain, **TOL)
    for a, b in zip(fast_grads, plain_grads, strict=True):
        torch.testing.assert_close(a, b, **TOL)


def test_missing_compiler_falls_back_with_a_log_line(monkeypatch, caplog, tmp_path):
    monkeypatch.setattr(native, "_state", {"library": None, "tried": False, "enabled": True})
    monkeypatch.setattr(native.shutil, "which", lambda name: None)
    monkeypatch.delenv("CC", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    with caplog.at_level(logging.WARNING, logger="equievo.modules.native"):
        assert native.library() is None
    assert "no C compiler" in caplog.text
    assert native.gram_slog(torch.randn(3, 3, 4, dtype=torch.float64), True) is None
    critic = build_critic("equievo")
    value = critic(random_graph_batch(3, N, S, C, generator=torch.Generator().manual_seed(0), dtype=torch.float64)).get(
        keys.STATE_VALUE
    )
    assert torch.isfinite(value).all()


@pytest.mark.parametrize(("k", "m"), [(1, 1), (6, 16), (16, 16), (16, 7)])
def test_basis_outer_matches_bmm(k, m):
    gen = torch.Generator().manual_seed(2)
    basis, grad = (
        torch.randn(30, 3, k, generator=gen, dtype=torch.float64),
        torch.randn(30, 3, m, generator=gen, dtype=torch.float64),
    )
    torch.testing.assert_close(native.basis_outer(basis, grad), basis.transpose(-1, -2) @ grad, **TOL)
    assert native.basis_outer(basis, grad[:, :2]) is None


def test_apply_basis_matches_matmul_with_gradients():
    gen = torch.Generator().manual_seed(4)
    basis = torch.randn(2, 9, 3, 16, generator=gen, dtype=torch.float64, requires_grad=True)
    coeff = torch.randn(2, 9, 16, 5, generator=gen, dtype=torch.float64, requires_grad=True)
    weight = torch.randn(2, 9, 3, 5, generator=gen, dtype=torch.float64)
    fast = apply_basis(basis, coeff)
    plain = basis @ coeff
    torch.testing.assert_close(fast, plain, **TOL)
    for a, b in zip(
        torch.autograd.grad((fast * weight).sum(), (basis, coeff)),
        torch.autograd.grad((plain * weight).sum(), (basis, coeff)),
        strict=True,
    ):
        torch.testing.assert_close(a, b, **TOL)
    assert torch.autograd.gradcheck(
        apply_basis, (basis[0, :3].detach().requires_grad_(), coeff[0, :3].detach().requires_grad_())
    )


def test_loading_the_kernels_keeps_denormals():
    """``-ffast-math`` at link time would add ``crtfastmath.o`` (flush-to-zero for the whole process)."""
    assert native.library() is not None
    tiny32, tiny64 = torch.tensor([1e-40], dtype=torch.float32), torch.tensor([1e-310], dtype=torch.float64)
    assert (tiny32 * 1.0).item() != 0.0 and (tiny64 * 1.0).item() != 0.0


@pytest.mark.parametrize(("k", "m"), [(1, 1), (6, 16), (16, 16), (16, 7), (5, 3)])
def test_basis_apply_and_basis_grad_match_bmm(k, m):
    # (16, 16) and (k, 16) run the kernels' constant-size loops, the others the general one
    gen = torch.Generator().manual_seed(5)
    basis = torch.randn(40, 3, k, generator=gen, dtype=torch.float64)
    coeff = torch.randn(40, k, m, generator=gen, dtype=torch.float64)
    grad = torch.randn(40, 3, m, generator=gen, dtype=torch.float64)
    torch.testing.assert_close(native.basis_apply(basis, coeff), torch.bmm(basis, coeff), **TOL)
    torch.testing.assert_close(native.basis_grad(grad, coeff), torch.bmm(grad, coeff.transpose(1, 2)), **TOL)
    # non-contiguous inputs are made contiguous, not misread
    torch.testing.assert_close(
        native.basis_apply(basis, coeff.transpose(1, 2).contiguous().transpose(1, 2)), torch.bmm(basis, coeff), **TOL
    )
    assert native.basis_apply(basis[:, :2], coeff) is None  # not 3-vectors
    assert native.basis_apply(basis, coeff[:-1]) is None  # row counts differ
    assert native.basis_grad(grad[:, :2], coeff) is None


def test_basis_apply_float32_at_its_precision():
    gen = torch.Generator().manual_seed(6)
    basis, coeff = torch.randn(500, 3, 16, generator=gen), torch.randn(500, 16, 16, generator=gen)
    grad = torch.randn(500, 3, 16, generator=gen)
    torch.testing.assert_close(
        native.basis_apply(basis, coeff), (basis.double() @ coeff.double()).float(), atol=1e-5, rtol=1e-5
    )
    torch.testing.assert_close(
        native.basis_grad(grad, coeff), (grad.double() @ coeff.double().transpose(1, 2)).float(), atol=1e-5, rtol=1e-5
    )


def test_basis_products_split_over_threads_match_one_call():
    gen = torch.Generator().manual_seed(7)
    n = native.SPLIT_MIN_ROWS * 2 + 3
    basis, coeff = torch.randn(n, 3, 16, generator=gen), torch.randn(n, 16, 16, generator=gen)
    grad = torch.randn(n, 3, 16, generator=gen)
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        one = native.basis_apply(basis, coeff), native.basis_grad(grad, coeff)
        torch.set_num_threads(3)
        split = native.basis_apply(basis, coeff), native.basis_grad(grad, coeff)
    finally:
        torch.set_num_threads(before)
    assert all(torch.equal(a, b) for a, b in zip(one, split, strict=True))


@pytest.mark.parametrize("mode", ["no_grad", "inference_mode"])
def test_apply_basis_without_a_graph_runs_the_kernel(monkeypatch, mode):
    calls = []
    kernel = native.basis_apply

    def counted(basis, coeff):
        calls.append(basis.shape)
        return kernel(basis, coeff)

    monkeypatch.setattr(native, "basis_apply", counted)
    gen = torch.Generator().manual_seed(8)
    basis = torch.randn(2, 7, 3, 6, generator=gen, dtype=torch.float64)
    coeff = torch.randn(2, 7, 6, 16, generator=gen, dtype=torch.float64)
    with getattr(torch, mode)():
        out = apply_basis(basis, coeff)
    torch.testing.assert_close(out, basis @ coeff, **TOL)
    assert calls == [torch.Size([14, 3, 6])]
    with native.disabled():
        torch.testing.assert_close(apply_basis(basis, coeff), basis @ coeff, **TOL)
    assert len(calls) == 1


def test_apply_basis_gradients_through_the_kernels_with_one_input_constant():
    gen = torch.Generator().manual_seed(9)
    basis = torch.randn(11, 3, 16, generator=gen, dtype=torch.float64)
    coeff = torch.randn(11, 16, 16, generator=gen, dtype=torch.float64)
    weight = torch.randn(11, 3, 16, generator=gen, dtype=torch.float64)
    for grad_of in ("basis", "coeff"):
        b = basis.clone().requires_grad_(grad_of == "basis")
        c = coeff.clone().requires_grad_(grad_of == "coeff")
        (fast,) = torch.autograd.grad((apply_basis(b, c) * weight).sum(), b if grad_of == "basis" else c)
        target = weight @ coeff.transpose(1, 2) if grad_of == "basis" else basis.transpose(1, 2) @ weight
        torch.testing.assert_close(fast, target, **TOL)


def _tanh_inputs(dtype, n=20_011):
    gen = torch.Generator().manual_seed(11)
    x = torch.randn(n, generator=gen, dtype=torch.float64) * torch.logspace(-6, 1.5, n, dtype=torch.float64)
    x[:4] = torch.tensor([0.0, -0.0, 30.0, -30.0], dtype=torch.float64)  # zero, saturation
    return x.to(dtype)


def test_tanh_kernel_matches_torch_float64():
    x = _tanh_inputs(torch.float64)
    out = native.tanh(x)
    torch.testing.assert_close(out, torch.tanh(x), atol=0, rtol=4e-16)
    assert torch.equal(out[:2].signbit(), torch.tensor([False, True]))  # tanh(-0) = -0


def test_tanh_kernel_float32_within_an_ulp_of_float64():
    x = _tanh_inputs(torch.float32)
    exact = torch.tanh(x.double())
    err = (native.tanh(x).double() - exact).abs() / exact.abs().clamp_min(1e-38)
    assert float(err.max()) <= torch.finfo(torch.float32).eps  # torch's own is at most 0.5 eps here
    assert native.tanh(x[:4].reshape(2, 2).t()) is not None  # non-contiguous input: copied, same values
    torch.testing.assert_close(native.tanh(x[:4].reshape(2, 2).t()), torch.tanh(x[:4].reshape(2, 2).t()))


def test_tanh_module_values_gradients_and_gradcheck():
    from equievo.modules.activations import Tanh, tanh

    gen = torch.Generator().manual_seed(12)
    x = (torch.randn(64, 70, generator=gen, dtype=torch.float64) * 3).requires_grad_()
    weight = torch.randn(64, 70, generator=gen, dtype=torch.float64)
    (fast_grad,) = torch.autograd.grad((Tanh()(x) * weight).sum(), x)
    (plain_grad,) = torch.autograd.grad((torch.tanh(x) * weight).sum(), x)
    torch.testing.assert_close(Tanh()(x), torch.tanh(x), atol=0, rtol=4e-16)
    torch.testing.assert_close(fast_grad, plain_grad, atol=1e-15, rtol=1e-14)
    assert torch.autograd.gradcheck(tanh, (x[:6, :5].detach().clone().requires_grad_(),))
    with native.disabled():
        assert torch.equal(Tanh()(x), torch.tanh(x))


@pytest.mark.parametrize("mode", ["grad", "no_grad"])
def test_graph_conv_and_value_mlp_run_the_tanh_kernel(monkeypatch, mode):
    calls = []
    kernel = native.tanh
    monkeypatch.setattr(native, "tanh", lambda x: calls.append(x.shape) or kernel(x))
    td = random_graph_batch(4, N, S, C, generator=torch.Generator().manual_seed(5), dtype=torch.float64)
    critic = build_critic("equievo")
    with torch.set_grad_enabled(mode == "grad"):
        critic(td)
    assert len(calls) == len(critic.gnn.layers) + 2  # every GraphConv layer, the two MLP hidden layers
