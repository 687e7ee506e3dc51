"""Ants Sumo (3DS-MB, paper §4.1, App. E.1; docs/design.md §6): two ants in one arena, TorchRL's multi-agent layout.

Each of the ``B`` scenes holds two agents on a cylinder arena centred at the origin
(top at ``arena_height``, radius ``U(arena_radius)`` drawn at every control start).
Every per-agent entry lives under ``keys.AGENTS`` with batch ``[B, 2]``, holding the
single-agent keys of docs/design.md §1-§5 unchanged (``(AGENTS, *keys.NODE_SCALARS)``
is ``[B, 2, N, S]``, ``keys.AGENT_ACTION`` ``[B, 2, N, 3]``, ``keys.AGENT_REWARD`` and
``keys.AGENT_DONE`` ``[B, 2, 1]``), so a single-agent actor or critic runs on
``td[keys.AGENTS]`` (it flattens any batch shape) and TorchRL's multi-agent tools see
the group ``"agents"``. ``DONE`` / ``TERMINATED`` / ``TRUNCATED`` are also written at the
root ``[B, 1]`` (an episode always ends for both agents at once).

Observation of each agent (``equievo.envs.tasks.sumo.observation``, docs/design.md §6): its
own body graph as in Ant Navigation with the opponent's root as the target, plus the
arena radius (a scalar) and two vector channels, ``arena_centre`` and
``opponent_velocity``; every vector is a world-frame difference or velocity about the
arena's axis, so O_g(3) about that axis is exact.

Arena radius (``equievo.envs.tasks.sumo.arena``): the cylinder is a world geom, so each scene owns a private copy of its
compiled model, and a new radius is written into ``geom_size``, ``geom_rbound``,
``geom_aabb`` and the arena's leaf of the world body's ``bvh_aabb`` (exactly the model
fields a recompile changes; tested against a compiled model). That costs four numbers
per episode instead of a compile.

Start (CompetEvo's ``_reset_agents``, rotated): one agent at ``x ~ U(-R + gap,
-inner)``, the other at ``x ~ U(inner, R - gap)``, each ``y`` inside the ring less
``gap`` (``gap = inner + arena_radius[0] / 2``), then both rotated by one uniform angle
about the centre so the start distribution is itself rotation invariant; independent
uniform yaws; roots at their rest height on the arena top plus ``start_lift``, or at
``start_height`` where that is higher (the paper's code: 1.5, a 1 m drop);
``U(-init_noise, init_noise)`` on hinge positions and velocities.

State: ``body_state`` gathers both agents' per-node state in batched tensor ops
(``equievo.envs.tasks.sumo.arena.PairTables``). What the step input carries back, the
episode's step count and the arena radius (docs/design.md §6), is read by
``_load_carried_state``; ``_reset_mask`` and ``_per_agent`` read the partial-reset masks
and the per-agent design entries of an input; ``set_state`` places both bodies
explicitly (tests, demos); ``scene`` and ``arena_camera`` are what pictures look at.

Outcome and reward terms: ``equievo.envs.tasks.sumo.outcome``; specs: ``equievo.envs.tasks.sumo.specs``;
the pair templates: ``equievo.envs.tasks.sumo.models.PairTemplates`` (rendering, the
generator, design rebuilds and ``observe`` are those of
``equievo.envs.tasks.scene_env.BatchedSceneEnv``, shared with the navigation tasks). Design stages: apply
``equievo.envs.stages.sumo_attribute.SumoAttributeStage`` (per-agent counters); an element whose
agents are not both in CONTROL runs no physics and observes the rest pose.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from collections.abc import Sequence
from typing import Literal

import mujoco
import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase

from equievo import keys
from equievo.envs.inputs import check_batch_size, check_nonnegative, step_entry
from equievo.envs.morphology.observation import BodyState
from equievo.envs.morphology.tree import JOINT_MASK_KEY, Morphology, stack_morphologies
from equievo.envs.scene.builder import SceneIndex, SceneOptions
from equievo.envs.scene.model_cache import content_key
from equievo.envs.scene.physics import BatchedPhysics
from equievo.envs.scene.render import SceneRenderer
from equievo.envs.tasks.scene_env import BatchedSceneEnv, end_reasons, mask_control
from equievo.envs.tasks.sumo.arena import (
    NUM_AGENTS,
    PairTables,
    pair_index,
    resolve_pairs,
    set_arena_radius,
    start_layout,
)
from equievo.envs.tasks.sumo.models import CONES as _CONES
from equievo.envs.tasks.sumo.models import PairTemplates
from equievo.envs.tasks.sumo.observation import (
    SUMO_NUM_SCALARS,
    SUMO_NUM_VECTORS,
    SUMO_VECTOR_CHANNEL_NAMES,
    sumo_observation,
)
from equievo.envs.tasks.sumo.outcome import (
    REWARD_TERMS,
    Outcome,
    SumoRewardWeights,
    combine_terms,
    decide,
    dense_terms,
    is_out,
    sparse_terms,
)
from equievo.envs.tasks.sumo.specs import sumo_specs
from equievo.episode import EndReason, Stage, stage_from_counters
from equievo.keys import leaf


class AntsSumo(BatchedSceneEnv):
    """Batched Ants Sumo as a TorchRL ``EnvBase`` with ``batch_size=[B]`` and an ``"agents"`` group of 2.

    Args:
        batch_size: ``[B]``, the number of scenes.
        morphology: a preset name or ``Morphology`` for both agents, a pair of them, or
            ``B`` pairs; restored on every reset.
        max_nodes: padded node count ``N`` per agent.
        timestep: physics timestep (s; the paper's code: 0.003).
        frame_skip: physics substeps per control step (the paper's code: 5).
        max_control_steps: control steps before the episode ends in a draw (paper §4.2: 500).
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
        init_noise: half-width of the uniform noise on hinge positions and velocities.
        start_lift: height added to the rest height at the start.
        start_height: ``None``: roots start at their rest height on the arena top plus
            ``start_lift``; a height ``h`` (m, absolute): roots start at
            ``max(h, that height)``, dropped onto the arena (the paper's code registers its
            torsos at z 1.5, 1 m above the arena top; ``task=ants_sumo``'s default).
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
    _scene_name = "scene"

    def __init__(
        self,
        batch_size: Sequence[int] | torch.Size = (1,),
        morphology: str | Morphology | Sequence = "ant",
        *,
        max_nodes: int = 32,
        timestep: float = 0.003,
        frame_skip: int = 5,
        max_control_steps: int = 500,
        arena_radius: tuple[float, float] = (2.5, 4.5),
        arena_height: float = 0.5,
        fall_height: float = 0.29,
        weights: SumoRewardWeights | None = None,
        dense_weight: float | None = None,
        start_inner: float = 0.3,
        start_gap: float | None = None,
        init_noise: float = 0.1,
        start_lift: float = 0.02,
        start_height: float | None = None,
        integrator: str = "RK4",
        friction_cone: Literal["pyramidal", "elliptic"] = "pyramidal",
        scene_options: SceneOptions | None = None,
        trim_padding: bool = True,
        num_threads: int | None = None,
        device: str | torch.device = "cpu",
        seed: int | None = None,
    ):
        batch_size = check_batch_size(batch_size)
        for name, value in (
            ("max_nodes", max_nodes),
            ("frame_skip", frame_skip),
            ("max_control_steps", max_control_steps),
        ):
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"argument {name!r}: expected a positive int, got {value!r}")
        low, high = (float(r) for r in arena_radius)
        if not (math.isfinite(low) and math.isfinite(high) and 0 < low <= high):
            raise ValueError(
                f"argument 'arena_radius': expected finite (low, high) with 0 < low <= high, got {arena_radius}"
            )
        gap = start_inner + low / 2 if start_gap is None else float(start_gap)
        if not (0 <= start_inner and start_inner < low - gap):
            raise ValueError(
                f"arguments 'start_inner', 'start_gap': expected 0 <= start_inner < arena_radius[0] - start_gap, "
                f"got {start_inner}, {gap} with arena_radius[0] = {low}"
            )
        if friction_cone not in _CONES:
            raise ValueError(f"argument 'friction_cone': expected one of {sorted(_CONES)}, got {friction_cone!r}")
        check_nonnegative(init_noise=init_noise, start_lift=start_lift, fall_height=fall_height)
        if start_height is not None and not (math.isfinite(start_height) and start_height >= 0):
            raise ValueError(f"argument 'start_height': expected None or a finite value >= 0, got {start_height!r}")
        super().__init__(
            batch_size,
            max_nodes=max_nodes,
            timestep=timestep,
            frame_skip=frame_skip,
            max_control_steps=max_control_steps,
            device=device,
            seed=seed,
        )
        b = batch_size[0]
        self.arena_radius = (low, high)
        self.arena_height = float(arena_height)
        self.fall_height = float(fall_height)
        self.weights = weights if weights is not None else SumoRewardWeights()
        self.dense_weight: float | None = None
        self.set_dense_weight(dense_weight)
        self.start_inner, self.start_gap = float(start_inner), gap
        self.init_noise, self.start_lift = float(init_noise), float(start_lift)
        self.start_height = None if start_height is None else float(start_height)
        self.friction_cone = friction_cone
        self.trim_padding = bool(trim_padding)
        options = scene_options if scene_options is not None else SceneOptions()
        self.scene_options = dataclasses.replace(
            options,
            timestep=float(timestep),
            integrator=integrator,
            arena_radius=high,
            arena_height=self.arena_height,
            goal_marker=False,
        )
        pairs = resolve_pairs(morphology, b)
        self._initial_td = torch.stack([stack_morphologies(list(p), max_nodes) for p in pairs], dim=0)
        self._initial_keys = [content_key(self._initial_td[i]) for i in range(b)]
        self._templates = PairTemplates(self.scene_options, max_nodes, friction_cone, pinned=self._initial_keys)
        for i, pair in enumerate(pairs):
            self._templates.get(self._initial_keys[i], pair)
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
            alpha: ``None`` or a float in ``[0, 1]`` (``equievo.envs.tasks.sumo.outcome.competevo_dense_weight``).
        """
        if alpha is not None and not (math.isfinite(alpha) and 0.0 <= alpha <= 1.0):
            raise ValueError(f"argument 'dense_weight': expected None or a float in [0, 1], got {alpha!r}")
        self.dense_weight = None if alpha is None else float(alpha)

    @property
    def vector_channel_names(self) -> tuple[str, ...]:
        """Name of each ``NODE_VECTORS`` channel of an agent."""
        return SUMO_VECTOR_CHANNEL_NAMES

    def graph_dims(self) -> dict[str, int]:
        """``num_scalars``, ``num_vectors``, ``max_nodes`` of one agent (for ``make_actor`` / ``make_critic``)."""
        return {"num_scalars": SUMO_NUM_SCALARS, "num_vectors": SUMO_NUM_VECTORS, "max_nodes": self.max_nodes}

    # ------------------------------------------------------------------ models
    def _adopt(self, i: int, key: bytes, pair: Sequence[Morphology] | None = None) -> None:
        """Gives element ``i`` its own copy of the model of morphology pair ``key``."""
        if self._model_keys[i] == key:
            return
        template, scene, merged = self._templates.get(key, pair if pair is not None else ())
        model = copy.copy(template)
        self._models[i], self._scenes[i], self._model_keys[i] = model, scene, key
        self._physics.set_element(i, model, merged)
        self._tables.set_scene(i, scene)

    def _adopt_design(self, i: int, row: TensorDictBase) -> None:
        """Compiles (or finds) the designed pair ``row`` (``[2]`` morphology rows) of scene ``i`` and adopts it."""
        pair = [Morphology.from_tensordict(row[a]) for a in range(NUM_AGENTS)]
        self._adopt(i, content_key(row), pair)

    # ------------------------------------------------------------------ start, gathered and carried state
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
        noise = self.init_noise * (2 * torch.rand(k, 2, NUM_AGENTS, n3, generator=g, dtype=torch.float64) - 1)
        for j, i in enumerate(ids):
            model, scene = self._models[i], self._scenes[i]
            set_arena_radius(model, scene, float(radius[j]))
            data = self._physics.set_element(i, model, self._physics.indices[i])
            for a in range(NUM_AGENTS):
                agent = scene[a]
                adr = agent.root_qpos_adr
                z = self.arena_height + agent.rest_height + self.start_lift
                z = z if self.start_height is None else max(z, self.start_height)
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

    def _state(self) -> tuple[BodyState, torch.Tensor]:
        return self.body_state()

    def _load_carried_state(self, tensordict: TensorDictBase) -> None:
        """Reads the step count and the arena radius back from a step's input (the env's own where missing).

        A radius that differs from the scene's is written into its model
        (``equievo.envs.tasks.sumo.arena.set_arena_radius``), so physics, outcome and observation follow it.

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

    def _per_agent(self, tensordict: TensorDictBase, key, fallback: torch.Tensor) -> torch.Tensor:
        value = tensordict.get(key, None)
        if value is None:
            return fallback
        if value.numel() != fallback.numel():
            raise ValueError(f"{key}: expected shape {list(fallback.shape)}, got {list(value.shape)}")
        return value.reshape(fallback.shape).cpu()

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
        reason = self._end_reason.view(b, 1, 1).expand(b, NUM_AGENTS, 1).clone()
        agents = {
            leaf(keys.MORPHOLOGY): self._morph,
            leaf(keys.OBSERVATION): sumo_observation(state, self._morph, self._radius, self._centre, rest),
            leaf(keys.DESIGN): self._design_entries(),
            leaf(keys.INFO): {
                leaf(keys.CONTROL_STEPS): self._steps.view(b, 1, 1).expand(b, NUM_AGENTS, 1).clone(),
                leaf(keys.END_REASON): reason,
                leaf(keys.OUTCOME): self._outcome.unsqueeze(-1).clone(),
            },
            leaf(keys.REWARD_TERMS): self._term_entries(terms),
        }
        root: dict = {leaf(keys.INFO): {leaf(keys.ARENA_RADIUS): self._radius.unsqueeze(-1).clone()}}
        if terms is not None:
            agents[leaf(keys.REWARD)] = combine_terms(terms, self.dense_weight).unsqueeze(-1)
        if done is not None:
            terminated, truncated = done
            for key, value in (
                (keys.DONE, terminated | truncated),
                (keys.TERMINATED, terminated),
                (keys.TRUNCATED, truncated),
            ):
                root[key] = value.unsqueeze(-1)
                agents[key] = value.view(b, 1, 1).expand(b, NUM_AGENTS, 1).clone()
        # Every value is a fresh CPU tensor of the right batch shape: skip TensorDict's checks
        # (the morphology is shared, as in MorphologyTaskEnv: it is replaced, never edited in place).
        cpu = torch.device("cpu")
        root[keys.AGENTS] = TensorDict._new_unsafe(agents, batch_size=torch.Size(shape), device=cpu)
        out = TensorDict._new_unsafe(root, batch_size=torch.Size([b]), device=cpu)
        return out if self.device == torch.device("cpu") else out.to(self.device)

    # ------------------------------------------------------------------ views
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

    def _default_camera(self, index: int) -> mujoco.MjvCamera:
        """The arena camera (every scene has the same arena centre)."""
        return self.arena_camera()

    # ------------------------------------------------------------------ specs
    def _make_spec(self) -> None:
        specs = sumo_specs(self.batch_size[0], self.max_nodes, self.reward_terms)
        self.observation_spec = specs["observation"]
        self.full_action_spec = specs["action"]
        self.full_reward_spec = specs["reward"]
        self.full_done_spec = specs["done"]
        self.state_spec = specs["state"]

    # ------------------------------------------------------------------ EnvBase hooks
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
        design = self._design_scenes()
        return self._output(state, design if bool(design.any()) else None)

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

        ctrl, bad_action, stepped = mask_control(action, self._morph[JOINT_MASK_KEY], control)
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
        time_up = valid & (self._steps >= self.max_control_steps)
        outcome = decide(out, time_up)
        terms = {
            **sparse_terms(outcome, self.weights),
            **dense_terms(root, root_velocity, ctrl.view(b, NUM_AGENTS, n, 3), self.weights),
        }
        terms = {name: torch.where(valid.unsqueeze(-1), value, 0.0) for name, value in terms.items()}
        non_finite = stepped & ~finite
        task_end = out.any(-1)
        terminated = task_end | non_finite | bad_action | compile_failed
        truncated = time_up & ~terminated
        broken = non_finite | bad_action | compile_failed
        self._outcome = torch.where(broken.unsqueeze(-1), int(Outcome.DRAW), outcome)
        self._end_reason = end_reasons(
            truncated, task_end, int(EndReason.OUT_OF_BOUNDS), non_finite, bad_action, compile_failed
        )
        self._stage = stage_from_counters(s_left, a_left)
        if bool(compile_failed.any()):
            self._stage = torch.where(compile_failed.unsqueeze(-1), int(Stage.CONTROL), self._stage)
        rest = design & ~starting
        return self._output(state, rest if bool(rest.any()) else None, terms, (terminated, truncated))


__all__ = [
    "AntsSumo",
    "NUM_AGENTS",
    "SUMO_NUM_SCALARS",
    "SUMO_NUM_VECTORS",
    "SUMO_VECTOR_CHANNEL_NAMES",
    "pair_index",
    "set_arena_radius",
    "start_layout",
]  # the helpers are re-exported from arena / observation for convenience
