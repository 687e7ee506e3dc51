"""The morphology data model: an editable tree of limbs and its padded TensorDict form.

A morphology is a tree: node = body (limb), edge = the 0 to 3 hinges joining a node to
its parent. Node 0 is the root: it has a free joint and a torso sphere. The TensorDict
form is the content of ``keys.MORPHOLOGY`` described in ``docs/design.md`` §1.

Conventions (shared with the scene builder, ``equievo.envs.scene.builder``):

* Nodes are stored in topological order: every parent index is smaller than its
  child's index, so node 0 is the root and a single forward pass over the rows
  visits parents before children.
* Body frames have identity rest orientation relative to their parent, so a bone
  given "in the parent's frame" is also its world direction at rest.
* The body origin of a node is the end of its parent's bone; the limb is a capsule
  from the body origin to the node's own bone end. The root's bone may be zero.
* Hinge axes are stored as unit vectors: ``to_tensordict`` normalises every axis whose
  length is not 1 within 1e-6, and ``from_tensordict`` returns what was stored. A round
  trip thus quantises floats to float32 and normalises axes once; from then on it is
  exact (``from_tensordict(m.to_tensordict())`` is a fixed point).
* Node names are a convenience for MuJoCo element names: the tensor form does not
  store them, and they are ignored by ``==``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import torch
from tensordict import TensorDict

from equievo import keys
from equievo.keys import leaf

MAX_HINGES = 3
"""The most hinges a node can have to its parent (``H`` in docs/design.md)."""

MAX_NODES = 32
"""Default padded node count ``N`` (``max_nodes``): the most nodes the env, the builder and the exports accept."""


NODE_MASK_KEY = leaf(keys.NODE_MASK)
PARENT_KEY = leaf(keys.PARENT)
DEPTH_KEY = leaf(keys.DEPTH)
BONE_KEY = leaf(keys.BONE)
RADIUS_KEY = leaf(keys.RADIUS)
JOINT_MASK_KEY = leaf(keys.JOINT_MASK)
JOINT_AXIS_KEY = leaf(keys.JOINT_AXIS)
JOINT_RANGE_KEY = leaf(keys.JOINT_RANGE)
GEAR_KEY = leaf(keys.GEAR)
MORPHOLOGY_LEAVES = (
    NODE_MASK_KEY,
    PARENT_KEY,
    DEPTH_KEY,
    BONE_KEY,
    RADIUS_KEY,
    JOINT_MASK_KEY,
    JOINT_AXIS_KEY,
    JOINT_RANGE_KEY,
    GEAR_KEY,
)
"""Entry names of the morphology sub-TensorDict (the leaves of the ``keys`` constants)."""


class MorphologyError(ValueError):
    """An invalid morphology; the message names the node index and the field."""


def _finite(values: Sequence[float]) -> bool:
    return all(math.isfinite(float(v)) for v in values)


_UNIT_TOLERANCE = 1e-6


def _stored_axis(hinge: Hinge) -> tuple[float, float, float]:
    """The axis as stored: unit length; an axis already unit within 1e-6 is kept as is, so
    that float32-rounded unit axes read back from a TensorDict are a fixed point."""
    norm = math.sqrt(sum(float(a) ** 2 for a in hinge.axis))
    if abs(norm - 1.0) <= _UNIT_TOLERANCE:
        return tuple(float(a) for a in hinge.axis)  # type: ignore[return-value]
    return hinge.unit_axis()


@dataclass
class Hinge:
    """One hinge joint between a node and its parent.

    Attributes:
        axis: rotation axis in the node's body frame (any non-zero length; stored unit).
        range: ``(low, high)`` joint limits in radians, ``low < high``.
        gear: actuator gear (torque at control 1).
    """

    axis: tuple[float, float, float]
    range: tuple[float, float]
    gear: float

    def unit_axis(self) -> tuple[float, float, float]:
        """Returns the axis scaled to unit length.

        Raises:
            MorphologyError: the axis is zero or not finite.
        """
        norm = math.sqrt(sum(float(a) ** 2 for a in self.axis))
        if not (math.isfinite(norm) and norm > 0.0):
            raise MorphologyError(f"hinge field 'axis': expected a finite non-zero vector, got {self.axis}")
        return tuple(float(a) / norm for a in self.axis)  # type: ignore[return-value]


@dataclass
class Node:
    """One limb (body) of a morphology.

    Attributes:
        parent: index of the parent node, ``-1`` for the root (node 0 only).
        bone: bone vector in the parent's frame; the limb is a capsule from the body
            origin to ``bone``.
        radius: capsule radius (root: torso sphere radius).
        hinges: 0 to 3 hinges to the parent; the root has none (free joint). A node
            without hinges is welded to its parent (a fixed offset segment, e.g. the
            gym humanoid's shoulders and feet, ``equievo.envs.morphology.gym_humanoid``).
        name: optional name used for MuJoCo elements; not stored in the tensor form and
            ignored by ``==``.
    """

    parent: int
    bone: tuple[float, float, float]
    radius: float
    hinges: list[Hinge] = field(default_factory=list)
    name: str | None = field(default=None, compare=False)


@dataclass
class Morphology:
    """A tree of limbs in topological order (node 0 is the root, parents precede children).

    Attributes:
        nodes: the nodes; ``nodes[i].parent < i`` for every non-root node.
    """

    nodes: list[Node]

    @property
    def num_nodes(self) -> int:
        """Number of real nodes."""
        return len(self.nodes)

    @property
    def num_hinges(self) -> int:
        """Total number of hinges (= actuators)."""
        return sum(len(n.hinges) for n in self.nodes)

    def children(self, i: int) -> list[int]:
        """Indices of the children of node ``i``, in increasing order."""
        return [j for j, n in enumerate(self.nodes) if n.parent == i and j != i]

    def depth(self) -> list[int]:
        """Depth of every node: root 0, child = parent + 1 (needs topological order)."""
        depths: list[int] = []
        for i, node in enumerate(self.nodes):
            if i == 0 or not 0 <= node.parent < i:
                depths.append(0)
            else:
                depths.append(depths[node.parent] + 1)
        return depths

    def rest_positions(self) -> list[tuple[float, float, float]]:
        """Body origins at rest relative to the root origin (frames are not rotated at rest)."""
        origins: list[tuple[float, float, float]] = []
        for i, node in enumerate(self.nodes):
            if i == 0:
                origins.append((0.0, 0.0, 0.0))
            else:
                p, b = origins[node.parent], self.nodes[node.parent].bone
                origins.append((p[0] + b[0], p[1] + b[1], p[2] + b[2]))
        return origins

    def rest_height(self) -> float:
        """Root height at which the lowest point of the rest pose touches ``z = 0``."""
        lowest = math.inf
        for origin, node in zip(self.rest_positions(), self.nodes, strict=True):
            lowest = min(lowest, origin[2] - node.radius, origin[2] + node.bone[2] - node.radius)
        return -lowest

    def copy(self) -> Morphology:
        """A deep copy, safe to edit."""
        return Morphology(
            [
                Node(n.parent, tuple(n.bone), n.radius, [dataclasses.replace(h) for h in n.hinges], n.name)
                for n in self.nodes
            ]
        )

    def replace_node(self, i: int, **changes) -> Morphology:
        """A copy with node ``i``'s fields replaced (``dataclasses.replace`` semantics)."""
        out = self.copy()
        out.nodes[i] = dataclasses.replace(out.nodes[i], **changes)
        return out

    def validate(self, max_nodes: int = MAX_NODES, max_depth: int | None = None) -> Morphology:
        """Checks the morphology and returns it.

        Args:
            max_nodes: the most nodes allowed (the padded size of the tensor form).
            max_depth: the largest node depth allowed (root has depth 0); ``None``: no limit.

        Returns:
            ``self``, so calls can be chained.

        Raises:
            MorphologyError: the first problem found; the message names the node index
                and the field.
        """
        n = self.num_nodes
        if n == 0:
            raise MorphologyError("morphology field 'nodes': expected at least the root node, got none")
        if n > max_nodes:
            raise MorphologyError(
                f"morphology field 'nodes': {n} nodes exceed max_nodes={max_nodes} "
                f"(node {max_nodes} is the first extra)"
            )
        root = self.nodes[0]
        if root.parent != -1:
            raise MorphologyError(f"node 0 (root) field 'parent': expected -1, got {root.parent}")
        if root.hinges:
            raise MorphologyError(
                f"node 0 (root) field 'hinges': the root has a free joint and no hinges, got {len(root.hinges)}"
            )
        for i, node in enumerate(self.nodes[1:], start=1):
            if not isinstance(node.parent, int) or not 0 <= node.parent < n:
                raise MorphologyError(
                    f"node {i} field 'parent': dangling parent {node.parent}, expected an index in [0, {n}) "
                    "(only node 0 may have parent -1)"
                )
        for i in range(1, n):
            seen, j = {i}, self.nodes[i].parent
            while j > 0 and j not in seen:
                seen.add(j)
                j = self.nodes[j].parent
            if j in seen:
                raise MorphologyError(f"node {i} field 'parent': cycle through nodes {sorted(seen)}")
        for i, node in enumerate(self.nodes[1:], start=1):
            if node.parent >= i:
                raise MorphologyError(
                    f"node {i} field 'parent': parent {node.parent} does not precede the node; nodes must be in "
                    "topological order (parent index < child index)"
                )
        if max_depth is not None:
            for i, d in enumerate(self.depth()):
                if d > max_depth:
                    raise MorphologyError(f"node {i} field 'depth': depth {d} exceeds max_depth={max_depth}")
        for i, node in enumerate(self.nodes):
            self._validate_node(i, node)
        return self

    @staticmethod
    def _validate_node(i: int, node: Node) -> None:
        where = f"node {i}" + (" (root)" if i == 0 else "")
        if len(node.bone) != 3 or not _finite(node.bone):
            raise MorphologyError(f"{where} field 'bone': expected 3 finite floats, got {tuple(node.bone)}")
        if i > 0 and math.sqrt(sum(float(b) ** 2 for b in node.bone)) <= 1e-9:
            raise MorphologyError(f"{where} field 'bone': expected a non-zero length, got {tuple(node.bone)}")
        if not (math.isfinite(node.radius) and node.radius > 0.0):
            raise MorphologyError(f"{where} field 'radius': expected a finite positive value, got {node.radius}")
        if len(node.hinges) > MAX_HINGES:
            raise MorphologyError(f"{where} field 'hinges': expected 0 to {MAX_HINGES} hinges, got {len(node.hinges)}")
        for k, hinge in enumerate(node.hinges):
            axis = tuple(hinge.axis)
            if len(axis) != 3 or not _finite(axis) or sum(float(a) ** 2 for a in axis) <= 1e-18:
                raise MorphologyError(
                    f"{where} hinge {k} field 'axis': expected a finite non-zero 3-vector, got {axis}"
                )
            rng = tuple(hinge.range)
            if len(rng) != 2 or not _finite(rng) or not rng[0] < rng[1]:
                raise MorphologyError(
                    f"{where} hinge {k} field 'range': expected finite (low, high) with low < high, got {rng}"
                )
            if not (math.isfinite(hinge.gear) and hinge.gear > 0.0):
                raise MorphologyError(
                    f"{where} hinge {k} field 'gear': expected a finite positive value, got {hinge.gear}"
                )

    def to_tensordict(self, max_nodes: int = MAX_NODES) -> TensorDict:
        """The padded tensor form (docs/design.md §1), batch size ``[]``.

        The morphology is validated first; hinge axes are normalised.

        Args:
            max_nodes: padded node count ``N``.

        Returns:
            A TensorDict with the entries of ``keys.MORPHOLOGY`` (leaf names, e.g.
            ``keys.NODE_MASK[-1]``): float32 attributes, zeros on padding, parent -1.

        Raises:
            MorphologyError: the morphology is invalid.
        """
        self.validate(max_nodes=max_nodes)
        n, pad = self.num_nodes, max_nodes - self.num_nodes
        no_hinge = ((0.0, 0.0, 0.0), (0.0, 0.0), 0.0, False)
        rows = []  # per node, MAX_HINGES tuples (axis, range, gear, present)
        for node in self.nodes:
            row = [(_stored_axis(h), tuple(map(float, h.range)), float(h.gear), True) for h in node.hinges]
            rows.append(row + [no_hinge] * (MAX_HINGES - len(row)))
        rows += [[no_hinge] * MAX_HINGES] * pad

        def table(values, dtype):
            # Build in float64 and round once, so float32 values are the nearest to the inputs.
            return torch.tensor(values, dtype=torch.float64).to(dtype)

        mask = torch.tensor([True] * n + [False] * pad)
        parent = torch.tensor([node.parent for node in self.nodes] + [-1] * pad, dtype=torch.int64)
        depth = torch.tensor(self.depth() + [0] * pad, dtype=torch.int64)
        bone = table([tuple(map(float, node.bone)) for node in self.nodes] + [(0.0, 0.0, 0.0)] * pad, torch.float32)
        radius = table([float(node.radius) for node in self.nodes] + [0.0] * pad, torch.float32)
        joint_mask = torch.tensor([[h[3] for h in row] for row in rows], dtype=torch.bool)
        axis = table([[h[0] for h in row] for row in rows], torch.float32)
        rng = table([[h[1] for h in row] for row in rows], torch.float32)
        gear = table([[h[2] for h in row] for row in rows], torch.float32)
        return TensorDict(
            {
                NODE_MASK_KEY: mask,
                PARENT_KEY: parent,
                DEPTH_KEY: depth,
                BONE_KEY: bone,
                RADIUS_KEY: radius,
                JOINT_MASK_KEY: joint_mask,
                JOINT_AXIS_KEY: axis,
                JOINT_RANGE_KEY: rng,
                GEAR_KEY: gear,
            },
            batch_size=[],
        )

    @classmethod
    def from_tensordict(cls, td: TensorDict) -> Morphology:
        """Reads one morphology from its tensor form.

        Args:
            td: a TensorDict with batch size ``[]`` holding the morphology entries, or
                one that holds them under ``keys.MORPHOLOGY``. Index a batched one first
                (``td[i]``).

        Returns:
            The morphology (validated). Node names are ``None``.

        Raises:
            MorphologyError: ``td`` is batched, misses an entry, or holds an invalid tree.
        """
        if NODE_MASK_KEY not in td.keys() and keys.MORPHOLOGY in td.keys():
            td = td[keys.MORPHOLOGY]
        if td.batch_dims != 0:
            raise MorphologyError(
                f"from_tensordict: expected batch size [], got {list(td.batch_size)}; index it first (td[i])"
            )
        missing = [k for k in MORPHOLOGY_LEAVES if k not in td.keys()]
        if missing:
            raise MorphologyError(f"from_tensordict: missing entries {missing}, expected {list(MORPHOLOGY_LEAVES)}")
        mask = td[NODE_MASK_KEY].to(torch.bool)
        n = int(mask.sum())
        if not bool(mask[:n].all()):
            raise MorphologyError(
                f"from_tensordict field '{NODE_MASK_KEY}': real nodes must come first, got {mask.tolist()}"
            )
        parent = td[PARENT_KEY][:n].tolist()
        bone = td[BONE_KEY][:n].double().tolist()
        radius = td[RADIUS_KEY][:n].double().tolist()
        joint_mask = td[JOINT_MASK_KEY][:n].to(torch.bool).tolist()
        axis = td[JOINT_AXIS_KEY][:n].double().tolist()
        rng = td[JOINT_RANGE_KEY][:n].double().tolist()
        gear = td[GEAR_KEY][:n].double().tolist()
        nodes = []
        for i in range(n):
            hinges = [
                Hinge(tuple(axis[i][k]), tuple(rng[i][k]), gear[i][k]) for k in range(MAX_HINGES) if joint_mask[i][k]
            ]
            nodes.append(Node(int(parent[i]), tuple(bone[i]), radius[i], hinges))
        return cls(nodes).validate(max_nodes=mask.shape[-1])

    def to_dict(self) -> dict:
        """A JSON-ready form: ``{"nodes": [{"parent", "bone", "radius", "hinges": [...]}]}``.

        Floats are kept as given (no float32 rounding); names are dropped as in the
        tensor form. :meth:`from_dict` reads it back.
        """
        return {
            "nodes": [
                {
                    "parent": int(node.parent),
                    "bone": [float(b) for b in node.bone],
                    "radius": float(node.radius),
                    "hinges": [
                        {
                            "axis": [float(a) for a in h.axis],
                            "range": [float(r) for r in h.range],
                            "gear": float(h.gear),
                        }
                        for h in node.hinges
                    ],
                }
                for node in self.nodes
            ]
        }

    @classmethod
    def from_dict(cls, record: dict, max_nodes: int = MAX_NODES) -> Morphology:
        """Reads the form written by :meth:`to_dict` (an ``eval.json`` body, for instance).

        Args:
            record: ``{"nodes": [...]}``, each node with ``parent``, ``bone``, ``radius``
                and ``hinges`` (each with ``axis``, ``range``, ``gear``).
            max_nodes: the node limit the result is validated against.

        Returns:
            The morphology (validated).

        Raises:
            MorphologyError: a field is missing or has the wrong shape, or the tree is invalid.
        """
        if not isinstance(record, dict) or not isinstance(record.get("nodes"), list):
            raise MorphologyError(f"from_dict: expected a dict with a list under 'nodes', got {type(record).__name__}")
        nodes = []
        for i, entry in enumerate(record["nodes"]):
            missing = [k for k in ("parent", "bone", "radius", "hinges") if k not in entry]
            if missing:
                raise MorphologyError(f"from_dict node {i}: missing fields {missing}")
            if len(entry["bone"]) != 3:
                raise MorphologyError(f"from_dict node {i} field 'bone': expected 3 numbers, got {entry['bone']}")
            hinges = []
            for k, h in enumerate(entry["hinges"]):
                if len(h.get("axis", ())) != 3 or len(h.get("range", ())) != 2 or "gear" not in h:
                    raise MorphologyError(
                        f"from_dict node {i} hinge {k}: expected axis (3), range (2) and gear, got {h}"
                    )
                hinges.append(Hinge(tuple(map(float, h["axis"])), tuple(map(float, h["range"])), float(h["gear"])))
            nodes.append(Node(int(entry["parent"]), tuple(map(float, entry["bone"])), float(entry["radius"]), hinges))
        return cls(nodes).validate(max_nodes=max_nodes)


def stack_morphologies(morphologies: Sequence[Morphology], max_nodes: int = MAX_NODES) -> TensorDict:
    """Stacks morphologies into one ``[B]`` TensorDict of their tensor forms.

    Args:
        morphologies: the ``B`` morphologies.
        max_nodes: padded node count ``N``.

    Returns:
        A TensorDict with batch size ``[B]`` (entries as in ``Morphology.to_tensordict``).

    Raises:
        ValueError: the sequence is empty.
        MorphologyError: a morphology is invalid.
    """
    if len(morphologies) == 0:
        raise ValueError("stack_morphologies: expected at least one morphology, got 0")
    return torch.stack([m.to_tensordict(max_nodes) for m in morphologies], dim=0)


def depth_from_parent(parent: torch.Tensor, node_mask: torch.Tensor) -> torch.Tensor:
    """Depth of every node from parent indices, batched (topological order assumed).

    Args:
        parent: ``[..., N]`` int64 parent rows, -1 for the root and padding.
        node_mask: ``[..., N]`` bool real-node mask.

    Returns:
        ``[..., N]`` int64 depths, root 0, padding 0.
    """
    n = parent.shape[-1]
    valid = node_mask & (parent >= 0)
    ancestor = torch.where(valid, parent, torch.full_like(parent, -1))
    depth = valid.to(torch.int64)
    # Pointer jumping: after round r, depth counts up to 2**r ancestors and ``ancestor``
    # points 2**r levels up; ceil(log2(N)) rounds reach the root from any depth < N.
    for _ in range(max(1, math.ceil(math.log2(max(n, 2))))):
        has = ancestor >= 0
        safe = ancestor.clamp_min(0)
        depth = depth + torch.where(has, torch.gather(depth, -1, safe), torch.zeros_like(depth))
        ancestor = torch.where(has, torch.gather(ancestor, -1, safe), ancestor)
    return depth
