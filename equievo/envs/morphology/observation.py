"""The subequivariant graph observation (docs/design.md §2), built for a whole batch.

Inputs are padded per-node tensors (``BodyState``) gathered from MuJoCo for all
elements at once, or computed from a morphology in its rest pose; every function is a
fixed set of tensor ops over ``[B, N, ...]`` with no Python loop over elements or nodes.

The channel layout of ``NODE_SCALARS`` ``[B, N, S]`` and ``NODE_VECTORS`` ``[B, N, 3, C]``
(``SCALAR_LAYOUT``, ``VECTOR_LAYOUT``, the parity tables) is :mod:`equievo.channels`.

All entries are zero on padding rows. Scalars are invariant and vectors equivariant
under any rotation about the gravity axis (and under the *formal* reflection of every
vector, as the paper treats reflections; a physically mirrored body is different:
``PSEUDOVECTOR_CHANNELS``, ``PSEUDOSCALAR_INDICES`` and docs/design.md "Reflections"):
heights, lengths and morphology attributes are frame-free, and every vector comes from
world-frame quantities (never the free joint's body-frame ``qvel[3:6]``, docs/design.md §2).
During design stages (rest pose) the dynamic entries are zero and the target channels
(channel 4 and ``GOAL``) are zero too, since no goal is drawn before control starts.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import torch
from tensordict import TensorDictBase

from equievo import keys
from equievo.channels import NUM_VECTORS, SCALAR_LAYOUT, VECTOR_LAYOUT
from equievo.envs.morphology.tree import (
    BONE_KEY,
    DEPTH_KEY,
    GEAR_KEY,
    JOINT_AXIS_KEY,
    JOINT_MASK_KEY,
    JOINT_RANGE_KEY,
    NODE_MASK_KEY,
    PARENT_KEY,
    RADIUS_KEY,
)


@dataclass
class BodyState:
    """Per-node kinematic state of a batch, world frame, padded to ``N`` nodes.

    Attributes:
        position: ``[B, N, 3]`` body origins.
        rotation: ``[B, N, 3, 3]`` body frames (columns are the body axes in world).
        linear_velocity: ``[B, N, 3]`` velocity of each body origin.
        angular_velocity: ``[B, N, 3]`` angular velocity of each body.
        joint_position: ``[B, N, 3]`` hinge angles (zero where absent).
        joint_velocity: ``[B, N, 3]`` hinge velocities (zero where absent).
    """

    position: torch.Tensor
    rotation: torch.Tensor
    linear_velocity: torch.Tensor
    angular_velocity: torch.Tensor
    joint_position: torch.Tensor
    joint_velocity: torch.Tensor

    def finite(self) -> torch.Tensor:
        """``[B]`` bool: every entry of the element is finite."""
        flat = [getattr(self, f.name).flatten(1) for f in fields(self)]
        return torch.isfinite(torch.cat(flat, dim=1)).all(dim=1)

    def where(self, keep: torch.Tensor, other: BodyState) -> BodyState:
        """Per element: this state where ``keep`` ``[B]`` is true, else ``other``'s."""
        out = {}
        for f in fields(self):
            mine = getattr(self, f.name)
            shape = (-1,) + (1,) * (mine.dim() - 1)
            out[f.name] = torch.where(keep.view(shape), mine, getattr(other, f.name))
        return BodyState(**out)

    def zeros_like(self) -> BodyState:
        """A state of zeros with the same shapes."""
        return BodyState(**{f.name: torch.zeros_like(getattr(self, f.name)) for f in fields(self)})

    def zero_non_finite(self) -> tuple[BodyState, torch.Tensor]:
        """Zeroes every element that holds a non-finite entry.

        Returns:
            The cleaned state and the ``[B]`` finite mask (before cleaning).
        """
        finite = self.finite()
        if bool(finite.all()):
            return self, finite
        return self.where(finite, self.zeros_like()), finite


def rest_pose_state(morphology: TensorDictBase) -> BodyState:
    """The rest pose of a batch of morphologies, standing on ``z = 0``, root at the origin in xy.

    Body frames are the identity (rest orientation relative to the parent), origins
    follow the bones (``origin_i = origin_parent + bone_parent``), and the root is
    lifted so the lowest limb point touches the floor (as ``Morphology.rest_height``).
    Velocities and hinge angles are zero.

    Args:
        morphology: ``[B]`` TensorDict with the morphology leaves (docs/design.md §1).

    Returns:
        The rest-pose ``BodyState``.
    """
    mask = morphology[NODE_MASK_KEY]
    parent = morphology[PARENT_KEY]
    bone = morphology[BONE_KEY].float()
    radius = morphology[RADIUS_KEY].float()
    depth = morphology[DEPTH_KEY]
    b, n = mask.shape
    has_parent = (mask & (parent >= 0)).unsqueeze(-1)
    safe_parent = parent.clamp_min(0).unsqueeze(-1).expand(b, n, 3)
    parent_bone = torch.gather(bone, 1, safe_parent)
    origin = torch.zeros(b, n, 3, dtype=bone.dtype)
    # After r passes every node of depth <= r has its final origin (parents precede children).
    for _ in range(int(depth.max()) if depth.numel() else 0):
        origin = torch.where(has_parent, torch.gather(origin, 1, safe_parent) + parent_bone, 0.0)
    low = torch.minimum(origin[..., 2], origin[..., 2] + bone[..., 2]) - radius
    low = torch.where(mask, low, torch.inf)
    origin = origin.clone()
    origin[..., 2] -= low.min(dim=1).values.unsqueeze(1)
    origin = origin * mask.unsqueeze(-1)
    zeros3 = torch.zeros(b, n, 3, dtype=bone.dtype)
    rotation = torch.eye(3, dtype=bone.dtype).expand(b, n, 3, 3).clone()
    return BodyState(origin, rotation, zeros3, zeros3.clone(), zeros3.clone(), zeros3.clone())


@dataclass
class MorphologyStatics:
    """The parts of the graph observation that depend on the morphology only.

    Computed once per morphology (``morphology_statics``) and reused at every step
    until the morphology changes; ``graph_observation_from_statics`` adds the state.

    Attributes:
        node: ``[B, N, 1]`` float32, 1.0 on real nodes.
        hinge_node: ``[B, N, 3]`` float32, 1.0 where hinge k exists on a real node.
        real_rows: ``[R]`` int64 flat indices (``b * N + node``) of the real nodes.
        frames: ``[R, 3, 4]`` float32 body-frame columns of the real nodes: the bone
            (in the parent's frame), then the hinge axes (``JOINT_AXIS`` rows).
        axes_mask: ``[B, N, 1, 3]`` float32, ``hinge_node`` over the axis columns.
        scalars: ``[B, N, S]`` float32 ``NODE_SCALARS`` with the state channels
            (hinge angles and velocities, height) zero, padding zero.
    """

    node: torch.Tensor
    hinge_node: torch.Tensor
    real_rows: torch.Tensor
    frames: torch.Tensor
    axes_mask: torch.Tensor
    scalars: torch.Tensor


_STATE_SCALARS = ("joint_position", "joint_velocity", "height")


def morphology_statics(morphology: TensorDictBase, dtype: torch.dtype = torch.float32) -> MorphologyStatics:
    """The morphology-only parts of the observation of a batch (see ``MorphologyStatics``).

    Args:
        morphology: ``[B]`` TensorDict with the morphology leaves.
        dtype: floating dtype of the statics, and so of the observation built from
            them (the envs use float32; float64 serves exact checks).

    Returns:
        The statics in ``dtype``.
    """
    mask = morphology[NODE_MASK_KEY]
    node = mask.unsqueeze(-1).to(dtype)
    hinge = morphology[JOINT_MASK_KEY].to(dtype)
    bone = morphology[BONE_KEY].to(dtype)
    b, n = mask.shape
    is_root = (torch.arange(n) == 0).unsqueeze(0) & mask
    state_channels = {
        name: bone.new_zeros(b, n, SCALAR_LAYOUT[name].stop - SCALAR_LAYOUT[name].start) for name in _STATE_SCALARS
    }
    parts = {
        **state_channels,
        "hinge_mask": hinge,
        "bone": bone,
        "bone_length": bone.norm(dim=-1, keepdim=True),
        "radius": morphology[RADIUS_KEY].to(dtype).unsqueeze(-1),
        "gear": morphology[GEAR_KEY].to(dtype),
        "range": morphology[JOINT_RANGE_KEY].to(dtype).flatten(-2),
        "depth": morphology[DEPTH_KEY].to(dtype).unsqueeze(-1),
        "is_root": is_root.to(dtype).unsqueeze(-1),
    }
    scalars = torch.cat([parts[name] for name in SCALAR_LAYOUT], dim=-1) * node
    hinge_node = hinge * node
    real_rows = mask.reshape(-1).nonzero().squeeze(-1)
    frames = torch.cat([bone.unsqueeze(-1), morphology[JOINT_AXIS_KEY].to(dtype).transpose(-1, -2)], dim=-1)
    return MorphologyStatics(
        node=node,
        hinge_node=hinge_node,
        real_rows=real_rows,
        frames=frames.reshape(b * n, 3, 4).index_select(0, real_rows),
        axes_mask=hinge_node.unsqueeze(2),
        scalars=scalars,
    )


def graph_observation_from_statics(
    state: BodyState,
    statics: MorphologyStatics,
    target: torch.Tensor,
    target_valid: torch.Tensor | None = None,
) -> dict[str, torch.Tensor]:
    """Builds the graph observation of a batch from its morphology statics.

    Equal to ``graph_observation`` on the morphology the statics were made from (a
    test checks it bit for bit); per step it only computes the state channels.

    Args:
        state: per-node world-frame state (finite).
        statics: ``morphology_statics`` of the batch's morphology.
        target: ``[B, 3]`` world position of the task target (the goal).
        target_valid: ``[B]`` bool; where false the target channels and ``goal`` are
            zero (design stages). ``None``: all valid.

    Returns:
        As ``graph_observation``.
    """
    node = statics.node
    rot, position = state.rotation, state.position
    b, n = node.shape[:2]
    root = position[:, 0]
    goal = target - root
    # Every channel is written once into the output (no stack / cat copies), then the
    # whole tensor is masked by the node mask; multiplying by 0.0 / 1.0 is exact, so
    # the values equal the masked stack of ``VECTOR_LAYOUT`` bit for bit.
    vectors = torch.empty(b, n, 3, NUM_VECTORS, dtype=node.dtype)
    torch.sub(position, root.unsqueeze(1), out=vectors[..., VECTOR_LAYOUT["position"].start])
    vectors[..., VECTOR_LAYOUT["linear_velocity"].start] = state.linear_velocity
    vectors[..., VECTOR_LAYOUT["angular_velocity"].start] = state.angular_velocity
    # Bone and hinge axes in world: one small matmul per real node only (padding rows
    # are zero, as the node mask makes them anyway).
    world = torch.zeros(b * n, 3, 4, dtype=node.dtype)
    rows = statics.real_rows
    world.index_copy_(0, rows, torch.bmm(rot.reshape(b * n, 3, 3).index_select(0, rows), statics.frames))
    world = world.view(b, n, 3, 4)
    vectors[..., VECTOR_LAYOUT["bone"].start] = world[..., 0]
    target_channel = vectors[..., VECTOR_LAYOUT["target"].start]
    torch.sub(target.unsqueeze(1), position, out=target_channel)
    if target_valid is not None:
        valid = target_valid.view(-1, 1).to(node.dtype)
        goal = goal * valid
        target_channel.mul_(valid.unsqueeze(-1))
    torch.mul(world[..., 1:], statics.axes_mask, out=vectors[..., VECTOR_LAYOUT["hinge_axes"]])  # [B, N, xyz, k]
    vectors[..., VECTOR_LAYOUT["heading"].start] = rot[..., :, 0]
    vectors.mul_(node.unsqueeze(-1))
    rel = vectors[..., VECTOR_LAYOUT["position"].start].clone()
    scalars = statics.scalars.clone()
    torch.mul(state.joint_position, statics.hinge_node, out=scalars[..., SCALAR_LAYOUT["joint_position"]])
    torch.mul(state.joint_velocity, statics.hinge_node, out=scalars[..., SCALAR_LAYOUT["joint_velocity"]])
    torch.mul(position[..., 2:3], node, out=scalars[..., SCALAR_LAYOUT["height"]])
    return {
        keys.leaf(keys.NODE_SCALARS): scalars,
        keys.leaf(keys.NODE_VECTORS): vectors,
        keys.leaf(keys.NODE_POSITIONS): rel,
        keys.leaf(keys.GOAL): goal,
    }


def graph_observation(
    state: BodyState,
    morphology: TensorDictBase,
    target: torch.Tensor,
    target_valid: torch.Tensor | None = None,
    dtype: torch.dtype = torch.float32,
) -> dict[str, torch.Tensor]:
    """Builds the graph observation of a batch.

    Args:
        state: per-node world-frame state (finite), in ``dtype``.
        morphology: ``[B]`` TensorDict with the morphology leaves.
        target: ``[B, 3]`` world position of the task target (the goal), in ``dtype``.
        target_valid: ``[B]`` bool; where false the target channels and ``goal`` are
            zero (design stages). ``None``: all valid.
        dtype: floating dtype of the observation (the envs use float32).

    Returns:
        A dict with ``"node_scalars"`` ``[B, N, 26]``, ``"node_vectors"`` ``[B, N, 3, 9]``,
        ``"node_positions"`` ``[B, N, 3]`` and ``"goal"`` ``[B, 3]`` (target minus root),
        all in ``dtype``.
    """
    return graph_observation_from_statics(state, morphology_statics(morphology, dtype), target, target_valid)


__all__ = [
    "BodyState",
    "MorphologyStatics",
    "graph_observation",
    "graph_observation_from_statics",
    "morphology_statics",
    "rest_pose_state",
]
