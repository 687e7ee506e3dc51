"""The graph observation's channel layout: the contract between the envs and the networks.

The envs write ``keys.NODE_SCALARS`` and ``keys.NODE_VECTORS`` in this layout
(``equievo.envs.morphology.observation``); the networks read it (``equievo.modules``).
It lives on the ground floor beside :mod:`equievo.keys` so that neither side imports
the other.

``NODE_SCALARS`` ``[B, N, S]``, ``S = 26`` invariant scalars per node (``SCALAR_LAYOUT``):

====== ===== ==================================================================
index  size  content
====== ===== ==================================================================
0:3    3     hinge angles (rad), hinge k of the node's joint to its parent
3:6    3     hinge velocities (rad/s)
6:9    3     hinge mask (1.0 where hinge k exists)
9      1     node height z: world z of the body origin
10:13  3     bone vector in the parent's frame (morphology attribute)
13     1     bone length
14     1     limb radius (root: torso radius)
15:18  3     gear of hinge k
18:24  6     hinge ranges, ``[low0, high0, low1, high1, low2, high2]`` (rad)
24     1     depth in the tree
25     1     is-root (1.0 for node 0)
====== ===== ==================================================================

``NODE_VECTORS`` ``[B, N, 3, C]``, ``C = 9`` world-frame vectors per node, xyz on dim 2,
channels on the last dim (``VECTOR_LAYOUT``):

====== ==================================================================
index  content
====== ==================================================================
0      body origin minus root origin
1      linear velocity of the body origin (world frame, from ``cvel``)
2      angular velocity of the body (world frame)
3      bone vector in world: the body frame times the bone (the limb's current axis)
4      target (goal) position minus body origin
5:8    hinge k's axis in world (zero where the hinge is absent)
8      heading: the body's x axis in world (the root's is the agent's heading)
====== ==================================================================

Parity under a physical mirror (docs/design.md "Reflections"): ``PSEUDOVECTOR_CHANNELS``,
``PSEUDOSCALAR_INDICES`` and :func:`channel_parity`.
"""

from __future__ import annotations

SCALAR_LAYOUT: dict[str, slice] = {
    "joint_position": slice(0, 3),
    "joint_velocity": slice(3, 6),
    "hinge_mask": slice(6, 9),
    "height": slice(9, 10),
    "bone": slice(10, 13),
    "bone_length": slice(13, 14),
    "radius": slice(14, 15),
    "gear": slice(15, 18),
    "range": slice(18, 24),
    "depth": slice(24, 25),
    "is_root": slice(25, 26),
}
"""Channel slices of ``NODE_SCALARS``."""
NUM_SCALARS = 26

VECTOR_LAYOUT: dict[str, slice] = {
    "position": slice(0, 1),
    "linear_velocity": slice(1, 2),
    "angular_velocity": slice(2, 3),
    "bone": slice(3, 4),
    "target": slice(4, 5),
    "hinge_axes": slice(5, 8),
    "heading": slice(8, 9),
}
"""Channel slices of ``NODE_VECTORS`` (last dim)."""
NUM_VECTORS = 9
VECTOR_CHANNEL_NAMES: tuple[str, ...] = tuple(
    name if s.stop - s.start == 1 else f"{name}{k}"
    for name, s in VECTOR_LAYOUT.items()
    for k in range(s.stop - s.start)
)
"""One name per ``NODE_VECTORS`` channel (``"hinge_axes0"`` ... for multi-channel slices)."""


PSEUDOVECTOR_CHANNELS: tuple[str, ...] = ("angular_velocity", "hinge_axes")
"""``VECTOR_LAYOUT`` entries that are pseudovectors under a physical mirror (``-R z``).

With the mirrored body built as ``equievo.testing.mirror`` does (hinge axes ``-S a``,
docs/design.md "Reflections"): the angular velocity and the world hinge axes map to
``-R z``; every other channel is a vector (``R z``)."""

PSEUDOSCALAR_INDICES: tuple[int, ...] = (SCALAR_LAYOUT["bone"].start + 1,)
"""``NODE_SCALARS`` columns that change sign under a physical mirror: the ``y``
component of the bone in the parent's frame (the body mirror is ``S = diag(1, -1, 1)``).
Hinge angles, velocities, ranges and gears keep their values (they are scalars)."""


def channel_parity(
    num_scalars: int = NUM_SCALARS, num_vectors: int = NUM_VECTORS
) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """Per-channel parity (``+1`` true, ``-1`` pseudo) of a graph observation.

    The first ``NUM_SCALARS`` / ``NUM_VECTORS`` channels follow this module's layout;
    channels past them (the task extras, e.g. Ants Sumo's arena radius, arena centre
    and opponent velocity) are true scalars and vectors.

    Args:
        num_scalars: ``S`` (at least ``NUM_SCALARS``).
        num_vectors: ``C`` (at least ``NUM_VECTORS``).

    Returns:
        ``(scalar_parity [S], vector_parity [C])`` tuples of ``+1`` / ``-1``.

    Raises:
        ValueError: fewer channels than the layout.
    """
    if num_scalars < NUM_SCALARS or num_vectors < NUM_VECTORS:
        raise ValueError(
            f"channel_parity: expected at least {NUM_SCALARS} scalars and {NUM_VECTORS} vector channels "
            f"(the graph observation layout), got {num_scalars} and {num_vectors}"
        )
    scalars = [-1 if i in PSEUDOSCALAR_INDICES else 1 for i in range(num_scalars)]
    vectors = [1] * num_vectors
    for name in PSEUDOVECTOR_CHANNELS:
        for c in range(VECTOR_LAYOUT[name].start, VECTOR_LAYOUT[name].stop):
            vectors[c] = -1
    return tuple(scalars), tuple(vectors)


__all__ = [
    "NUM_SCALARS",
    "NUM_VECTORS",
    "PSEUDOSCALAR_INDICES",
    "PSEUDOVECTOR_CHANNELS",
    "SCALAR_LAYOUT",
    "VECTOR_CHANNEL_NAMES",
    "VECTOR_LAYOUT",
    "channel_parity",
]
