"""Ants Sumo (3DS-MB, paper §4.1, App. E.2; SPEC §7): two ants in one arena, TorchRL's multi-agent layout.

Each of the ``B`` scenes holds two agents on a cylinder arena centred at the origin
(top at ``arena_height``, radius ``U(arena_radius)`` drawn at every control start).
Every per-agent entry lives under ``keys.AGENTS`` with batch ``[B, 2]``, holding the
single-agent keys of docs/design.md §1-§5 unchanged (``(AGENTS, *keys.NODE_SCALARS)``
is ``[B, 2, N, S]``, ``keys.AGENT_ACTION`` ``[B, 2, N, 3]``, ``keys.AGENT_REWARD`` and
``keys.AGENT_DONE`` ``[B, 2, 1]``), so a single-agent actor or critic runs on
``td[keys.AGENTS]`` (it flattens any batch shape) and TorchRL's multi-agent tools see
the group ``"agents"``. ``DONE`` / ``TERMINATED`` / ``TRUNCATED`` are also written at the
root ``[B, 1]`` (an episode always ends for both agents at once).

Observation of each agent (``equievo.envs.sumo_observation``, docs/design.md §6): its
own body graph as in Ant Navigation with the opponent's root as the target, plus the
arena radius (a scalar) and two vector channels, ``arena_centre`` and
``opponent_velocity``; every vector is a world-frame difference or velocity about the
arena's axis, so O_g(3) about that axis is exact.

Arena radius (``equievo.envs.sumo_scene``): the cylinder is a world geom, so each scene owns a private copy of its
compiled model, and a new radius is written into ``geom_size``, ``geom_rbound``,
``geom_aabb`` and the arena's leaf of the world body's ``bvh_aabb`` (exactly the model
fields a recompile changes; tested against a compiled model). That costs four numbers
per episode instead of a compile.

Start (CompetEvo's ``_reset_agents``, rotated): one agent at ``x ~ U(-R + gap,
-inner)``, the other at ``x ~ U(inner, R - gap)``, each ``y`` inside the ring less
``gap`` (``gap = inner + arena_radius[0] / 2``), then both rotated by one uniform angle
about the centre so the start distribution is itself rotation invariant; independent
uniform yaws; roots at their rest height on the arena top plus ``start_lift``;
``U(-start_noise, start_noise)`` on hinge positions and velocities.

Outcome and reward terms: ``equievo.envs.sumo_outcome``. Design stages: apply
``equievo.envs.sumo_stage.SumoAttributeStage`` (per-agent counters); an element whose
agents are not both in CONTROL runs no physics and observes the rest pose.
"""

from __future__ import annotations

import copy
import dataclasses
import logging
import math
from collections.abc import Mapping, Sequence
from types import MappingProxyType
from typing import Literal

import mujoco
import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Binary, Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from equievo import keys
from equievo.envs.builder import AgentIndex, SceneIndex, SceneOptions, compile_scene
from equievo.envs.morphology import JOINT_MASK_KEY, MORPHOLOGY_LEAVES, Morphology, MorphologyError, stack_morphologies
from equievo.envs.observation import BodyState
from equievo.envs.physics import BatchedPhysics
from equievo.envs.render import SceneRenderer
from equievo.episode import EndReason, Stage, stage_from_counters
from equievo.envs.sumo_observation import (
    SUMO_NUM_SCALARS,
    SUMO_NUM_VECTORS,
    SUMO_VECTOR_CHANNEL_NAMES,
    sumo_observation,
)
from equievo.envs.sumo_outcome import (
    REWARD_TERMS,
    Outcome,
    SumoRewardWeights,
    combine_terms,
    decide,
    dense_terms,
    is_out,
    sparse_terms,
)
from equievo.envs.sumo_scene import NUM_AGENTS, PairTables, pair_index, resolve_pairs, set_arena_radius, start_layout
from equievo.envs.task_inputs import step_entry
from equievo.keys import leaf

logger = logging.getLogger(__name__)

_MODEL_CACHE_SIZE = 64
_AGENT1_RGBA = (0.35, 0.55, 0.85, 1.0)
_CONES: Mapping[str, mujoco.mjtCone] = MappingProxyType(
    {"pyramidal": mujoco.mjtCone.mjCONE_PYRAMIDAL, "elliptic": mujoco.mjtCone.mjCONE_ELLIPTIC}
)


def _content_key(pair: TensorDictBase) -> bytes:
    return b"".join(pair[name].numpy().tobytes() for name in MORPHOLOGY_LEAVES)


class AntsSumo(EnvBase):
    """Batched Ants Sumo as a TorchRL ``EnvBase`` with ``batch_size=[B]`` and an ``"agents"`` group of 2.

    Args:
        batch_size: ``[B]``, the number of scenes.
        morphology: a preset name or ``Morphology`` for both agents, a pair of them, or
            ``B`` pairs; restored on every reset.
        max_nodes: padded node count ``N`` per agent.
        timestep: physics timestep (s; SPEC §7: 0.003).
        frame_skip: physics substeps per control step (SPEC §7: 5).
        max_steps: control steps before the episode ends in a draw (SPEC §7: 500).
        arena_radius: ``(low, high)`` of the uniform ring radius drawn per episode.
        arena_height: height of the arena top (m).
        fall_height: an agent is out when its torso is below ``arena_height + fall_height``.
        weights: reward constants (``SumoRewardWeights``).
        dense_weight: ``None``: reward is the sum of all terms; a float ``alpha`` in
            ``[0, 1]``: ``alpha * dense + (1 - alpha) * sparse`` (CompetEvo's annealing;
            set it during training with ``set_dense_weight``).
        start_inner: smallest ``|x|`` of a start position before the random rotation.
        start_gap: margin from the ring edge of the start positions; ``None``:
            ``start_inner + arena_radius[0] / 2`` (CompetEvo).
        start_noise: half-width of the uniform noise on hinge positions and velocities.
        start_lift: height added to the rest height at the start.
        integrator: MuJoCo integrator.
        friction_cone: MuJoCo's friction cone. ``"pyramidal"`` (MuJoCo's default, the
            paper's code) approximates the cone with facets fixed in the contact frame,
            whose tangent axes do not turn with the scene, so a rotated scene evolves
            slightly differently (visible within one step on sliding contacts);
            ``"elliptic"`` makes the physics itself invariant under rotations about the
            arena's axis (tested), at some cost per step.
        scene_options: further scene settings; the arguments above win.
        trim_padding: gather the state and build the graph on the node rows up to the
            largest real node count of the batch only, then pad (same output, less work).
        num_threads: physics threads (``None``: all cores).
        device: device of the output tensors (physics runs on the CPU).
        seed: seed of the env's ``torch.Generator``; ``None``: non-deterministic.

    Example:
        >>> env = AntsSumo(batch_size=[2], seed=0)
        >>> td = env.rollout(3)
        >>> td["next", "agents", "reward"].shape
        torch.Size([2, 3, 2, 1])
    """

    reward_terms: tuple[str, ...] = REWARD_TERMS
    _has_frame_skip = True

    def __init__(
        self,
        batch_size: Sequence[int] | torch.Size = (1,),
        morphology: str | Morphology | Sequence = "ant",
        *,
        max_nodes: int = 32,
        timestep: float = 0.003,
        frame_skip: int = 5,
        max_steps: int = 500,
        arena_radius: tuple[float, float] = (2.5, 4.5),
        arena_height: float = 0.5,
        fall_height: float = 0.29,
        weights: SumoRewardWeights | None = None,
        dense_weight: float | None = None,
        start_inner: float = 0.3,
        start_gap: float | None = None,
        start_noise: float = 0.1,
        start_lift: float = 0.02,
        integrator: str = "RK4",
        friction_cone: Literal["pyramidal", "elliptic"] = "pyramidal",
        scene_options: SceneOptions | None = None,
        trim_padding: bool = True,
        num_threads: int | None = None,
        device: str | torch.device = "cpu",
        seed: int | None = None,
    ):
        batch_size = torch.Size(batch_size)
        if len(batch_size) != 1 or batch_size[0] < 1:
            raise ValueError(f"argument 'batch_size': expected [B] with B >= 1, got {list(batch_size)}")
        for name, value in (("max_nodes", max_nodes), ("frame_skip", frame_skip), ("max_steps", max_steps)):
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"argument {name!r}: expected a positive int, got {value!r}")
        low, high = (float(r) for r in arena_radius)
        if not (math.isfinite(low) and math.isfinite(high) and 0 < low <= high):
            raise ValueError(f"argument 'arena_radius': expected finite (low, high) with 0 < low <= high, got {arena_radius}")
        gap = start_inner + low / 2 if start_gap is None else float(start_gap)
        if not (0 <= start_inner and start_inner < low - gap):
            raise ValueError(
                f"arguments 'start_inner', 'start_gap': expected 0 <= start_inner < arena_radius[0] - start_gap, "
                f"got {start_inner}, {gap} with arena_radius[0] = {low}"
            )
        if friction_cone not in _CONES:
            raise ValueError(f"argument 'friction_cone': expected one of {sorted(_CONES)}, got {friction_cone!r}")
        for name, value in (("start_noise", start_noise), ("start_lift", start_lift), ("fall_height", fall_height)):
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"argument {name!r}: expected a finite value >= 0, got {value!r}")
        super().__init__(device=device, batch_size=batch_size)
        b = batch_size[0]
        self.max_nodes = max_nodes
        self.frame_skip = frame_skip
        self.max_steps = max_steps
        self.control_dt = timestep * frame_skip
        self.arena_radius = (low, high)
        self.arena_height = float(arena_height)
        self.fall_height = float(fall_height)
        self.weights = weights if weights is not None else SumoRewardWeights()
        self.dense_weight: float | None = None
        self.set_dense_weight(dense_weight)
        self.start_inner, self.start_gap = float(start_inner), gap
        self.start_noise, self.start_lift = float(start_noise), float(start_lift)
        self.friction_cone = friction_cone
        self.trim_padding = bool(trim_padding)
        options = scene_options if scene_options is not None else SceneOptions()
        self.scene_options = dataclasses.replace(
            options, timestep=float(timestep), integrator=integrator, arena_radius=high,
            arena_height=self.arena_height, goal_marker=False,
        )  # fmt: skip
        self._rng = torch.Generator()
        if seed is None:
            self._rng.seed()
        else:
            self._rng.manual_seed(int(seed))
        pairs = resolve_pairs(morphology, b)
        self._initial_td = torch.stack([stack_morphologies(list(p), max_nodes) for p in pairs], dim=0)
        self._initial_keys = [_content_key(self._initial_td[i]) for i in range(b)]
        self._initial_set = set(self._initial_keys)
        self._templates: dict[bytes, tuple[mujoco.MjModel, SceneIndex, AgentIndex]] = {}
        for i, pair in enumerate(pairs):
            self._template(self._initial_keys[i], pair)
        # Each scene steps a private copy of its model (the arena radius is written into it),
        # so a released MjData could never be taken again: keep no spares.
        self._physics = BatchedPhysics(b, NUM_AGENTS * max_nodes, frame_skip, num_threads, spare_datas=0)
        self._renderer = SceneRenderer()
        self._models: list[mujoco.MjModel | None] = [None] * b
        self._scenes: list[SceneIndex | None] = [None] * b
        self._model_keys: list[bytes | None] = [None] * b
        self._tables = PairTables(b, max_nodes)
        self._morph = self._initial_td.clone()
        self._radius = torch.full((b,), high)
        zeros = torch.zeros(b, NUM_AGENTS, dtype=torch.int64)
        self._stage = torch.full((b, NUM_AGENTS), int(Stage.CONTROL), dtype=torch.int64)
        self._structure_left, self._attribute_left = zeros.clone(), zeros.clone()
        self._steps = torch.zeros(b, dtype=torch.int64)
        self._end_reason = torch.zeros(b, dtype=torch.int64)
        self._outcome = zeros.clone()
        self._centre = torch.tensor([0.0, 0.0, self.arena_height])
        for i in range(b):
            self._adopt(i, self._initial_keys[i])
        self._make_spec()

    # ------------------------------------------------------------------ options
    def set_dense_weight(self, alpha: float | None) -> None:
        """Sets the annealing weight ``alpha`` of the dense terms (``None``: plain sum).

        Args:
            alpha: ``None`` or a float in ``[0, 1]`` (``sumo_outcome.competevo_dense_weight``).
        """
        if alpha is not None and not (math.isfinite(alpha) and 0.0 <= alpha <= 1.0):
            raise ValueError(f"argument 'dense_weight': expected None or a float in [0, 1], got {alpha!r}")
        self.dense_weight = None if alpha is None else float(alpha)

    @property
    def vector_channel_names(self) -> tuple[str, ...]:
        """Name of each ``NODE_VECTORS`` channel of an agent."""
        return SUMO_VECTOR_CHANNEL_NAMES

    @property
    def generator(self) -> torch.Generator:
        """The env's own random generator (radii, start states)."""
        return self._rng

    def graph_dims(self) -> dict[str, int]:
        """``num_scalars``, ``num_vectors``, ``max_nodes`` of one agent (for ``make_actor`` / ``make_critic``)."""
        return {"num_scalars": SUMO_NUM_SCALARS, "num_vectors": SUMO_NUM_VECTORS, "max_nodes": self.max_nodes}

    # ------------------------------------------------------------------ models
    def _template(self, key: bytes, pair: Sequence[Morphology]) -> tuple[mujoco.MjModel, SceneIndex, AgentIndex]:
        hit = self._templates.get(key)
        if hit is not None:
            return hit
        model, scene = compile_scene(list(pair), self.scene_options, max_nodes=self.max_nodes)
        model.opt.cone = _CONES[self.friction_cone]
        model.geom_rgba[scene[1].geom_ids] = _AGENT1_RGBA  # tell the two agents apart in pictures
        entry = (model, scene, pair_index(scene))
        if len(self._templates) >= _MODEL_CACHE_SIZE:  # evict the oldest evolved pair; initial pairs stay
            stale = next((k for k in self._templates if k not in self._initial_set), None)
            if stale is not None:
                self._templates.pop(stale)
        self._templates[key] = entry
        return entry

    def _adopt(self, i: int, key: bytes, pair: Sequence[Morphology] | None = None) -> None:
        """Gives element ``i`` its own copy of the model of morphology pair ``key``."""
        if self._model_keys[i] == key:
            return
        template, scene, merged = self._template(key, pair if pair is not None else ())
        model = copy.copy(template)
        self._models[i], self._scenes[i], self._model_keys[i] = model, scene, key
        self._physics.set_element(i, model, merged)
        self._tables.set_scene(i, scene)

    def _start_control(self, ids: list[int]) -> None:
        """Draws a radius and a start state for elements ``ids`` (models adopted) and resets their episode."""
        k = len(ids)
        g = self._rng
        low, high = self.arena_radius
        radius = low + (high - low) * torch.rand(k, generator=g, dtype=torch.float64)
        xy, _ = start_layout(radius, self.start_inner, self.start_gap, g)
        px, py = xy[..., 0], xy[..., 1]
        yaw = 2 * math.pi * torch.rand(k, NUM_AGENTS, generator=g, dtype=torch.float64)
        n3 = self.max_nodes * 3
        noise = self.start_noise * (2 * torch.rand(k, 2, NUM_AGENTS, n3, generator=g, dtype=torch.float64) - 1)
        for j, i in enumerate(ids):
            model, scene = self._models[i], self._scenes[i]
            set_arena_radius(model, scene, float(radius[j]))
            data = self._physics.set_element(i, model, self._physics.indices[i])
            for a in range(NUM_AGENTS):
                agent = scene[a]
                adr = agent.root_qpos_adr
                z = self.arena_height + agent.rest_height + self.start_lift
                data.qpos[adr : adr + 3] = (float(px[j, a]), float(py[j, a]), z)
                half = float(yaw[j, a]) / 2
                data.qpos[adr + 3 : adr + 7] = (math.cos(half), 0.0, 0.0, math.sin(half))
                valid = agent.qpos_adr.reshape(-1) >= 0
                data.qpos[agent.qpos_adr.reshape(-1)[valid]] += noise[j, 0, a].numpy()[valid]
                data.qvel[agent.dof_adr.reshape(-1)[valid]] += noise[j, 1, a].numpy()[valid]
        self._physics.forward(ids)
        idx = torch.as_tensor(ids, dtype=torch.int64)
        self._radius[idx] = radius.float()
        self._stage[idx] = int(Stage.CONTROL)
        self._steps[idx] = 0
        self._end_reason[idx] = int(EndReason.RUNNING)
        self._outcome[idx] = int(Outcome.RUNNING)

    # ------------------------------------------------------------------ state
    def body_state(self) -> tuple[BodyState, torch.Tensor]:
        """Both agents' per-node world-frame state, flattened to ``[B * 2, n]`` (agent 0, 1 per scene).

        ``n`` is ``N``, or with ``trim_padding`` one past the last real node row of the
        batch's morphologies. Linear velocities are moved from each agent's subtree
        centre of mass (where MuJoCo's ``cvel`` is expressed) to the body origins.

        Returns:
            The float32 ``BodyState`` (non-finite scenes zeroed) and the ``[B]`` finite mask.
        """
        rows = None
        if self.trim_padding:
            mask = self._morph[keys.NODE_MASK[-1]]
            rows = max(int((mask * torch.arange(1, self.max_nodes + 1)).amax()), 1)
        state = self._tables.gather(self._physics.raw, rows)
        finite = self._physics.finite()
        if not bool(finite.all()):
            keep = finite.repeat_interleave(NUM_AGENTS)
            state = state.where(keep, state.zeros_like())
        return state, finite

    # ------------------------------------------------------------------ observation
    def _output(
        self,
        state: BodyState,
        rest: torch.Tensor | None,
        terms: dict[str, torch.Tensor] | None = None,
        done: tuple[torch.Tensor, torch.Tensor] | None = None,
    ) -> TensorDict:
        b = self.batch_size[0]
        shape = (b, NUM_AGENTS)
        zeros = torch.zeros(*shape, 1)
        if terms is None:
            term_out = {name: zeros for name in self.reward_terms}
        else:
            term_out = {name: terms[name].unsqueeze(-1) for name in self.reward_terms}
        reason = self._end_reason.view(b, 1, 1).expand(b, NUM_AGENTS, 1).clone()
        agents = {
            leaf(keys.MORPHOLOGY): self._morph,
            leaf(keys.OBSERVATION): sumo_observation(state, self._morph, self._radius, self._centre, rest),
            leaf(keys.DESIGN): {
                leaf(keys.STAGE): self._stage.clone(),
                leaf(keys.STRUCTURE_STEPS_LEFT): self._structure_left.clone(),
                leaf(keys.ATTRIBUTE_STEPS_LEFT): self._attribute_left.clone(),
            },
            leaf(keys.INFO): {
                leaf(keys.CONTROL_STEPS): self._steps.view(b, 1, 1).expand(b, NUM_AGENTS, 1).clone(),
                leaf(keys.END_REASON): reason,
                leaf(keys.OUTCOME): self._outcome.unsqueeze(-1).clone(),
            },
            leaf(keys.REWARD_TERMS): term_out,
        }
        root: dict = {leaf(keys.INFO): {leaf(keys.ARENA_RADIUS): self._radius.unsqueeze(-1).clone()}}
        if terms is not None:
            agents[leaf(keys.REWARD)] = combine_terms(terms, self.dense_weight).unsqueeze(-1)
        if done is not None:
            terminated, truncated = done
            for key, value in ((keys.DONE, terminated | truncated), (keys.TERMINATED, terminated), (keys.TRUNCATED, truncated)):
                root[key] = value.unsqueeze(-1)
                agents[key] = value.view(b, 1, 1).expand(b, NUM_AGENTS, 1).clone()
        # Every value is a fresh CPU tensor of the right batch shape: skip TensorDict's checks
        # (the morphology is shared, as in MorphologyTaskEnv: it is replaced, never edited in place).
        cpu = torch.device("cpu")
        root[keys.AGENTS] = TensorDict._new_unsafe(agents, batch_size=torch.Size(shape), device=cpu)
        out = TensorDict._new_unsafe(root, batch_size=torch.Size([b]), device=cpu)
        return out if self.device == torch.device("cpu") else out.to(self.device)

    def observe(self, rest_pose: torch.Tensor | None = None) -> TensorDict:
        """The current observation of the whole batch, without stepping.

        Args:
            rest_pose: ``[B]`` bool, scenes whose agents are observed in their rest pose
                (design stages); ``None``: scenes not in CONTROL.
        """
        if rest_pose is None:
            rest_pose = (self._stage != int(Stage.CONTROL)).any(-1)
        rest_pose = rest_pose.reshape(self.batch_size[0]).cpu().bool()
        return self._output(self.body_state()[0], rest_pose if bool(rest_pose.any()) else None)

    # ------------------------------------------------------------------ specs
    def _make_spec(self) -> None:
        b, n = self.batch_size[0], self.max_nodes
        shape = (b, NUM_AGENTS)
        f32 = torch.float32
        morph = Composite(
            {
                leaf(keys.NODE_MASK): Binary(n=n, shape=(*shape, n), dtype=torch.bool),
                leaf(keys.PARENT): Bounded(low=-1, high=n - 1, shape=(*shape, n), dtype=torch.int64),
                leaf(keys.DEPTH): Bounded(low=0, high=n - 1, shape=(*shape, n), dtype=torch.int64),
                leaf(keys.BONE): Unbounded(shape=(*shape, n, 3), dtype=f32),
                leaf(keys.RADIUS): Unbounded(shape=(*shape, n), dtype=f32),
                leaf(keys.JOINT_MASK): Binary(n=3, shape=(*shape, n, 3), dtype=torch.bool),
                leaf(keys.JOINT_AXIS): Unbounded(shape=(*shape, n, 3, 3), dtype=f32),
                leaf(keys.JOINT_RANGE): Unbounded(shape=(*shape, n, 3, 2), dtype=f32),
                leaf(keys.GEAR): Unbounded(shape=(*shape, n, 3), dtype=f32),
            },
            shape=shape,
        )
        agents = Composite(shape=shape)
        agents[keys.MORPHOLOGY] = morph
        agents[keys.NODE_SCALARS] = Unbounded(shape=(*shape, n, SUMO_NUM_SCALARS), dtype=f32)
        agents[keys.NODE_VECTORS] = Unbounded(shape=(*shape, n, 3, SUMO_NUM_VECTORS), dtype=f32)
        agents[keys.NODE_POSITIONS] = Unbounded(shape=(*shape, n, 3), dtype=f32)
        for key in (keys.GRAVITY, keys.GOAL, keys.OPPONENT_VELOCITY[1:]):
            agents[key] = Unbounded(shape=(*shape, 3), dtype=f32)
        agents[keys.ACTUATOR_MASK] = Binary(n=3, shape=(*shape, n, 3), dtype=torch.bool)
        agents[keys.STAGE] = Categorical(n=len(Stage), shape=shape, dtype=torch.int64)
        agents[keys.STRUCTURE_STEPS_LEFT] = Unbounded(shape=shape, dtype=torch.int64)
        agents[keys.ATTRIBUTE_STEPS_LEFT] = Unbounded(shape=shape, dtype=torch.int64)
        for key in (keys.CONTROL_STEPS, keys.END_REASON, keys.OUTCOME[1:]):
            agents[key] = Unbounded(shape=(*shape, 1), dtype=torch.int64)
        for name in self.reward_terms:
            agents[(keys.REWARD_TERMS, name)] = Unbounded(shape=(*shape, 1), dtype=f32)
        obs = Composite(shape=(b,))
        obs[keys.AGENTS] = agents
        obs[keys.ARENA_RADIUS] = Unbounded(shape=(b, 1), dtype=f32)
        self.observation_spec = obs
        action = Composite(
            {keys.ACTION: Bounded(low=-1.0, high=1.0, shape=(*shape, n, 3), dtype=f32)}, shape=shape
        )
        self.full_action_spec = Composite({keys.AGENTS: action}, shape=(b,))
        reward = Composite({keys.REWARD: Unbounded(shape=(*shape, 1), dtype=f32)}, shape=shape)
        self.full_reward_spec = Composite({keys.AGENTS: reward}, shape=(b,))
        flags = (keys.DONE, keys.TERMINATED, keys.TRUNCATED)
        agent_done = Composite(
            {key: Categorical(n=2, shape=(*shape, 1), dtype=torch.bool) for key in flags}, shape=shape
        )
        done = Composite({key: Categorical(n=2, shape=(b, 1), dtype=torch.bool) for key in flags}, shape=(b,))
        done[keys.AGENTS] = agent_done
        self.full_done_spec = done
        # Carried back from the step input (docs/design.md §6): the episode's step count
        # and the arena radius.
        carried = Composite({keys.CONTROL_STEPS: agents[keys.CONTROL_STEPS].clone()}, shape=shape)
        state = Composite({keys.AGENTS: carried}, shape=(b,))
        state[keys.ARENA_RADIUS] = obs[keys.ARENA_RADIUS].clone()
        self.state_spec = state

    def _load_carried_state(self, tensordict: TensorDictBase) -> None:
        """Reads the step count and the arena radius back from a step's input (the env's own where missing).

        A radius that differs from the scene's is written into its model
        (``sumo_scene.set_arena_radius``), so physics, outcome and observation follow it.

        Raises:
            ValueError: an entry of the wrong size (names the key and both shapes).
        """
        b = self.batch_size[0]
        for key, size in ((keys.AGENT_CONTROL_STEPS, b * NUM_AGENTS), (keys.ARENA_RADIUS, b)):
            value = tensordict.get(key, None)
            if value is not None and value.numel() != size:
                raise ValueError(f"{key}: expected shape {list(self.state_spec[key].shape)}, got {list(value.shape)}")
        steps = tensordict.get(keys.AGENT_CONTROL_STEPS, None)
        if steps is not None:
            self._steps = steps.detach().reshape(b, NUM_AGENTS)[:, 0].cpu().to(torch.int64)
        radius = tensordict.get(keys.ARENA_RADIUS, None)
        if radius is not None:
            radius = radius.detach().reshape(b).cpu().to(self._radius.dtype)
            for i in (radius != self._radius).nonzero().squeeze(-1).tolist():
                set_arena_radius(self._models[i], self._scenes[i], float(radius[i]))
            self._radius = radius.clone()

    # ------------------------------------------------------------------ EnvBase hooks
    def _set_seed(self, seed: int | None) -> None:
        if seed is None:
            self._rng.seed()
        else:
            self._rng.manual_seed(int(seed))

    def _reset_mask(self, tensordict: TensorDictBase | None) -> torch.Tensor:
        b = self.batch_size[0]
        if tensordict is None:
            return torch.ones(b, dtype=torch.bool)
        mask, found = torch.zeros(b, dtype=torch.bool), False
        for key in (keys.RESET, keys.AGENT_RESET):
            value = tensordict.get(key, None)
            if value is not None:
                found = True
                mask |= value.reshape(b, -1).cpu().bool().any(-1)
        return mask if found else torch.ones(b, dtype=torch.bool)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        mask = self._reset_mask(tensordict)
        ids = mask.nonzero().squeeze(-1).tolist()
        if ids:
            self._morph = self._morph.where(~mask.unsqueeze(-1).expand(-1, NUM_AGENTS), self._initial_td)
            for i in ids:
                self._adopt(i, self._initial_keys[i])
            self._structure_left[mask] = 0
            self._attribute_left[mask] = 0
            self._start_control(ids)
        state, _ = self.body_state()
        design = (self._stage != int(Stage.CONTROL)).any(-1)
        return self._output(state, design if bool(design.any()) else None)

    def _per_agent(self, tensordict: TensorDictBase, key, fallback: torch.Tensor) -> torch.Tensor:
        value = tensordict.get(key, None)
        if value is None:
            return fallback
        if value.numel() != fallback.numel():
            raise ValueError(f"{key}: expected shape {list(fallback.shape)}, got {list(value.shape)}")
        return value.reshape(fallback.shape).cpu()

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        b = self.batch_size[0]
        action = step_entry(tensordict, keys.AGENT_ACTION, (b, NUM_AGENTS, self.max_nodes, 3)).detach().cpu()
        self._load_carried_state(tensordict)
        stage_in = self._per_agent(tensordict, keys.AGENT_STAGE, self._stage)
        s_left = self._per_agent(tensordict, keys.AGENT_STRUCTURE_STEPS_LEFT, self._structure_left)
        a_left = self._per_agent(tensordict, keys.AGENT_ATTRIBUTE_STEPS_LEFT, self._attribute_left)
        control = (stage_in == int(Stage.CONTROL)).all(-1)
        design = ~control
        starting = design & (s_left == 0).all(-1) & (a_left == 0).all(-1)
        compile_failed = torch.zeros(b, dtype=torch.bool)
        if bool(design.any()):
            morph_in = tensordict.get(keys.AGENT_MORPHOLOGY).detach().cpu()
            self._morph = self._morph.where(control.unsqueeze(-1).expand(-1, NUM_AGENTS), morph_in)
            if bool(starting.any()):
                compile_failed = self._rebuild(starting.nonzero().squeeze(-1).tolist())
        self._structure_left, self._attribute_left = s_left.clone(), a_left.clone()

        joint_mask = self._morph[JOINT_MASK_KEY]
        masked = torch.where(joint_mask, action, 0.0)
        bad_action = control & ~torch.isfinite(masked).flatten(1).all(dim=1)
        stepped = control & ~bad_action
        ctrl = torch.where(torch.isfinite(masked), masked, 0.0).clamp(-1.0, 1.0)
        if bool(stepped.any()):
            self._physics.set_control(ctrl.flatten(1).double().numpy())
            self._physics.step(stepped.numpy())
        self._steps = self._steps + stepped.long()

        state, finite = self.body_state()
        valid = stepped & finite
        n = self.max_nodes
        root = state.position[:, 0].view(b, NUM_AGENTS, 3)
        root_velocity = state.linear_velocity[:, 0].view(b, NUM_AGENTS, 3)
        out = is_out(root, self._radius, self.arena_height, self.fall_height) & valid.unsqueeze(-1)
        time_up = valid & (self._steps >= self.max_steps)
        outcome = decide(out, time_up)
        terms = {**sparse_terms(outcome, self.weights), **dense_terms(root, root_velocity, ctrl.view(b, NUM_AGENTS, n, 3), self.weights)}
        terms = {name: torch.where(valid.unsqueeze(-1), value, 0.0) for name, value in terms.items()}
        non_finite = stepped & ~finite
        task_end = out.any(-1)
        terminated = task_end | non_finite | bad_action | compile_failed
        truncated = time_up & ~terminated
        broken = non_finite | bad_action | compile_failed
        self._outcome = torch.where(broken.unsqueeze(-1), int(Outcome.DRAW), outcome)
        reason = torch.zeros_like(self._steps)
        reason = torch.where(truncated, int(EndReason.TRUNCATED), reason)
        reason = torch.where(task_end, int(EndReason.OUT_OF_BOUNDS), reason)
        reason = torch.where(non_finite, int(EndReason.NON_FINITE_STATE), reason)
        reason = torch.where(bad_action, int(EndReason.NON_FINITE_ACTION), reason)
        self._end_reason = torch.where(compile_failed, int(EndReason.COMPILE_FAILED), reason)
        self._stage = stage_from_counters(s_left, a_left)
        if bool(compile_failed.any()):
            self._stage = torch.where(compile_failed.unsqueeze(-1), int(Stage.CONTROL), self._stage)
        rest = design & ~starting
        return self._output(state, rest if bool(rest.any()) else None, terms, (terminated, truncated))

    def _rebuild(self, ids: list[int]) -> torch.Tensor:
        """Compiles the current morphology pairs of scenes ``ids`` and starts their control episode.

        Returns:
            ``[B]`` bool, scenes whose pair failed to compile.
        """
        failed = torch.zeros(self.batch_size[0], dtype=torch.bool)
        started = []
        for i in ids:
            row = self._morph[i]
            try:
                pair = [Morphology.from_tensordict(row[a]) for a in range(NUM_AGENTS)]
                self._adopt(i, _content_key(row), pair)
            except (MorphologyError, ValueError) as error:
                logger.warning("scene %d: morphology failed to compile, ending its episode: %s", i, error)
                failed[i] = True
                continue
            started.append(i)
        if started:
            self._start_control(started)
        return failed

    # ------------------------------------------------------------------ user helpers
    def set_state(
        self,
        index: int,
        root_positions: Sequence[Sequence[float]],
        root_quaternions: Sequence[Sequence[float]],
        joint_positions: Sequence[np.ndarray | None] | None = None,
        radius: float | None = None,
    ) -> TensorDict:
        """Sets scene ``index``'s physics state explicitly (tests, demos) and returns the observation.

        Args:
            index: the scene.
            root_positions: per agent, the root xyz (world).
            root_quaternions: per agent, the root orientation, wxyz.
            joint_positions: per agent, ``[N, 3]`` hinge angles (padding ignored); ``None``: zeros.
            radius: a new arena radius; ``None``: unchanged.

        Returns:
            The observation TensorDict of the whole batch.
        """
        data, scene = self._physics.datas[index], self._scenes[index]
        if radius is not None:
            set_arena_radius(self._models[index], scene, float(radius))
            self._radius[index] = float(radius)
        data.qvel[:] = 0.0
        for a in range(NUM_AGENTS):
            agent = scene[a]
            adr = agent.root_qpos_adr
            data.qpos[adr : adr + 3] = np.asarray(root_positions[a], dtype=np.float64)
            data.qpos[adr + 3 : adr + 7] = np.asarray(root_quaternions[a], dtype=np.float64)
            joints = None if joint_positions is None else joint_positions[a]
            valid = agent.qpos_adr >= 0
            data.qpos[agent.qpos_adr[valid]] = 0.0 if joints is None else np.asarray(joints)[valid]
        self._physics.forward([index])
        return self.observe()

    def scene(self, index: int) -> tuple[mujoco.MjModel, mujoco.MjData, SceneIndex]:
        """Scene ``index``'s model, data and index (read them; edit only through ``set_state``)."""
        return self._models[index], self._physics.datas[index], self._scenes[index]

    def arena_camera(self, distance: float | None = None, elevation: float = -40.0) -> mujoco.MjvCamera:
        """A free camera looking at the arena's centre from ``distance`` (default: 2.2 x the largest radius)."""
        camera = mujoco.MjvCamera()
        camera.type = mujoco.mjtCamera.mjCAMERA_FREE
        camera.lookat[:] = (0.0, 0.0, self.arena_height)
        camera.distance = 2.2 * self.arena_radius[1] if distance is None else float(distance)
        camera.elevation, camera.azimuth = float(elevation), 90.0
        return camera

    def render(
        self,
        index: int = 0,
        width: int = 320,
        height: int = 240,
        camera: int | str | mujoco.MjvCamera | None = None,
    ) -> np.ndarray:
        """Renders scene ``index`` offscreen (``MUJOCO_GL=egl``) to ``uint8 [height, width, 3]``.

        Args:
            index: the scene.
            width: image width (at most ``scene_options.offscreen_size[0]``).
            height: image height.
            camera: camera id or name (``"agent0/track"``...), an ``MjvCamera``, or
                ``None`` for ``arena_camera()``.
        """
        if not 0 <= index < self.batch_size[0]:
            raise ValueError(f"render argument 'index': expected 0 <= index < {self.batch_size[0]}, got {index}")
        model, data, _ = self.scene(index)
        return self._renderer.render(model, data, width, height, self.arena_camera() if camera is None else camera)

    def close(self, *, raise_if_closed: bool = True) -> None:
        """Closes the renderers and the physics thread pool."""
        self._renderer.close()
        self._physics.close()
        super().close(raise_if_closed=raise_if_closed)


__all__ = [
    "AntsSumo",
    "NUM_AGENTS",
    "SUMO_NUM_SCALARS",
    "SUMO_NUM_VECTORS",
    "SUMO_VECTOR_CHANNEL_NAMES",
    "pair_index",
    "set_arena_radius",
    "start_layout",
]  # the helpers are re-exported from sumo_scene / sumo_observation for convenience
