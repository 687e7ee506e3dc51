"""Ants Sumo scenes: two agents per MuJoCo model, the arena radius, the start layout, batched state.

``pair_index`` merges the two agents' index tables so that ``BatchedPhysics`` steps and
controls a two-agent scene unchanged; ``PairTables`` gathers both agents' per-node
state from its raw buffers in a few batched tensor ops (with each agent's own subtree
centre of mass for the velocities, which ``BatchedPhysics.body_state`` cannot know);
``set_arena_radius`` edits a compiled model as a recompile would; ``start_layout`` draws
the start positions.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import mujoco
import numpy as np
import torch

from equievo.envs.morphology.observation import BodyState
from equievo.envs.morphology.presets import preset
from equievo.envs.morphology.tree import Morphology
from equievo.envs.scene.builder import AgentIndex, SceneIndex
from equievo.envs.scene.physics import RawState

NUM_AGENTS = 2


def resolve_pairs(morphology: str | Morphology | Sequence, batch: int) -> list[tuple[Morphology, Morphology]]:
    """Reads the ``morphology`` argument of ``AntsSumo``: one for both, one pair, or ``B`` pairs."""

    def one(item, where: str) -> Morphology:
        if isinstance(item, str):
            return preset(item)
        if isinstance(item, Morphology):
            return item
        raise ValueError(f"argument 'morphology'{where}: expected a Morphology or preset name, got {type(item)}")

    if isinstance(morphology, (str, Morphology)):
        pair = (one(morphology, ""), one(morphology, ""))
        return [pair] * batch
    items = list(morphology)
    if len(items) == NUM_AGENTS and all(isinstance(x, (str, Morphology)) for x in items):
        pair = (one(items[0], "[0]"), one(items[1], "[1]"))
        return [pair] * batch
    if len(items) != batch:
        raise ValueError(f"argument 'morphology': expected one pair or {batch} pairs (batch size), got {len(items)}")
    out = []
    for i, pair in enumerate(items):
        pair = list(pair)
        if len(pair) != NUM_AGENTS:
            raise ValueError(f"argument 'morphology'[{i}]: expected a pair of morphologies, got {len(pair)}")
        out.append((one(pair[0], f"[{i}][0]"), one(pair[1], f"[{i}][1]")))
    return out


def pair_index(scene: SceneIndex) -> AgentIndex:
    """One ``AgentIndex`` over both agents (nodes of agent 0, then agent 1) for ``BatchedPhysics``.

    Only its actuator, hinge and body tables are meaningful (``BatchedPhysics`` scatters
    the controls ``[2 * N * 3]`` with it); per-agent roots come from ``scene``.
    """
    a, b = scene[0], scene[1]
    return AgentIndex(
        name="pair",
        num_nodes=a.num_nodes + b.num_nodes,
        body_id=np.concatenate([a.body_id, b.body_id]),
        qpos_adr=np.concatenate([a.qpos_adr, b.qpos_adr]),
        dof_adr=np.concatenate([a.dof_adr, b.dof_adr]),
        actuator_id=np.concatenate([a.actuator_id, b.actuator_id]),
        root_body_id=a.root_body_id,
        root_qpos_adr=a.root_qpos_adr,
        root_dof_adr=a.root_dof_adr,
        geom_ids=np.concatenate([a.geom_ids, b.geom_ids]),
        camera_id=a.camera_id,
        rest_height=a.rest_height,
    )


def set_arena_radius(model: mujoco.MjModel, scene: SceneIndex, radius: float) -> None:
    """Gives the arena cylinder of ``model`` a new radius, as a recompile would.

    Writes ``geom_size``, ``geom_rbound``, ``geom_aabb`` and the arena's leaf of the
    world body's ``bvh_aabb``; the other fields of a compiled model do not depend on
    the radius of a world geom (``tests/envs/tasks/sumo/test_sumo.py`` compares every array).

    Args:
        model: the scene's model (owned by one element: it is edited in place).
        scene: its index (``arena_geom_id``).
        radius: the new radius (m).
    """
    g = scene.arena_geom_id
    if g < 0:
        raise ValueError("set_arena_radius: the scene has no arena (SceneOptions.arena_radius is None)")
    half_height = float(model.geom_size[g, 1])
    model.geom_size[g, 0] = radius
    model.geom_rbound[g] = math.sqrt(radius * radius + half_height * half_height)  # as the compiler
    model.geom_aabb[g, 3:5] = radius
    start, count = int(model.body_bvhadr[0]), int(model.body_bvhnum[0])
    for node in range(start, start + count):
        if int(model.bvh_nodeid[node]) == g:
            model.bvh_aabb[node, 3:5] = radius


def start_layout(
    radius: torch.Tensor, inner: float, gap: float, generator: torch.Generator
) -> tuple[torch.Tensor, torch.Tensor]:
    """Start positions of the two agents on opposite sides of the centre (CompetEvo's layout, rotated).

    In a frame rotated by a uniform angle ``phi`` about the centre, agent 0 is at
    ``x ~ U(-R + gap, -inner)`` and agent 1 at ``x ~ U(inner, R - gap)``, each with
    ``y ~ U(-(sqrt(R^2 - x^2) - gap), sqrt(R^2 - x^2) - gap)``.

    Args:
        radius: ``[K]`` float64 ring radii.
        inner: smallest ``|x|`` in the rotated frame.
        gap: margin from the ring edge.
        generator: random generator.

    Returns:
        ``(xy [K, 2, 2], phi [K])``: world positions per agent and the rotation angles.
    """
    k = radius.shape[0]
    u = torch.rand(k, NUM_AGENTS, 2, generator=generator, dtype=torch.float64)
    x_abs = inner + (radius[:, None] - gap - inner) * u[..., 0]
    y_lim = ((radius[:, None].square() - x_abs.square()).sqrt() - gap).clamp_min(0.0)
    y = (2 * u[..., 1] - 1) * y_lim
    x = torch.stack([-x_abs[:, 0], x_abs[:, 1]], dim=1)
    phi = 2 * math.pi * torch.rand(k, generator=generator, dtype=torch.float64)
    c, s = phi.cos()[:, None], phi.sin()[:, None]
    return torch.stack([x * c - y * s, x * s + y * c], dim=-1), phi


class PairTables:
    """Per-scene index tables of both agents, and the batched gather of their state.

    Args:
        batch_size: ``B``.
        max_nodes: ``N`` per agent.
    """

    def __init__(self, batch_size: int, max_nodes: int) -> None:
        b, n3 = batch_size, max_nodes * 3
        self.max_nodes = max_nodes
        self.body_index = torch.zeros(b, NUM_AGENTS, max_nodes, dtype=torch.int64)
        self.root_body = torch.zeros(b, NUM_AGENTS, dtype=torch.int64)
        self.qpos_index = torch.zeros(b, NUM_AGENTS * n3, dtype=torch.int64)
        self.dof_index = torch.zeros(b, NUM_AGENTS * n3, dtype=torch.int64)

    def set_scene(self, i: int, scene: SceneIndex) -> None:
        """Points scene ``i``'s rows at the bodies and addresses of ``scene`` (padding at row 0)."""
        for a in range(NUM_AGENTS):
            self.body_index[i, a] = torch.from_numpy(scene[a].body_id.copy()).clamp_min(0)
            self.root_body[i, a] = scene[a].root_body_id
        for table, name in ((self.qpos_index, "qpos_adr"), (self.dof_index, "dof_adr")):
            flat = np.concatenate([getattr(scene[a], name).reshape(-1) for a in range(NUM_AGENTS)])
            table[i] = torch.from_numpy(flat).clamp_min(0)

    def gather(self, raw: RawState, rows: int | None = None) -> BodyState:
        """Both agents' per-node world-frame state, flattened to ``[B * 2, rows]`` (agent 0, 1 per scene).

        Linear velocities are moved from each agent's subtree centre of mass (where
        MuJoCo's ``cvel`` is expressed) to the body origins: ``v = v_com + w x (x - com)``.

        Args:
            raw: ``BatchedPhysics.raw`` (padded float64 buffers).
            rows: gather node rows ``[0, rows)`` of every agent only (``None``: all ``N``);
                real nodes come first, so any ``rows`` >= the largest node count keeps them all.

        Returns:
            A float32 ``BodyState``; rows past an agent's nodes are not masked here.
        """
        b, n = self.body_index.shape[0], self.max_nodes if rows is None else rows
        qpos_index, dof_index = self.qpos_index, self.dof_index
        if n != self.max_nodes:
            qpos_index = qpos_index.view(b, NUM_AGENTS, self.max_nodes * 3)[..., : n * 3].reshape(b, -1)
            dof_index = dof_index.view(b, NUM_AGENTS, self.max_nodes * 3)[..., : n * 3].reshape(b, -1)
        scene = torch.arange(b).unsqueeze(1)
        body = self.body_index[..., :n].reshape(b, NUM_AGENTS * n)
        position = raw.xpos[scene, body]
        rotation = raw.xmat[scene, body].view(b, NUM_AGENTS * n, 3, 3)
        cvel = raw.cvel[scene, body]
        com = raw.subtree_com[scene, self.root_body].repeat_interleave(n, dim=1)
        angular = cvel[..., :3]
        linear = cvel[..., 3:] + torch.cross(angular, position - com, dim=-1)
        flat = (b * NUM_AGENTS, n)
        return BodyState(
            position.reshape(*flat, 3).float(),
            rotation.reshape(*flat, 3, 3).float(),
            linear.reshape(*flat, 3).float(),
            angular.reshape(*flat, 3).float(),
            raw.qpos.gather(1, qpos_index).reshape(*flat, 3).float(),
            raw.qvel.gather(1, dof_index).reshape(*flat, 3).float(),
        )


__all__ = ["NUM_AGENTS", "PairTables", "pair_index", "resolve_pairs", "set_arena_radius", "start_layout"]
