"""Batched tensor operations that edit padded morphologies (docs/design.md §1, §3; paper §3.2).

Every function takes the morphology sub-TensorDict (the content of ``keys.MORPHOLOGY``,
batch size ``[B]``, leaf names as in ``equievo.envs.morphology.tree``) and returns a new one;
inputs are never modified. All work is tensor ops over ``[B, N]``: no Python loop over
elements or nodes.

Structure edits (the structure stage, one categorical choice per node):

* ``0`` no-op (always valid), ``1`` add a child, ``2`` remove the node.
* Add is valid for a real node whose depth ``d`` satisfies ``d + 1 < max_depth``
  (``max_depth`` is the most bodies on a root-to-leaf path, root included, so the
  default 4 allows depths 0..3), that has fewer than ``max_children`` children
  (``root_max_children`` for the root) and while the tree has fewer than ``N`` nodes.
* Remove is valid for a real leaf whose depth is at least ``min_remove_depth`` (1, the
  default, allows every leaf but the root; 2 keeps the legs of the four-leg start).
* Padding rows: only no-op is valid. Any other choice is invalid: it is applied as a
  no-op and counted.
* Applying: removals first (the table is compacted: rows shift up, parents are
  remapped, real nodes stay first in topological order), then adds. New children are
  appended in node order at the first free rows; when the adds of one step would
  exceed ``N`` nodes, the first ones in node order are applied and the rest counted
  invalid. A child copies its parent's radius and hinges and continues its bone
  (``bone = parent bone``). A child of the root (whose bone is unused) gets the
  ``HipTemplate`` instead: a horizontal bone in the first free of ``root_max_children``
  evenly spaced directions (45 + k 360 / root_max_children degrees with the default
  template) and, by default, one pitch hinge (horizontal, perpendicular to the bone),
  like a leg of the four-leg start; ``hinges="yaw_pitch"`` adds a yaw hinge (z axis)
  first, like a gym ant hip.

Attribute edits (the attribute stage), per node a vector in ``[-1, 1]^A``:

* ``mode="transform2act"`` (``A = 7``, or 13 with ``edit_range``): ``[0:3]`` bone
  components (parent frame), ``[3]`` radius, ``[4:7]`` gear of hinge k, ``[7:13]``
  (optional) per hinge the centre and half-width of its range. With
  ``AttributeBounds.bone_plane="xy"`` (the default, the paper's code's
  ``offset.type: xy``) only the bone's x and y move and ``[2]`` is ignored;
  ``"xyz"`` edits all three. Each value moves through
  the smooth squash ``lo + (hi - lo) (1 + sin(clip(arcsin(u) + phase_scale a))) / 2``
  with ``u`` the old value mapped to ``[-1, 1]``: ``a = 0`` keeps a value inside its
  bounds, and no value can leave them. Bounds are absolute (``AttributeBounds``); a bone
  shorter than ``min_bone_length`` is lengthened along its direction. The root bone is
  not edited; the root radius has its own bounds.
* ``mode="competevo"`` (``A = 5``): ``[0]`` bone length scale ``s``, ``[1]`` radius
  scale, ``[2:5]`` gear scale of hinge k: ``length (1 + 0.5 s)``, ``radius (1 + 0.5 s)``,
  ``gear (1 + 0.4 s)`` relative to the morphology given (the initial one when the stage
  has a single step). The bone keeps its direction.

Non-finite attribute actions are read as 0; actions are clamped to ``[-1, 1]``.
``attribute_mask`` says which action entries change the body (the others are ignored,
so a policy's log-probability should sum only the masked ones).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import torch
from tensordict import TensorDictBase

from equievo.envs.morphology.tree import (
    BONE_KEY,
    DEPTH_KEY,
    GEAR_KEY,
    JOINT_AXIS_KEY,
    JOINT_MASK_KEY,
    JOINT_RANGE_KEY,
    MAX_HINGES,
    MORPHOLOGY_LEAVES,
    NODE_MASK_KEY,
    PARENT_KEY,
    RADIUS_KEY,
)

NOOP, ADD, REMOVE = 0, 1, 2
NUM_STRUCTURE_CHOICES = 3

AttributeMode = Literal["transform2act", "competevo"]
HipHinges = Literal["pitch", "yaw_pitch"]
BonePlane = Literal["xy", "xyz"]


@dataclass(frozen=True)
class StructureLimits:
    """Limits on the tree the structure stage may grow.

    Attributes:
        max_depth: most bodies on a root-to-leaf path, root included (docs/design.md §3: 4).
        max_children: most children of a non-root node (docs/design.md §3: 2).
        root_max_children: most children of the root (4 lets an atomic start grow
            the legs of an ant; the paper's code's four-leg start uses 0).
        min_remove_depth: least depth of a removable leaf (1: every leaf but the root;
            the four-leg start uses 2, so its legs stay).
        freeze_first_child: the paper's code's ``UNCHANGED`` rule (its
            ``evo_ant_turn.py``, bodies ``"11"`` to ``"14"``): the first child (lowest
            index) of each depth-1 node adds no children, and the attribute stage never
            edits it (``AttributeBounds.freeze_first_child``), so it keeps the copy of its
            parent made when it was added; a body then has at most 1 + 4 x 5 = 21 nodes.
            On with the four-leg start (``presets.START_STRUCTURE_RULES``).
    """

    max_depth: int = 4
    max_children: int = 2
    root_max_children: int = 4
    min_remove_depth: int = 1
    freeze_first_child: bool = False

    def __post_init__(self) -> None:
        if self.max_depth < 1:
            raise ValueError(f"StructureLimits.max_depth: expected >= 1, got {self.max_depth}")
        if self.max_children < 0:
            raise ValueError(f"StructureLimits.max_children: expected >= 0, got {self.max_children}")
        if self.root_max_children < 0:
            raise ValueError(f"StructureLimits.root_max_children: expected >= 0, got {self.root_max_children}")
        if self.min_remove_depth < 1:
            raise ValueError(f"StructureLimits.min_remove_depth: expected >= 1, got {self.min_remove_depth}")


@dataclass(frozen=True)
class HipTemplate:
    """Attributes of a new child of the root (a leg of the four-leg start by default).

    Attributes:
        bone_length: length of its horizontal bone (four-leg start: 0.4 sqrt 2).
        first_angle_deg: direction of slot 0 from the x axis; slot k adds
            ``k * 360 / root_max_children`` degrees.
        radius: capsule radius.
        gear: gear of every hinge.
        yaw_range: range of the yaw hinge (z axis), radians (``hinges="yaw_pitch"``).
        pitch_range: range of the pitch hinge (horizontal, perpendicular to the bone).
        hinges: ``"pitch"`` (one hinge per joint, as both reference codebases) or
            ``"yaw_pitch"`` (a yaw hinge, then the pitch hinge, like a gym ant hip).
    """

    bone_length: float = 0.4 * math.sqrt(2.0)
    first_angle_deg: float = 45.0
    radius: float = 0.08
    gear: float = 150.0
    yaw_range: tuple[float, float] = (-math.pi / 6, math.pi / 6)
    pitch_range: tuple[float, float] = (-math.pi / 6, math.pi / 6)
    hinges: HipHinges = "pitch"

    def __post_init__(self) -> None:
        if not self.bone_length > 0:
            raise ValueError(f"HipTemplate.bone_length: expected > 0, got {self.bone_length}")
        if not self.radius > 0:
            raise ValueError(f"HipTemplate.radius: expected > 0, got {self.radius}")
        if not self.gear > 0:
            raise ValueError(f"HipTemplate.gear: expected > 0, got {self.gear}")
        for name in ("yaw_range", "pitch_range"):
            low, high = getattr(self, name)
            if not low < high:
                raise ValueError(f"HipTemplate.{name}: expected low < high, got {(low, high)}")
        if self.hinges not in ("pitch", "yaw_pitch"):
            raise ValueError(f"HipTemplate.hinges: expected 'pitch' or 'yaw_pitch', got {self.hinges!r}")


@dataclass(frozen=True)
class AttributeBounds:
    """Bounds of the transform2act attribute edit (docs/design.md §3 defaults), each ``(lo, hi)``.

    Attributes:
        bone: bound of every edited bone component in the parent frame (the paper's
            code: +-0.4 on x and y; Transform2Act: +-0.5 on all three).
        bone_plane: ``"xy"`` edits the bone's horizontal components only (the paper's
            code, ``offset.type: xy``; the vertical one stays as the structure stage
            made it); ``"xyz"`` edits all three.
        min_bone_length: shortest bone allowed after an edit.
        radius: limb capsule radius.
        root_radius: torso sphere radius, or ``None`` (default) to keep the torso as the
            task made it. A torso alone rests below Ant Navigation's lower height bound
            (0.28 m, the paper's code's), so a body must grow legs to survive; an editable torso lets the
            design policy inflate it instead (a 0.35 m ball that sits still collects the
            survive reward: measured on the quick preset).
        gear: hinge gear.
        range_centre: centre of a hinge range (radians), used with ``edit_range``.
        range_half_width: half-width of a hinge range (radians), used with ``edit_range``.
        phase_scale: how far an action of 1 moves the squash phase (pi / 2 reaches
            either bound from the middle in one step).
        size_scale: ``mode="competevo"``: an action ``s`` in [-1, 1] scales bone length
            and radius by ``1 + size_scale * s`` (CompetEvo: 0.5; Humanoid Navigation's
            task default: 0.3, a per-part scale within +-30% of the template).
        gear_scale: ``mode="competevo"``: gears scale by ``1 + gear_scale * s``
            (CompetEvo: 0.4; Humanoid Navigation's task default: 0.15, the paper's code).
        frozen_nodes: indices of nodes no attribute edit changes (Humanoid Navigation:
            the gym humanoid's arms, which the paper's code does not scale).
        freeze_first_child: no attribute edit changes the first child of a depth-1 node
            (``StructureLimits.freeze_first_child``, the paper's code's ``UNCHANGED``).
    """

    bone: tuple[float, float] = (-0.4, 0.4)
    bone_plane: BonePlane = "xy"
    min_bone_length: float = 0.05
    radius: tuple[float, float] = (0.03, 0.10)
    root_radius: tuple[float, float] | None = None
    gear: tuple[float, float] = (20.0, 400.0)
    range_centre: tuple[float, float] = (-math.pi / 2, math.pi / 2)
    range_half_width: tuple[float, float] = (0.05, math.pi / 2)
    phase_scale: float = math.pi / 2
    size_scale: float = 0.5
    gear_scale: float = 0.4
    frozen_nodes: tuple[int, ...] = ()
    freeze_first_child: bool = False

    def __post_init__(self) -> None:
        if any(not isinstance(i, int) or i < 0 for i in self.frozen_nodes):
            raise ValueError(f"AttributeBounds.frozen_nodes: expected node indices >= 0, got {self.frozen_nodes!r}")
        for name in ("size_scale", "gear_scale"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0 <= value < 1):
                raise ValueError(f"AttributeBounds.{name}: expected a value in [0, 1), got {value!r}")
        for name in ("bone", "radius", "root_radius", "gear", "range_centre", "range_half_width"):
            if getattr(self, name) is None and name == "root_radius":
                continue
            low, high = getattr(self, name)
            if not low < high:
                raise ValueError(f"AttributeBounds.{name}: expected low < high, got {(low, high)}")
        for name in ("radius", "root_radius", "gear", "range_half_width"):
            if getattr(self, name) is not None and not getattr(self, name)[0] > 0:
                raise ValueError(f"AttributeBounds.{name}: expected a positive lower bound, got {getattr(self, name)}")
        if not self.min_bone_length > 0:
            raise ValueError(f"AttributeBounds.min_bone_length: expected > 0, got {self.min_bone_length}")
        if not self.phase_scale > 0:
            raise ValueError(f"AttributeBounds.phase_scale: expected > 0, got {self.phase_scale}")
        if self.bone_plane not in ("xy", "xyz"):
            raise ValueError(f"AttributeBounds.bone_plane: expected 'xy' or 'xyz', got {self.bone_plane!r}")


def attribute_dim(mode: AttributeMode = "transform2act", edit_range: bool = False) -> int:
    """Width ``A`` of the attribute action (layout in the module docstring).

    Args:
        mode: ``"transform2act"`` or ``"competevo"``.
        edit_range: transform2act only: also edit joint ranges.

    Returns:
        The number of action entries per node.
    """
    if mode == "competevo":
        return 2 + MAX_HINGES
    if mode == "transform2act":
        return 4 + MAX_HINGES + (2 * MAX_HINGES if edit_range else 0)
    raise ValueError(f"attribute mode: expected 'transform2act' or 'competevo', got {mode!r}")


# --- structure ----------------------------------------------------------------------


def child_counts(morphology: TensorDictBase) -> torch.Tensor:
    """Number of children of every node, ``[B, N]`` int64."""
    parent = morphology.get(PARENT_KEY)
    has_parent = morphology.get(NODE_MASK_KEY) & (parent >= 0)
    counts = torch.zeros_like(parent)
    return counts.scatter_add_(-1, parent.clamp_min(0), has_parent.to(parent.dtype))


def first_children(morphology: TensorDictBase) -> torch.Tensor:
    """The first child (lowest index: the oldest, children are appended) of every depth-1 node.

    Args:
        morphology: ``[B]`` morphology TensorDict.

    Returns:
        ``[B, N]`` bool: the nodes of the paper's code's ``UNCHANGED`` rule
        (``StructureLimits.freeze_first_child``).
    """
    node_mask = morphology.get(NODE_MASK_KEY)
    parent = morphology.get(PARENT_KEY).clamp_min(0)
    depth = morphology.get(DEPTH_KEY)
    n = node_mask.shape[-1]
    index = torch.arange(n, device=node_mask.device).expand_as(parent)
    candidate = node_mask & (depth == 2)
    first = torch.full_like(parent, n).scatter_reduce(-1, parent, torch.where(candidate, index, n), "amin")
    return candidate & (first.gather(-1, parent) == index)


def frozen_nodes(morphology: TensorDictBase, bounds: AttributeBounds) -> torch.Tensor:
    """The real nodes the attribute stage leaves as they are, ``[B, N]`` bool.

    ``bounds.frozen_nodes`` (indices past the padded size are ignored) and, with
    ``bounds.freeze_first_child``, the first child of every depth-1 node (``first_children``).
    """
    node_mask = morphology.get(NODE_MASK_KEY)
    frozen = torch.zeros_like(node_mask)
    listed = [i for i in bounds.frozen_nodes if i < node_mask.shape[-1]]
    if listed:
        frozen[..., listed] = True
    if bounds.freeze_first_child:
        frozen = frozen | first_children(morphology)
    return frozen & node_mask


def every_choice(morphology: TensorDictBase) -> torch.Tensor:
    """Every structure choice on real nodes, no-op alone on padding: ``[B, N, 3]`` bool.

    The choices the paper's code samples from (an unmasked categorical over no-op, add and
    remove per body, ``transform2act_actor.py``); an invalid one is applied as a no-op.
    """
    node_mask = morphology.get(NODE_MASK_KEY)
    out = node_mask[..., None].expand(*node_mask.shape, NUM_STRUCTURE_CHOICES).clone()
    out[..., NOOP] = True
    return out


def structure_mask(morphology: TensorDictBase, limits: StructureLimits = StructureLimits()) -> torch.Tensor:
    """Valid structure choices per node (rules in the module docstring).

    Args:
        morphology: ``[B]`` morphology TensorDict.
        limits: depth and children limits.

    Returns:
        ``[B, N, 3]`` bool, columns no-op, add, remove; no-op is always True.
    """
    node_mask = morphology.get(NODE_MASK_KEY)
    parent = morphology.get(PARENT_KEY)
    depth = morphology.get(DEPTH_KEY)
    n_max = node_mask.shape[-1]
    children = child_counts(morphology)
    is_root = node_mask & (parent < 0)
    child_limit = torch.where(is_root, limits.root_max_children, limits.max_children)
    room = node_mask.sum(-1, keepdim=True) < n_max
    can_add = node_mask & (depth + 1 < limits.max_depth) & (children < child_limit) & room
    if limits.freeze_first_child:
        can_add = can_add & ~first_children(morphology)
    can_remove = node_mask & ~is_root & (children == 0) & (depth >= limits.min_remove_depth)
    return torch.stack([torch.ones_like(node_mask), can_add, can_remove], dim=-1)


def _gather_rows(morphology: TensorDictBase, rows: torch.Tensor) -> TensorDictBase:
    """Row ``j`` of the result is row ``rows[b, j]`` of the input (all fields)."""

    def take(x: torch.Tensor) -> torch.Tensor:
        index = rows.reshape(rows.shape + (1,) * (x.dim() - rows.dim())).expand_as(x)
        return torch.gather(x, rows.dim() - 1, index)

    return morphology.apply(take)


def _clear_padding(morphology: TensorDictBase) -> TensorDictBase:
    """Zeros every field on padding rows (parent -1, depth 0, masks False)."""
    node_mask = morphology.get(NODE_MASK_KEY)

    def clear(x: torch.Tensor) -> torch.Tensor:
        keep = node_mask.reshape(node_mask.shape + (1,) * (x.dim() - node_mask.dim()))
        return torch.where(keep, x, torch.zeros((), dtype=x.dtype))

    out = morphology.apply(clear)
    out.set(PARENT_KEY, torch.where(node_mask, out.get(PARENT_KEY), -1))
    return out


def _remove_rows(morphology: TensorDictBase, remove: torch.Tensor) -> tuple[TensorDictBase, torch.Tensor]:
    """Drops the rows in ``remove`` (leaves) and compacts the table.

    Returns:
        The compacted tree and ``[B, N]`` old row of every new row.
    """
    keep = morphology.get(NODE_MASK_KEY) & ~remove
    n_rows = keep.shape[-1]
    new_index = torch.cumsum(keep.to(torch.int64), dim=-1) - 1
    rows = torch.sort((~keep).to(torch.int8), dim=-1, stable=True).indices
    out = _gather_rows(morphology, rows)
    parent = out.get(PARENT_KEY)
    remapped = torch.gather(new_index, -1, parent.clamp_min(0))
    n_keep = keep.sum(-1, keepdim=True)
    node_mask = torch.arange(n_rows, device=keep.device) < n_keep
    out.set(PARENT_KEY, torch.where(parent >= 0, remapped, -1))
    out.set(NODE_MASK_KEY, node_mask)
    return _clear_padding(out), rows


def _root_child_slots(morphology: TensorDictBase, limits: StructureLimits, hip: HipTemplate) -> torch.Tensor:
    """First free hip slot of the root per element, ``[B]`` int64.

    Each existing root child occupies the slot nearest to its bone direction; when every
    slot is taken the slot is the root's child count modulo the slot count.
    """
    n_slots = max(limits.root_max_children, 1)
    angles = torch.deg2rad(torch.tensor(hip.first_angle_deg)) + torch.arange(n_slots) * (2 * math.pi / n_slots)
    bone = morphology.get(BONE_KEY)
    directions = torch.stack([torch.cos(angles), torch.sin(angles)], dim=-1).to(bone)
    root_child = morphology.get(NODE_MASK_KEY) & (morphology.get(PARENT_KEY) == 0)
    similarity = torch.einsum("bnc,kc->bnk", bone[..., :2], directions)
    nearest = similarity.argmax(-1)
    occupied = torch.zeros(bone.shape[0], n_slots + 1, dtype=torch.bool, device=bone.device)
    occupied.scatter_(-1, torch.where(root_child, nearest, n_slots), True)
    free = ~occupied[:, :n_slots]
    fallback = root_child.sum(-1) % n_slots
    return torch.where(free.any(-1), free.to(torch.int8).argmax(-1), fallback)


def _hip_fields(slot: torch.Tensor, limits: StructureLimits, hip: HipTemplate, like: torch.Tensor):
    """Bone, joint mask, axes, ranges and gears of a hip in ``slot``, each ``[B, ...]``."""
    n_slots = max(limits.root_max_children, 1)
    angle = math.radians(hip.first_angle_deg) + slot.to(like.dtype) * (2 * math.pi / n_slots)
    cos, sin, zero = torch.cos(angle), torch.sin(angle), torch.zeros_like(angle)
    bone = hip.bone_length * torch.stack([cos, sin, zero], dim=-1)
    yaw = torch.stack([zero, zero, torch.ones_like(angle)], dim=-1)
    pitch = torch.stack([-sin, cos, zero], dim=-1)
    b = slot.shape[0]
    if hip.hinges == "yaw_pitch":
        axes, hinge_ranges = [yaw, pitch], [hip.yaw_range, hip.pitch_range]
    else:
        axes, hinge_ranges = [pitch], [hip.pitch_range]
    k = len(axes)
    axis = torch.stack(axes + [torch.zeros_like(yaw)] * (MAX_HINGES - k), dim=-2)
    joint_mask = torch.tensor([True] * k + [False] * (MAX_HINGES - k), device=like.device).expand(b, MAX_HINGES)
    ranges = torch.tensor(hinge_ranges + [(0.0, 0.0)] * (MAX_HINGES - k)).to(like)
    gear = torch.tensor([hip.gear] * k + [0.0] * (MAX_HINGES - k)).to(like)
    return bone, joint_mask, axis, ranges.expand(b, MAX_HINGES, 2), gear.expand(b, MAX_HINGES)


def _add_children(
    morphology: TensorDictBase, add: torch.Tensor, limits: StructureLimits, hip: HipTemplate
) -> tuple[TensorDictBase, torch.Tensor]:
    """Appends one child to each row in ``add``; returns the tree and the rejected count."""
    node_mask = morphology.get(NODE_MASK_KEY)
    b, n_rows = node_mask.shape
    rows = torch.arange(n_rows, device=node_mask.device).expand(b, n_rows)
    n_real = node_mask.sum(-1, keepdim=True)
    rank = torch.cumsum(add.to(torch.int64), dim=-1) - 1
    accepted = add & (n_real + rank < n_rows)
    rejected = (add & ~accepted).sum(-1)
    target = torch.where(accepted, n_real + rank, n_rows)  # column n_rows is a sink
    source = torch.cat([rows, rows[:, :1]], dim=-1).scatter(-1, target, rows)[:, :n_rows]
    is_new = torch.zeros(b, n_rows + 1, dtype=torch.bool, device=node_mask.device)
    is_new = is_new.scatter(-1, target, True)[:, :n_rows]
    out = _gather_rows(morphology, source)  # a new row copies its parent's row
    out.set(PARENT_KEY, torch.where(is_new, source, out.get(PARENT_KEY)))
    out.set(DEPTH_KEY, torch.where(is_new, out.get(DEPTH_KEY) + 1, out.get(DEPTH_KEY)))
    out.set(NODE_MASK_KEY, node_mask | is_new)
    # A new child of the root takes the hip template (one per element and step at most).
    is_hip = is_new & (source == 0)
    if bool(is_hip.any()):
        slot = _root_child_slots(morphology, limits, hip)
        bone, joint_mask, axis, ranges, gear = _hip_fields(slot, limits, hip, out.get(BONE_KEY))
        hip_rows = is_hip[..., None]
        out.set(BONE_KEY, torch.where(hip_rows, bone[:, None], out.get(BONE_KEY)))
        out.set(RADIUS_KEY, torch.where(is_hip, hip.radius, out.get(RADIUS_KEY)))
        out.set(JOINT_MASK_KEY, torch.where(hip_rows, joint_mask[:, None], out.get(JOINT_MASK_KEY)))
        out.set(JOINT_AXIS_KEY, torch.where(hip_rows[..., None], axis[:, None], out.get(JOINT_AXIS_KEY)))
        out.set(JOINT_RANGE_KEY, torch.where(hip_rows[..., None], ranges[:, None], out.get(JOINT_RANGE_KEY)))
        out.set(GEAR_KEY, torch.where(hip_rows, gear[:, None], out.get(GEAR_KEY)))
    return out, rejected


def apply_structure(
    morphology: TensorDictBase,
    action: torch.Tensor,
    limits: StructureLimits = StructureLimits(),
    hip: HipTemplate = HipTemplate(),
) -> tuple[TensorDictBase, torch.Tensor]:
    """Applies one structure step (removals, then adds; rules in the module docstring).

    Args:
        morphology: ``[B]`` morphology TensorDict.
        action: ``[B, N]`` int64 choices in {0 no-op, 1 add, 2 remove}.
        limits: depth and children limits.
        hip: attributes of a new child of the root.

    Returns:
        The edited morphology and ``[B]`` int64 count of invalid choices (applied as no-ops).

    Raises:
        ValueError: ``action`` does not have the shape ``[B, N]`` of ``NODE_MASK``.
    """
    node_mask = morphology.get(NODE_MASK_KEY)
    if action.shape != node_mask.shape:
        raise ValueError(
            f"structure action: expected shape {list(node_mask.shape)} (NODE_MASK), got {list(action.shape)}"
        )
    action = action.to(torch.int64)
    mask = structure_mask(morphology, limits)
    in_range = (action >= 0) & (action < NUM_STRUCTURE_CHOICES)
    chosen_valid = torch.gather(mask, -1, action.clamp(0, NUM_STRUCTURE_CHOICES - 1)[..., None])[..., 0]
    valid = in_range & chosen_valid
    invalid = (~valid).sum(-1)
    remove = valid & (action == REMOVE)
    add = valid & (action == ADD)
    out = morphology
    if bool(remove.any()):
        out, rows = _remove_rows(out, remove)
        add = torch.gather(add, -1, rows) & out.get(NODE_MASK_KEY)
    if bool(add.any()):
        out, rejected = _add_children(out, add, limits, hip)
        invalid = invalid + rejected
    if out is morphology:
        out = morphology.clone()
    return out, invalid


# --- attributes ---------------------------------------------------------------------


def smooth_squash(old: torch.Tensor, action: torch.Tensor, low: float, high: float, phase_scale: float) -> torch.Tensor:
    """Moves ``old`` by ``action`` through the sin/arcsin squash into ``[low, high]``.

    Args:
        old: current values (values outside the bounds are first projected onto them).
        action: actions in ``[-1, 1]``, broadcastable to ``old``.
        low: lower bound.
        high: upper bound.
        phase_scale: phase moved by an action of 1.

    Returns:
        New values, always inside ``[low, high]``; ``action = 0`` keeps an inside value.
    """
    centre, half = (low + high) / 2.0, (high - low) / 2.0
    u = ((old - centre) / half).clamp(-1.0, 1.0)
    phase = (torch.asin(u) + phase_scale * action).clamp(-math.pi / 2, math.pi / 2)
    return (centre + half * torch.sin(phase)).clamp(low, high)


def _clean_action(action: torch.Tensor, morphology: TensorDictBase, width: int) -> torch.Tensor:
    node_mask = morphology.get(NODE_MASK_KEY)
    expected = (*node_mask.shape, width)
    if tuple(action.shape) != expected:
        raise ValueError(f"attribute action: expected shape {list(expected)}, got {list(action.shape)}")
    return torch.nan_to_num(action.to(morphology.get(BONE_KEY).dtype), nan=0.0, posinf=0.0, neginf=0.0).clamp(-1, 1)


def apply_attributes(
    morphology: TensorDictBase,
    action: torch.Tensor,
    bounds: AttributeBounds = AttributeBounds(),
    edit_range: bool = False,
) -> TensorDictBase:
    """Applies one transform2act attribute step (layout in the module docstring).

    Args:
        morphology: ``[B]`` morphology TensorDict.
        action: ``[B, N, A]`` actions in ``[-1, 1]``, ``A = attribute_dim("transform2act", edit_range)``.
        bounds: attribute bounds.
        edit_range: whether ``action[..., 7:13]`` edits hinge ranges.

    Returns:
        The edited morphology (padding and topology unchanged).

    Raises:
        ValueError: ``action`` has the wrong shape.
    """
    action = _clean_action(action, morphology, attribute_dim("transform2act", edit_range))
    node_mask = morphology.get(NODE_MASK_KEY)
    is_limb = node_mask & (morphology.get(PARENT_KEY) >= 0)
    is_root = node_mask & ~is_limb
    joint_mask = morphology.get(JOINT_MASK_KEY) & is_limb[..., None]
    scale = bounds.phase_scale
    out = morphology.clone(recurse=False)

    old_bone = morphology.get(BONE_KEY)
    bone = smooth_squash(old_bone, action[..., 0:3], *bounds.bone, scale)
    if bounds.bone_plane == "xy":
        bone = torch.cat([bone[..., :2], old_bone[..., 2:]], dim=-1)
    length = bone.norm(dim=-1, keepdim=True)
    old_length = old_bone.norm(dim=-1, keepdim=True)
    fallback = torch.where(old_length > 1e-6, old_bone / old_length.clamp_min(1e-6), torch.zeros_like(old_bone))
    fallback[..., 2] = torch.where(old_length[..., 0] > 1e-6, fallback[..., 2], -1.0)
    direction = torch.where(length > 1e-6, bone / length.clamp_min(1e-6), fallback)
    bone = torch.where(length < bounds.min_bone_length, direction * bounds.min_bone_length, bone)
    out.set(BONE_KEY, torch.where(is_limb[..., None], bone, old_bone))

    old_radius = morphology.get(RADIUS_KEY)
    limb_radius = smooth_squash(old_radius, action[..., 3], *bounds.radius, scale)
    if bounds.root_radius is None:
        radius = torch.where(is_limb, limb_radius, old_radius)
    else:
        root_radius = smooth_squash(old_radius, action[..., 3], *bounds.root_radius, scale)
        radius = torch.where(is_limb, limb_radius, torch.where(is_root, root_radius, old_radius))
    out.set(RADIUS_KEY, radius)

    old_gear = morphology.get(GEAR_KEY)
    gear = smooth_squash(old_gear, action[..., 4 : 4 + MAX_HINGES], *bounds.gear, scale)
    out.set(GEAR_KEY, torch.where(joint_mask, gear, old_gear))

    if edit_range:
        old_range = morphology.get(JOINT_RANGE_KEY)
        ranges = action[..., 4 + MAX_HINGES :].reshape(*action.shape[:-1], MAX_HINGES, 2)
        centre = (old_range[..., 0] + old_range[..., 1]) / 2
        half = (old_range[..., 1] - old_range[..., 0]) / 2
        centre = smooth_squash(centre, ranges[..., 0], *bounds.range_centre, scale)
        half = smooth_squash(half, ranges[..., 1], *bounds.range_half_width, scale)
        new_range = torch.stack([centre - half, centre + half], dim=-1)
        out.set(JOINT_RANGE_KEY, torch.where(joint_mask[..., None], new_range, old_range))
    return out


def attribute_mask(
    morphology: TensorDictBase,
    mode: AttributeMode = "transform2act",
    bounds: AttributeBounds = AttributeBounds(),
    edit_range: bool = False,
) -> torch.Tensor:
    """Which attribute action entries change the body (layouts in the module docstring).

    An entry is False when the edit ignores it: padding rows and frozen nodes
    (``frozen_nodes``); the root's bone (never
    edited), the root's radius unless ``bounds.root_radius`` is set, and the root's
    gears (it has no hinge to its parent) in ``transform2act``; the bone's z entry
    with ``bounds.bone_plane="xy"``; the gear (and range) entries of absent hinges; in
    ``competevo`` the length scale of a zero bone. A policy's log-probability of an
    attribute action should sum only the True entries.

    Args:
        morphology: ``[B]`` morphology TensorDict (the one the attribute step edits).
        mode: ``"transform2act"`` or ``"competevo"``.
        bounds: transform2act bounds (``bone_plane`` and ``root_radius`` matter).
        edit_range: transform2act: whether the range entries are edited.

    Returns:
        ``[B, N, A]`` bool with ``A = attribute_dim(mode, edit_range)``.
    """
    node_mask = morphology.get(NODE_MASK_KEY) & ~frozen_nodes(morphology, bounds)
    joint_mask = morphology.get(JOINT_MASK_KEY) & node_mask[..., None]
    if mode == "competevo":
        has_bone = node_mask & (morphology.get(BONE_KEY).norm(dim=-1) > 0)
        return torch.cat([has_bone[..., None], node_mask[..., None], joint_mask], dim=-1)
    if mode != "transform2act":
        raise ValueError(f"attribute mode: expected 'transform2act' or 'competevo', got {mode!r}")
    is_limb = node_mask & (morphology.get(PARENT_KEY) >= 0)
    limb_joints = joint_mask & is_limb[..., None]
    bone = is_limb[..., None].expand(*is_limb.shape, 3).clone()
    if bounds.bone_plane == "xy":
        bone[..., 2] = False
    radius = is_limb if bounds.root_radius is None else node_mask
    parts = [bone, radius[..., None], limb_joints]
    if edit_range:
        parts.append(limb_joints.repeat_interleave(2, dim=-1))
    return torch.cat(parts, dim=-1)


def scale_attributes(
    morphology: TensorDictBase, action: torch.Tensor, bounds: AttributeBounds | None = None
) -> TensorDictBase:
    """Applies the CompetEvo scaling (``mode="competevo"``, layout in the module docstring).

    Args:
        morphology: ``[B]`` reference morphology TensorDict.
        action: ``[B, N, 5]`` scales ``s`` in ``[-1, 1]``.
        bounds: the scale amplitudes ``size_scale`` and ``gear_scale``
            (``AttributeBounds()``: CompetEvo's 0.5 and 0.4).

    Returns:
        The scaled morphology: bone length and radius times ``1 + size_scale * s``,
        gear times ``1 + gear_scale * s``, on real nodes only.

    Raises:
        ValueError: ``action`` has the wrong shape.
    """
    action = _clean_action(action, morphology, attribute_dim("competevo"))
    node_mask = morphology.get(NODE_MASK_KEY)
    joint_mask = morphology.get(JOINT_MASK_KEY) & node_mask[..., None]
    out = morphology.clone(recurse=False)
    bounds = bounds if bounds is not None else AttributeBounds()
    size, gear = bounds.size_scale, bounds.gear_scale
    length_factor = torch.where(node_mask, 1.0 + size * action[..., 0], 1.0)
    radius_factor = torch.where(node_mask, 1.0 + size * action[..., 1], 1.0)
    gear_factor = torch.where(joint_mask, 1.0 + gear * action[..., 2:], 1.0)
    out.set(BONE_KEY, morphology.get(BONE_KEY) * length_factor[..., None])
    out.set(RADIUS_KEY, morphology.get(RADIUS_KEY) * radius_factor)
    out.set(GEAR_KEY, morphology.get(GEAR_KEY) * gear_factor)
    return out


def keep_frozen(new: TensorDictBase, old: TensorDictBase, frozen: torch.Tensor) -> TensorDictBase:
    """``new`` with every row of ``frozen`` ``[B, N]`` taken from ``old`` (attribute leaves)."""
    if not bool(frozen.any()):
        return new
    out = new.clone(recurse=False)
    for key in (BONE_KEY, RADIUS_KEY, JOINT_AXIS_KEY, JOINT_RANGE_KEY, GEAR_KEY):
        a, b = old.get(key), new.get(key)
        out.set(key, torch.where(frozen.reshape(*frozen.shape, *[1] * (a.dim() - frozen.dim())), a, b))
    return out


def select_elements(active: torch.Tensor, new: TensorDictBase, old: TensorDictBase) -> TensorDictBase:
    """Per element ``new`` where ``active`` else ``old`` (``[B]`` bool), all morphology fields."""

    def pick(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        return torch.where(active.reshape(active.shape + (1,) * (a.dim() - active.dim())), a, b)

    out = old.clone(recurse=False)
    for key in MORPHOLOGY_LEAVES:
        out.set(key, pick(new.get(key), old.get(key)))
    return out
