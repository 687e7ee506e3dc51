"""Test helpers: random morphology-graph observations and O_g(3) checks.

``random_graph_batch`` builds TensorDicts that follow docs/design.md §1-§3 (random
trees in topological order, padded to ``max_nodes``); ``random_og3_element`` draws an
element of ``O_g(3)`` (rotation about the gravity axis, optionally composed with a
reflection through a vertical plane) and a horizontal translation; ``apply_og3``
transforms every vector entry of an observation; ``assert_invariant`` and
``assert_equivariant`` check a function against such a transformation in the spirit
of e3nn's ``assert_equivariant``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey

from equievo import keys

#: Vector keys of the observation (rotate with the scene); GRAVITY is fixed by O_g(3).
VECTOR_KEYS: dict[NestedKey, int] = {keys.NODE_VECTORS: -2, keys.NODE_POSITIONS: -1, keys.GOAL: -1}


def default_atol(dtype: torch.dtype) -> float:
    """Tolerance of the invariance checks: 1e-5 in float64, 1e-4 in float32."""
    return 1e-5 if dtype == torch.float64 else 1e-4


def random_parents(batch: int, max_nodes: int, num_nodes: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
    """Random trees in topological order: node ``i`` gets a parent in ``[0, i)``.

    Args:
        batch: ``B``. max_nodes: ``N``.
        num_nodes: ``[B]`` real node counts (>= 1).
        generator: random generator.

    Returns:
        ``[B, N]`` int64 parents, ``-1`` for the root and padding.
    """
    idx = torch.arange(max_nodes)
    parent = (torch.rand(batch, max_nodes, generator=generator) * idx).long()
    parent = torch.where(idx < num_nodes[:, None], parent, -1)
    parent[:, 0] = -1
    return parent


def random_graph_batch(
    batch_size: int = 4,
    max_nodes: int = 8,
    num_scalars: int = 6,
    num_vectors: int = 4,
    attribute_dim: int = 5,
    min_nodes: int = 1,
    stage: int | torch.Tensor | None = None,
    generator: torch.Generator | None = None,
    dtype: torch.dtype = torch.float32,
) -> TensorDict:
    """A random padded graph observation following docs/design.md.

    Node vectors' channel 0 is the node position (minus the root's); the goal is
    also stored in channel ``min(4, C - 1)`` of every node as ``goal - p_i`` when
    ``C >= 5``. Scalars are random, the ``STRUCTURE_MASK`` random with no-op always
    valid. Padding rows are zero.

    Args:
        batch_size: ``B``.
        max_nodes: ``N``.
        num_scalars: ``S``.
        num_vectors: ``C``.
        attribute_dim: ``A`` (width of ``ATTRIBUTE_ACTION``).
        min_nodes: smallest real node count.
        stage: stage id(s) ``[B]``; ``None`` draws random stages.
        generator: random generator (default: seeded 0).
        dtype: float dtype.

    Returns:
        TensorDict with batch size ``[B]``.
    """
    gen = generator if generator is not None else torch.Generator().manual_seed(0)
    b, n = batch_size, max_nodes
    num_nodes = torch.randint(min_nodes, n + 1, (b,), generator=gen)
    mask = torch.arange(n) < num_nodes[:, None]
    fmask = mask.to(dtype)
    parent = random_parents(b, n, num_nodes, gen)
    positions = torch.randn(b, n, 3, generator=gen, dtype=dtype) * fmask[..., None]
    positions[:, 0] = 0.0
    vectors = torch.randn(b, n, 3, num_vectors, generator=gen, dtype=dtype)
    vectors[..., 0] = positions
    goal = torch.randn(b, 3, generator=gen, dtype=dtype) * 3.0
    if num_vectors >= 5:
        vectors[..., 4] = goal[:, None] - positions
    vectors = vectors * fmask[..., None, None]
    scalars = torch.randn(b, n, num_scalars, generator=gen, dtype=dtype) * fmask[..., None]
    depth = torch.zeros(b, n, dtype=torch.long)
    for i in range(1, n):  # topological order: parents precede children (test helper only)
        depth[:, i] = torch.where(parent[:, i] >= 0, depth.gather(1, parent[:, i : i + 1].clamp(min=0))[:, 0] + 1, 0)
    joint = (torch.rand(b, n, 3, generator=gen) < 0.6) & mask[..., None]
    joint[:, 0] = False
    structure_mask = (torch.rand(b, n, 3, generator=gen) < 0.6) & mask[..., None]
    structure_mask[..., 0] = mask
    if stage is None:
        stage = torch.randint(0, 3, (b,), generator=gen)
    stage = torch.as_tensor(stage, dtype=torch.long).expand(b).clone()
    gravity = torch.tensor([0.0, 0.0, -1.0], dtype=dtype).expand(b, 3).clone()
    zeros_left = torch.zeros(b, dtype=torch.long)
    return TensorDict(
        {
            keys.NODE_MASK: mask,
            keys.PARENT: parent,
            keys.DEPTH: depth,
            keys.JOINT_MASK: joint,
            keys.NODE_SCALARS: scalars,
            keys.NODE_VECTORS: vectors,
            keys.NODE_POSITIONS: positions,
            keys.GRAVITY: gravity,
            keys.GOAL: goal,
            keys.ACTUATOR_MASK: joint.clone(),
            keys.STAGE: stage,
            keys.STRUCTURE_STEPS_LEFT: zeros_left,
            keys.ATTRIBUTE_STEPS_LEFT: zeros_left.clone(),
            keys.STRUCTURE_MASK: structure_mask,
            keys.ACTION: torch.zeros(b, n, 3, dtype=dtype),
            keys.STRUCTURE_ACTION: torch.zeros(b, n, dtype=torch.long),
            keys.ATTRIBUTE_ACTION: torch.zeros(b, n, attribute_dim, dtype=dtype),
        },
        batch_size=[b],
    )


def rotation_z(angle: torch.Tensor | float, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """Rotation by ``angle`` about the gravity (z) axis, ``[3, 3]``."""
    a = torch.as_tensor(angle, dtype=dtype)
    c, s = torch.cos(a), torch.sin(a)
    one, zero = torch.ones((), dtype=dtype), torch.zeros((), dtype=dtype)
    return torch.stack([torch.stack([c, -s, zero]), torch.stack([s, c, zero]), torch.stack([zero, zero, one])])


def rotation_x(angle: float, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """Rotation about the horizontal x axis (not in O_g(3)); for negative controls."""
    c, s = math.cos(angle), math.sin(angle)
    return torch.tensor([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]], dtype=dtype)


def random_og3_element(
    generator: torch.Generator | None = None,
    dtype: torch.dtype = torch.float32,
    reflect: bool | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """A random ``R`` in ``O_g(3)`` (``g = -z``) and horizontal translation ``t``.

    Args:
        generator: random generator.
        dtype: float dtype.
        reflect: compose with the reflection ``y -> -y`` (a vertical plane); ``None``
            draws it at random.

    Returns:
        ``(R [3, 3], t [3])`` with ``R g = g`` and ``t`` horizontal.
    """
    gen = generator if generator is not None else torch.Generator().manual_seed(0)
    angle = float(torch.rand((), generator=gen)) * 2 * math.pi
    rot = rotation_z(angle, dtype)
    if reflect is None:
        reflect = bool(torch.rand((), generator=gen) < 0.5)
    if reflect:
        rot = rot @ torch.diag(torch.tensor([1.0, -1.0, 1.0], dtype=dtype))
    t = torch.randn(3, generator=gen, dtype=dtype) * 2.0
    t[2] = 0.0
    return rot, t


def apply_og3(
    td: TensorDictBase,
    rotation: torch.Tensor,
    translation: torch.Tensor | None = None,
    vector_keys: Mapping[NestedKey, int] | None = None,
    point_keys: Sequence[NestedKey] = (),
) -> TensorDictBase:
    """Applies ``x -> R x`` to every vector entry (and ``x -> R x + t`` to point keys).

    The observation's vectors are all differences (positions minus the root's,
    goal minus root), so a translation of the scene changes none of them: on an
    observation, translation invariance holds by construction and cannot be tested
    here. Test it on the physical scene instead (translate the MuJoCo state and the
    goal, observe again; ``tests/modules/test_env_invariance.py`` does). A
    ``translation`` is therefore refused unless ``point_keys`` names the absolute
    positions it moves. ``GRAVITY`` is left unchanged (``R g = g`` for ``R`` in
    ``O_g(3)``).

    Args:
        td: TensorDict to transform (cloned).
        rotation: ``[3, 3]`` or ``[B, 3, 3]``.
        translation: ``[3]`` horizontal translation for ``point_keys``.
        vector_keys: key -> axis of the 3D coordinate (default ``VECTOR_KEYS``).
        point_keys: keys of absolute points ``[..., 3]``.

    Returns:
        The transformed clone.

    Raises:
        ValueError: ``translation`` is given but ``point_keys`` is empty (the
            translation would silently change nothing).
    """
    if translation is not None and not point_keys:
        raise ValueError(
            "apply_og3: a translation was given but point_keys is empty, so it would move nothing; "
            "observation vectors are differences (translation-invariant by construction): translate "
            "the physical scene instead, or name the absolute-position keys in point_keys"
        )
    out = td.clone()
    vector_keys = VECTOR_KEYS if vector_keys is None else vector_keys
    for key, axis in vector_keys.items():
        value = out.get(key, None)
        if value is not None:
            out.set(key, rotate(value, rotation.to(value.dtype), axis))
    for key in point_keys:
        value = out.get(key)
        shift = 0.0 if translation is None else translation.to(value.dtype)
        out.set(key, rotate(value, rotation.to(value.dtype), -1) + shift)
    return out


def rotate(x: torch.Tensor, rotation: torch.Tensor, axis: int) -> torch.Tensor:
    """Rotates the 3D coordinate axis ``axis`` of ``x`` by ``rotation`` (``[3, 3]`` or ``[B, 3, 3]``)."""
    moved = x.movedim(axis, -1)
    if rotation.ndim == 3:
        shape = (rotation.shape[0],) + (1,) * (moved.ndim - 2) + (3, 3)
        out = (rotation.reshape(shape) @ moved.unsqueeze(-1)).squeeze(-1)
    else:
        out = moved @ rotation.T
    return out.movedim(-1, axis)


def _as_tuple(x) -> tuple:
    if isinstance(x, TensorDictBase):
        return tuple(x.get(k) for k in sorted(x.keys(True, True), key=str))
    return tuple(x) if isinstance(x, (tuple, list)) else (x,)


def max_abs_difference(a, b) -> float:
    """Largest absolute difference between two outputs (tensor, tuple or TensorDict)."""
    diffs = [
        (x.double() - y.double()).abs().max().item()
        for x, y in zip(_as_tuple(a), _as_tuple(b), strict=True)
        if x.numel()
    ]
    return max(diffs) if diffs else 0.0


def assert_invariant(
    fn: Callable[[TensorDictBase], object],
    td: TensorDictBase,
    rotation: torch.Tensor,
    translation: torch.Tensor | None = None,
    atol: float | None = None,
    **apply_kwargs,
) -> float:
    """Checks ``fn(g . td) == fn(td)``.

    Args:
        fn: maps a TensorDict to a tensor, a tuple of tensors or a TensorDict.
        td: input TensorDict.
        rotation: ``R`` (``[3, 3]`` / ``[B, 3, 3]``).
        translation: optional ``t``.
        atol: tolerance (default ``default_atol`` of the first float tensor).
        **apply_kwargs: forwarded to ``apply_og3``.

    Returns:
        The measured max abs difference.

    Raises:
        AssertionError: if it exceeds ``atol``.
    """
    ref = fn(td.clone())
    out = fn(apply_og3(td, rotation, translation, **apply_kwargs))
    atol = default_atol(td.get(keys.NODE_VECTORS).dtype) if atol is None else atol
    err = max_abs_difference(ref, out)
    assert err <= atol, f"not invariant: max abs difference {err:.3e} > atol {atol:.1e}"
    return err


def assert_equivariant(
    fn: Callable[..., object],
    inputs: Sequence[torch.Tensor],
    input_axes: Sequence[int | None],
    output_axes: Sequence[int | None],
    rotation: torch.Tensor,
    atol: float | None = None,
) -> float:
    """Checks ``fn(R . x) == R . fn(x)`` for tensors with a 3D coordinate axis.

    Args:
        fn: function of ``inputs`` returning a tensor or tuple of tensors.
        inputs: positional inputs.
        input_axes: per input, the coordinate axis to rotate, or ``None`` (invariant).
        output_axes: per output, the coordinate axis, or ``None`` (must be invariant).
        rotation: ``[3, 3]``.
        atol: tolerance (default by the first float input's dtype).

    Returns:
        The measured max abs difference.

    Raises:
        AssertionError: if it exceeds ``atol``.
    """

    def transform(xs, axes):
        return tuple(x if a is None else rotate(x, rotation.to(x.dtype), a) for x, a in zip(xs, axes, strict=True))

    ref = transform(_as_tuple(fn(*inputs)), output_axes)
    out = _as_tuple(fn(*transform(inputs, input_axes)))
    dtype = next(x.dtype for x in inputs if x.is_floating_point())
    atol = default_atol(dtype) if atol is None else atol
    err = max_abs_difference(ref, out)
    assert err <= atol, f"not equivariant: max abs difference {err:.3e} > atol {atol:.1e}"
    return err
