"""LRF (Eqs. 5-12), its degenerate-input guard, and the hand-crafted frames."""

from __future__ import annotations

import pytest
import torch

from equievo import keys
from equievo.modules import GoalFrame, HeadingFrame, IdentityFrame, LocalReferenceFrame, canonicalize
from equievo.modules.frames import orthonormal_frame
from equievo.testing import assert_equivariant, random_graph_batch, random_og3_element, rotation_x

FRAME_ARGS = (
    keys.NODE_VECTORS,
    keys.NODE_SCALARS,
    keys.NODE_POSITIONS,
    keys.GRAVITY,
    keys.PARENT,
    keys.NODE_MASK,
    keys.GOAL,
)
FRAME_AXES = [-2, None, -1, None, None, None, -1]


def args(td):
    return [td.get(k) for k in FRAME_ARGS]


def make(name):
    return {
        "learned": lambda: LocalReferenceFrame(5, 6),
        "goal": lambda: GoalFrame(),
        "heading": lambda: HeadingFrame(heading_channel=2),
    }[name]()


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize("name", ["learned", "goal", "heading"])
@pytest.mark.parametrize("reflect", [False, True])
def test_frames_orthonormal_and_equivariant(dtype, name, reflect):
    torch.manual_seed(0)
    td = random_graph_batch(6, 8, 6, 5, dtype=dtype, generator=torch.Generator().manual_seed(4))
    frame = make(name).to(dtype)
    o = frame(*args(td))
    eye = torch.eye(3, dtype=dtype).expand(6, 3, 3)
    torch.testing.assert_close(o.transpose(1, 2) @ o, eye, atol=1e-5, rtol=0)
    torch.testing.assert_close(o[..., 2], torch.tensor([0.0, 0.0, 1.0], dtype=dtype).expand(6, 3))
    rot, _ = random_og3_element(torch.Generator().manual_seed(5), dtype, reflect=reflect)
    assert_equivariant(frame, args(td), FRAME_AXES, [-2], rot)  # O' = R O (columns rotate)


def test_reflection_flips_handedness():
    """Eq. 11 (not a cross product): a reflected scene gives a reflected frame."""
    td = random_graph_batch(4, 8, 6, 5, dtype=torch.float64)
    frame = LocalReferenceFrame(5, 6).double()
    rot, _ = random_og3_element(torch.Generator().manual_seed(1), torch.float64, reflect=True)
    from equievo.testing import apply_og3

    d0 = torch.linalg.det(frame(*args(td)))
    d1 = torch.linalg.det(frame(*args(apply_og3(td, rot))))
    torch.testing.assert_close(d1, -d0)


def test_canonicalize_invariant():
    td = random_graph_batch(4, 8, 6, 5, dtype=torch.float64)
    frame = LocalReferenceFrame(5, 6).double()
    rot, _ = random_og3_element(torch.Generator().manual_seed(2), torch.float64)

    def canon(z, h, p, g, parent, mask, goal):
        return canonicalize(frame(z, h, p, g, parent, mask, goal), z)

    assert_equivariant(canon, args(td), FRAME_AXES, [None], rot)
    with pytest.raises(AssertionError):
        assert_equivariant(canon, args(td), FRAME_AXES, [None], rotation_x(0.4, torch.float64))


def test_gram_schmidt_values():
    g = torch.tensor([[0.0, 0.0, -1.0]])
    o = orthonormal_frame(torch.tensor([[2.0, 0.0, 5.0]]), torch.tensor([[1.0, -3.0, 1.0]]), g)
    torch.testing.assert_close(o[0], torch.tensor([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 1.0]]))


def test_degenerate_u_uses_equivariant_fallback():
    g = torch.tensor([[0.0, 0.0, -1.0]], dtype=torch.float64)
    u = torch.tensor([[0.0, 0.0, 3.0]], dtype=torch.float64, requires_grad=True)  # vertical: no horizontal part
    v = torch.tensor([[0.0, 2.0, 0.0]], dtype=torch.float64)
    o = orthonormal_frame(u, v, g)
    assert torch.isfinite(o).all()
    torch.testing.assert_close(o[0, :, 0], torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64))  # e1 from v
    o.sum().backward()
    assert torch.isfinite(u.grad).all()


def test_all_zero_inputs_finite():
    g = torch.tensor([[0.0, 0.0, -1.0]])
    zero = torch.zeros(1, 3, requires_grad=True)
    o = orthonormal_frame(zero, zero, g, torch.zeros(1, 3, 2))
    assert torch.isfinite(o).all()
    torch.testing.assert_close(o[0].T @ o[0], torch.eye(3))
    o.sum().backward()
    assert torch.isfinite(zero.grad).all()


def test_lrf_zero_vectors_finite():
    """A design-stage-like graph with all vectors zero gives a finite frame."""
    td = random_graph_batch(3, 6, 6, 5)
    for key in (keys.NODE_VECTORS, keys.NODE_POSITIONS, keys.GOAL):
        td.set(key, torch.zeros_like(td.get(key)))
    frame = LocalReferenceFrame(5, 6)
    o = frame(*args(td))
    assert torch.isfinite(o).all()


def test_goal_frame_e1_is_goal_direction():
    td = random_graph_batch(3, 6, 6, 5, dtype=torch.float64)
    o = GoalFrame()(*args(td))
    goal = td.get(keys.GOAL).clone()
    goal[:, 2] = 0
    torch.testing.assert_close(o[..., 0], goal / goal.norm(dim=-1, keepdim=True), atol=1e-6, rtol=0)
    with pytest.raises(ValueError, match="goal"):
        GoalFrame()(*args(td)[:-1])


def test_identity_frame():
    td = random_graph_batch(3, 6, 6, 5)
    torch.testing.assert_close(IdentityFrame()(*args(td)), torch.eye(3).expand(3, 3, 3))
