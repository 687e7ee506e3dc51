"""The frame kernel of ``equievo.modules.native`` (the policy call's ``orthonormal_frame``) is bitwise
the torch ops' frame, on every branch of the guard, in float32 and float64; with a graph the torch
ops run (the PPO update's path is unchanged)."""

from __future__ import annotations

import pytest
import torch
from module_helpers import N, build_actor, deterministic_outputs, padded_graph

from equievo.modules import native
from equievo.modules.frames import orthonormal_frame

pytestmark = pytest.mark.skipif(native.library() is None, reason="no C compiler: the kernels are not built")


def _candidates(n: int, k: int, dtype: torch.dtype, seed: int = 0):
    """Random candidates with rows on each branch of the guard."""
    gen = torch.Generator().manual_seed(seed)
    u, v, g = (torch.randn(n, 3, generator=gen, dtype=dtype) for _ in range(3))
    fb = torch.randn(n, 3, k, generator=gen, dtype=dtype)
    vertical = g * 2.0
    u[0:8] = vertical[0:8]  # u has no horizontal part: v blends in
    u[8:16], v[8:16] = vertical[8:16], vertical[8:16]  # u and v vertical: the fallbacks blend in
    u[16:24], v[16:24], fb[16:24] = vertical[16:24], vertical[16:24], 0.0  # nothing horizontal: world x
    fb[24:32] = 0.0
    u[24:32], v[24:32] = vertical[24:32], vertical[24:32] + 1e-3 * torch.randn(8, 3, generator=gen, dtype=dtype)
    v[32:40] = u[32:40] * 3.0  # v parallel to u: e2 from the fallbacks
    v[40:48], fb[40:48] = u[40:48], u[40:48, :, None].expand(-1, -1, k) * 0.5  # all in one plane: e3 x e1
    u[48:56] *= 1e-5  # tiny u: the blend weight matters
    g[56:60] = torch.tensor([0.0, 0.0, -9.81], dtype=dtype)
    return u, v, g, fb


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("n,k", [(64, 6), (40, 0), (1, 3), (5000, 6)])
def test_the_kernel_frame_is_bitwise_the_torch_frame(dtype, n, k):
    u, v, g, fb = _candidates(max(n, 64), k, dtype)
    u, v, g, fb = u[:n], v[:n], g[:n], fb[:n]
    with torch.no_grad():
        with native.disabled():
            plain = orthonormal_frame(u, v, g, fb if k else None)
        fast = native.orthonormal_frame(u, v, g, fb, 1e-8, 1e-12)
        through = orthonormal_frame(u, v, g, fb if k else None)
    assert fast is not None
    assert torch.equal(fast, plain) and torch.equal(through, plain)


def test_the_kernel_frame_on_non_contiguous_inputs():
    u, v, g, fb = _candidates(64, 6, torch.float64)
    wide = torch.stack([fb, fb], dim=-1)[..., 0]  # a strided view, equal to fb
    with torch.no_grad(), native.disabled():
        plain = orthonormal_frame(u, v, g, fb)
    assert torch.equal(native.orthonormal_frame(u.t().contiguous().t(), v, g, wide, 1e-8, 1e-12), plain)


def test_not_applicable_returns_none():
    u, v, g, fb = _candidates(64, 6, torch.float64)
    assert native.orthonormal_frame(u[None], v[None], g[None], fb[None], 1e-8, 1e-12) is None  # batch dims
    assert native.orthonormal_frame(u, v.float(), g, fb, 1e-8, 1e-12) is None  # mixed dtypes
    assert native.orthonormal_frame(u, v, g, fb[:, :2], 1e-8, 1e-12) is None  # not [B, 3, K]
    assert native.orthonormal_frame(u.half(), v.half(), g.half(), fb.half(), 1e-8, 1e-12) is None


def test_with_a_graph_the_torch_ops_run(monkeypatch):
    def refuse(*args, **kwargs):
        raise AssertionError("the kernel ran with a graph")

    monkeypatch.setattr(native, "orthonormal_frame", refuse)
    u, v, g, fb = _candidates(64, 6, torch.float64)
    u.requires_grad_(True)
    orthonormal_frame(u, v, g, fb).sum().backward()
    assert u.grad is not None
    with pytest.raises(AssertionError, match="the kernel ran"), torch.no_grad():
        orthonormal_frame(u, v, g, fb)


@pytest.mark.parametrize("frame", ["learned", "goal", "heading"])
def test_actor_outputs_with_the_kernel_equal_those_without(monkeypatch, frame):
    method = "equievo" if frame == "learned" else "evo"
    actor = build_actor(method, frame=frame, heading_channel=2)
    td = padded_graph(9, 6, N, seed=2)
    outputs = deterministic_outputs(actor)
    calls = []
    kernel = native.orthonormal_frame
    monkeypatch.setattr(native, "orthonormal_frame", lambda *a: calls.append(1) or kernel(*a))
    fast = outputs(td)
    assert calls  # the policy call ran the kernel
    monkeypatch.setattr(native, "orthonormal_frame", lambda *a: None)  # the torch ops (the other kernels stay on)
    plain = outputs(td)
    for x, y in zip(fast, plain, strict=True):
        assert torch.equal(x, y)
