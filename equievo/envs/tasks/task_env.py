"""``MorphologyTaskEnv``: the batched TorchRL base of every single-agent 3DS-MB task.

B independent MuJoCo scenes, one agent each, stepped together in C
(``equievo.envs.scene.physics``). The morphology is data in the TensorDict
(``keys.MORPHOLOGY``, part of the observation spec); the MuJoCo models and datas are
runtime state that mirrors it. Design stages (docs/design.md §3) are handled here:
elements whose input ``STAGE`` is not CONTROL run no physics and observe their edited
morphology in its rest pose; when their counters reach 0 their control episode starts
in the same step, on a model compiled from the input morphology.

A task subclass sets ``reward_terms`` and overrides the hooks:

* ``_task_scene_options(options)``: task objects in the scene (goal marker, arena).
* ``_sample_start(ids)``: start root position, yaw and hinge noise (default:
  ``U(-start_xy_range, start_xy_range)`` xy, uniform yaw, ``U(-init_noise, init_noise)``
  on hinge positions and velocities, root height ``start_height`` plus
  ``U(-start_height_noise, start_height_noise)``). ``_start_control`` then raises the
  root to at least ``max(rest height, healthy_z[0]) + start_lift``, so no body starts
  in the floor or below its own lower termination bound.
* ``_reset_task(ids, state)``: task state at the start of a control episode (goal).
* ``_task_rewards(state, action, stepped)``: reward terms ``{name: [B]}``.
* ``_task_termination(state)``: terminated mask and ``EndReason`` (default: torso height
  outside ``healthy_z``).
* ``_target_position()``: ``[B, 3]`` world target read into the observation.
* ``_task_state_specs()`` / ``_task_state()``: the per-episode task state under
  ``keys.TASK`` (default: ``keys.TARGET``, the world goal) as specs and as the env's
  ``[B, ...]`` copies.

Per-episode state travels in the TensorDict, as TorchRL's own envs keep theirs
(docs/design.md §4): the task state under ``keys.TASK`` (default the world target
``keys.TARGET``; a task adds entries by extending ``_task_state_specs`` and
``_task_state``) and the episode counters ``keys.CONTROL_STEPS`` and
``keys.GOALS_REACHED`` are in the observation and the state spec, written in every
output and read back from each step's input (``_load_carried_state``), so an env
stepped from a TensorDict continues from what that TensorDict says. The env's
attributes are copies of the last output, used only where the input lacks an entry;
``set_state`` places a body explicitly (tests, demos) and returns the observation that
carries the new state. The physics state (MuJoCo ``qpos``/``qvel``) stays in the
simulator, as in TorchRL's MuJoCo envs. The generator, design rebuilds, ``observe``,
``render`` and the masked control and end reasons of a step are
``equievo.envs.tasks.scene_env.BatchedSceneEnv``'s (shared with Ants Sumo); pictures
of a morphology (``render_morphology``) and MJCF export (``morphology_to_mjcf``) are
this class's user helpers; compiled models and observation statics per design:
``equievo.envs.scene.model_cache``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import mujoco
import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Composite, TensorSpec, Unbounded

from equievo import keys
from equievo.channels import VECTOR_CHANNEL_NAMES
from equievo.envs.inputs import (
    check_batch_size,
    check_nonnegative,
    check_positive,
    resolve_morphologies,
    select_rows,
    step_entry,
)
from equievo.envs.morphology.observation import BodyState, graph_observation_from_statics, rest_pose_state
from equievo.envs.morphology.tree import JOINT_MASK_KEY, Morphology, stack_morphologies
from equievo.envs.scene.builder import SceneOptions, compile_scene, to_mjcf
from equievo.envs.scene.model_cache import CompiledAgent, ModelCache, StaticsCache, content_key
from equievo.envs.scene.physics import BatchedPhysics
from equievo.envs.scene.render import SceneRenderer
from equievo.envs.tasks.scene_env import BatchedSceneEnv, end_reasons, mask_control
from equievo.envs.tasks.specs import task_specs
from equievo.episode import EndReason, Stage, stage_from_counters
from equievo.keys import leaf

_MODEL_CACHE_SIZE = 256


class MorphologyTaskEnv(BatchedSceneEnv):
    """Batched morphology-conditioned MuJoCo task (base class; see the module docstring).

    Args:
        batch_size: ``[B]``, the number of independent scenes.
        morphology: a preset name, a ``Morphology``, or a list of ``B`` of them: each
            element's initial morphology, restored on every reset.
        max_nodes: padded node count ``N``.
        timestep: physics timestep (s).
        frame_skip: physics substeps per control step.
        max_control_steps: control steps before truncation.
        healthy_z: ``(low, high)`` root height outside which an episode terminates.
        init_noise: half-width of the uniform noise on hinge positions and velocities.
        start_xy_range: half-width of the uniform start position in x and y.
        start_height: root height at the start of control (m, absolute; 0.75 is the
            paper's code's registered start position; Transform2Act uses 0.4).
        start_height_noise: half-width of the uniform noise on ``start_height``
            (Transform2Act: 0.1).
        start_lift: least clearance of the start above both the body's rest height
            (its lowest point on the floor) and the lower height bound.
        integrator: MuJoCo integrator (``SceneOptions.integrator``).
        friction_cone: MuJoCo's friction cone (``SceneOptions.friction_cone``):
            ``"pyramidal"`` (MuJoCo's default, the paper's code) or ``"elliptic"``.
        scene_options: further scene settings; ``timestep``, ``integrator`` and
            ``friction_cone`` above win.
        num_threads: physics threads (``None``: all cores).
        device: device of the output tensors (physics runs on the CPU).
        seed: seed of the env's ``torch.Generator``; ``None``: non-deterministic.
    """

    reward_terms: tuple[str, ...] = ()

    def __init__(
        self,
        batch_size: Sequence[int] | torch.Size = (1,),
        morphology: str | Morphology | Sequence[Morphology | str] = "ant",
        *,
        max_nodes: int = 32,
        timestep: float = 0.003,
        frame_skip: int = 5,
        max_control_steps: int = 1000,
        healthy_z: tuple[float, float] = (0.28, 0.8),
        init_noise: float = 0.1,
        start_xy_range: float = 1.0,
        start_height: float = 0.75,
        start_height_noise: float = 0.0,
        start_lift: float = 0.02,
        integrator: str = "RK4",
        friction_cone: str = "pyramidal",
        scene_options: SceneOptions | None = None,
        num_threads: int | None = None,
        device: str | torch.device = "cpu",
        seed: int | None = None,
    ):
        batch_size = check_batch_size(batch_size)
        check_positive("max_nodes", max_nodes, integer=True)
        check_positive("timestep", timestep)
        check_positive("frame_skip", frame_skip, integer=True)
        check_positive("max_control_steps", max_control_steps, integer=True)
        low, high = (float(v) for v in healthy_z)
        if not (math.isfinite(low) and math.isfinite(high) and low < high):
            raise ValueError(f"argument 'healthy_z': expected finite (low, high) with low < high, got {healthy_z}")
        check_nonnegative(
            init_noise=init_noise,
            start_xy_range=start_xy_range,
            start_height=start_height,
            start_height_noise=start_height_noise,
            start_lift=start_lift,
        )
        if num_threads is not None:
            check_positive("num_threads", num_threads, integer=True)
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
        self.healthy_z = (low, high)
        self.init_noise = float(init_noise)
        self.start_xy_range = float(start_xy_range)
        self.start_height = float(start_height)
        self.start_height_noise = float(start_height_noise)
        self.start_lift = float(start_lift)
        options = scene_options if scene_options is not None else SceneOptions()
        self.scene_options = self._task_scene_options(
            dataclasses.replace(options, timestep=float(timestep), integrator=integrator, friction_cone=friction_cone)
        )
        self._initial_morphologies = resolve_morphologies(morphology, b)
        self._initial_td = stack_morphologies(self._initial_morphologies, max_nodes)
        self._model_cache = ModelCache(_MODEL_CACHE_SIZE, on_evict=self._forget_model)
        self._initial_models = []
        pinned: dict[int, CompiledAgent] = {}
        for i, morph in enumerate(self._initial_morphologies):
            if id(morph) not in pinned:
                pinned[id(morph)] = self._compile_cached(morph, content_key(self._initial_td[i]))
            self._initial_models.append(pinned[id(morph)])
        self._physics = BatchedPhysics(b, max_nodes, frame_skip, num_threads)
        self._renderer = SceneRenderer()
        self._goal_mocap = np.full(b, -1, dtype=np.int64)
        self._morph = self._initial_td.clone()
        self._statics = StaticsCache()
        zeros = torch.zeros(b, dtype=torch.int64)
        self._stage = torch.full((b,), int(Stage.CONTROL), dtype=torch.int64)
        self._structure_left, self._attribute_left = zeros.clone(), zeros.clone()
        self._steps, self._goals_reached, self._end_reason = zeros.clone(), zeros.clone(), zeros.clone()
        self._target = torch.zeros(b, 3)
        self._gravity = torch.tensor([0.0, 0.0, -1.0]).expand(b, 3).clone()
        for i, compiled in enumerate(self._initial_models):
            self._install(i, compiled)
        self._physics.forward(range(b))
        self._make_spec()

    # ------------------------------------------------------------------ hooks
    def _task_scene_options(self, options: SceneOptions) -> SceneOptions:
        """Adds the task's objects to the scene options (default: unchanged)."""
        return options

    def _sample_start(self, count: int) -> dict[str, torch.Tensor]:
        """Draws ``count`` start states: ``xy [k, 2]``, root height ``z [k]``, ``yaw [k]``, hinge
        ``qpos``/``qvel`` noise ``[k, N, 3]`` (``z`` is raised later to the body's floor)."""
        g, n = self._rng, self.max_nodes
        return {
            "xy": (torch.rand(count, 2, generator=g, dtype=torch.float64) * 2 - 1) * self.start_xy_range,
            "z": self.start_height
            + (torch.rand(count, generator=g, dtype=torch.float64) * 2 - 1) * self.start_height_noise,
            "yaw": (torch.rand(count, generator=g, dtype=torch.float64) * 2 - 1) * math.pi,
            "qpos": (torch.rand(count, n, 3, generator=g, dtype=torch.float64) * 2 - 1) * self.init_noise,
            "qvel": (torch.rand(count, n, 3, generator=g, dtype=torch.float64) * 2 - 1) * self.init_noise,
        }

    def _reset_task(self, ids: torch.Tensor, state: BodyState) -> None:
        """Sets the task state (goal ...) of elements ``ids`` whose control episode starts."""

    def _task_rewards(self, state: BodyState, action: torch.Tensor, stepped: torch.Tensor) -> dict[str, torch.Tensor]:
        """Reward terms ``{name: [B]}`` for the elements that ``stepped`` (others are zeroed)."""
        raise NotImplementedError

    def _task_termination(self, state: BodyState) -> tuple[torch.Tensor, torch.Tensor]:
        """``[B]`` terminated mask and ``[B]`` ``EndReason``: torso height outside ``healthy_z``."""
        height = state.position[:, 0, 2]
        out = (height < self.healthy_z[0]) | (height > self.healthy_z[1])
        return out, torch.full_like(self._steps, int(EndReason.OUT_OF_BOUNDS))

    def _default_camera(self, index: int) -> int:
        """The agent's tracking camera."""
        return self._physics.indices[index].camera_id

    def _target_position(self) -> torch.Tensor:
        """``[B, 3]`` world position of the task target (read into ``GOAL``)."""
        return self._target

    def _task_state_specs(self) -> dict[NestedKey, TensorSpec]:
        """Specs of the per-episode task state under ``keys.TASK`` (default: the target)."""
        return {keys.TARGET: Unbounded(shape=(self.batch_size[0], 3), dtype=torch.float32)}

    def _task_state(self) -> dict[NestedKey, torch.Tensor]:
        """The env's copies of the ``_task_state_specs`` entries (``[B, ...]``, same numel)."""
        return {keys.TARGET: self._target}

    # ------------------------------------------------------------------ carried state
    def _carried_state(self) -> dict[NestedKey, torch.Tensor]:
        """Every entry the step input carries back: the task state and the episode counters."""
        return {**self._task_state(), keys.CONTROL_STEPS: self._steps, keys.GOALS_REACHED: self._goals_reached}

    def _load_carried_state(self, tensordict: TensorDictBase) -> None:
        """Reads the carried state back from a step's input into the env's copies.

        Raises:
            ValueError: an entry of the wrong size (names the key and both shapes).
        """
        for key, copy in self._carried_state().items():
            value = tensordict.get(key, None)
            if value is None:
                continue
            if value.numel() != copy.numel():
                expected = list(self.state_spec[key].shape)
                raise ValueError(f"{key}: expected shape {expected}, got {list(value.shape)}")
            value = value.detach().reshape(copy.shape).cpu()
            if key == keys.TARGET:
                moved = (value != copy).any(-1).nonzero().squeeze(-1).tolist()
                copy.copy_(value)
                self._move_goal_markers(moved)
            else:
                copy.copy_(value)

    def set_state(
        self,
        index: int,
        root_position: Sequence[float],
        root_quaternion: Sequence[float],
        joint_position: np.ndarray | None = None,
        target: Sequence[float] | None = None,
    ) -> TensorDict:
        """Sets element ``index``'s physics state explicitly (tests, demos) and returns the observation.

        The task state that depends on the body and the target (the navigation tasks'
        ``keys.TARGET_DISTANCE``) is recomputed, so the next step's reward measures
        progress from this state. The returned observation carries it: step with that
        TensorDict (a TensorDict observed before this call carries a distance from the
        old body state, which the navigation tasks refuse with a ``ValueError``).

        Args:
            index: batch element.
            root_position: root xyz (world).
            root_quaternion: root orientation, wxyz.
            joint_position: ``[N, 3]`` hinge angles (padding ignored); ``None``: zeros.
            target: world target position; ``None``: unchanged.

        Returns:
            The observation TensorDict of the whole batch.
        """
        data, idx = self._physics.datas[index], self._physics.indices[index]
        adr = idx.root_qpos_adr
        data.qpos[adr : adr + 3] = np.asarray(root_position, dtype=np.float64)
        data.qpos[adr + 3 : adr + 7] = np.asarray(root_quaternion, dtype=np.float64)
        data.qvel[:] = 0.0
        valid = idx.qpos_adr >= 0
        data.qpos[idx.qpos_adr[valid]] = 0.0 if joint_position is None else np.asarray(joint_position)[valid]
        if target is not None:
            self._target[index] = torch.as_tensor(target, dtype=torch.float32)
        self._physics.forward([index])
        self._on_target_changed([index])
        return self.observe()

    def _on_target_changed(self, ids: Sequence[int]) -> None:
        """Called after the targets or root positions of elements ``ids`` changed.

        Moves their goal markers to their targets (rendering only); a task that keeps
        state derived from the target (a previous distance) extends it.
        """
        self._move_goal_markers(ids)

    def _move_goal_markers(self, ids: Sequence[int]) -> None:
        """Moves the goal markers of elements ``ids`` to their targets (rendering only)."""
        for i in ids:
            mocap = int(self._goal_mocap[i])
            if mocap >= 0:
                goal = self._target[i].tolist()
                self._physics.datas[i].mocap_pos[mocap] = (goal[0], goal[1], self.scene_options.goal_size)

    # ------------------------------------------------------------------ specs
    def _make_spec(self) -> None:
        specs = task_specs(self.batch_size[0], self.max_nodes, self.reward_terms)
        observation = specs["observation"]
        for key, spec in self._task_state_specs().items():
            observation[key] = spec
        self.observation_spec = observation
        self.state_spec = Composite(
            {key: observation[key].clone() for key in self._carried_state()}, shape=observation.shape
        )
        self.action_spec = specs["action"]
        self.reward_spec = specs["reward"]
        self.done_spec = specs["done"]

    # ------------------------------------------------------------------ models
    def _compile_cached(self, morph: Morphology, key: bytes) -> CompiledAgent:
        """The compiled task scene of ``morph`` (``key``: its ``content_key``), from the cache."""
        return self._model_cache.get(key, lambda: self._compile(morph))

    def _compile(self, morph: Morphology) -> CompiledAgent:
        model, scene = compile_scene([morph], self.scene_options, max_nodes=self.max_nodes)
        return model, scene[0], int(scene.goal_mocap_id)

    def _install(self, i: int, compiled: CompiledAgent) -> None:
        """Makes element ``i`` run the compiled scene ``compiled``."""
        model, index, mocap = compiled
        self._physics.set_element(i, model, index)
        self._goal_mocap[i] = mocap

    def _adopt_design(self, i: int, row: TensorDictBase) -> None:
        self._install(i, self._compile_cached(Morphology.from_tensordict(row), content_key(row)))

    def _forget_model(self, model: mujoco.MjModel) -> None:
        if hasattr(self, "_physics"):
            self._physics.forget(model)

    def _start_control(self, ids: list[int]) -> BodyState:
        """Draws start states for elements ``ids`` (models already set) and resets their episode.

        The root starts at the drawn height, raised where needed to ``start_lift`` above
        both the body's rest height and the lower height bound.
        """
        draw = self._sample_start(len(ids))
        xy, z, yaw = draw["xy"].numpy(), draw["z"].numpy(), draw["yaw"].numpy()
        qnoise, vnoise = draw["qpos"].numpy(), draw["qvel"].numpy()
        floor = self.healthy_z[0]
        for j, i in enumerate(ids):
            data, index = self._physics.datas[i], self._physics.indices[i]
            adr = index.root_qpos_adr
            height = max(float(z[j]), max(index.rest_height, floor) + self.start_lift)
            data.qpos[adr : adr + 3] = (xy[j, 0], xy[j, 1], height)
            data.qpos[adr + 3 : adr + 7] = (math.cos(yaw[j] / 2), 0.0, 0.0, math.sin(yaw[j] / 2))
            valid = index.qpos_adr >= 0
            data.qpos[index.qpos_adr[valid]] += qnoise[j][valid]
            data.qvel[index.dof_adr[valid]] += vnoise[j][valid]
        self._physics.forward(ids)
        idx = torch.as_tensor(ids, dtype=torch.int64)
        self._stage[idx] = int(Stage.CONTROL)
        self._steps[idx] = 0
        self._goals_reached[idx] = 0
        self._end_reason[idx] = int(EndReason.RUNNING)
        state = self._physics.body_state()
        self._reset_task(idx, state)
        return state

    # ------------------------------------------------------------------ observation
    def _state(self) -> tuple[BodyState, torch.Tensor]:
        """The gathered physics state (non-finite elements zeroed) and its ``[B]`` finite mask."""
        state = self._physics.body_state()
        finite = self._physics.finite()
        if bool(finite.all()):
            return state, finite
        return state.where(finite, state.zeros_like()), finite

    def _output(
        self,
        state: BodyState,
        design_rest: torch.Tensor | None,
        terms: dict[str, torch.Tensor] | None = None,
        done: tuple[torch.Tensor, torch.Tensor] | None = None,
    ) -> TensorDict:
        """Builds the output TensorDict of every element in one go.

        Args:
            state: the (finite) physics state.
            design_rest: ``[B]`` bool, elements observed in their rest pose (design
                stages); ``None``: none.
            terms: reward terms ``{name: [B]}``; ``None`` at reset (terms written as 0,
                no reward entry).
            done: ``(terminated, truncated)`` ``[B]`` masks; ``None`` at reset.
        """
        valid = None
        if design_rest is not None:
            state = state.where(~design_rest, rest_pose_state(self._morph))
            valid = ~design_rest
        graph = graph_observation_from_statics(state, self._statics.get(self._morph), self._target_position(), valid)
        source = {
            leaf(keys.MORPHOLOGY): self._morph,
            leaf(keys.OBSERVATION): {
                leaf(keys.NODE_SCALARS): graph[leaf(keys.NODE_SCALARS)],
                leaf(keys.NODE_VECTORS): graph[leaf(keys.NODE_VECTORS)],
                leaf(keys.NODE_POSITIONS): graph[leaf(keys.NODE_POSITIONS)],
                leaf(keys.GRAVITY): self._gravity,
                leaf(keys.GOAL): graph[leaf(keys.GOAL)],
                leaf(keys.ACTUATOR_MASK): self._morph[JOINT_MASK_KEY],
            },
            leaf(keys.DESIGN): self._design_entries(),
            leaf(keys.INFO): {
                leaf(keys.GOALS_REACHED): self._goals_reached.unsqueeze(-1).clone(),
                leaf(keys.CONTROL_STEPS): self._steps.unsqueeze(-1).clone(),
                leaf(keys.END_REASON): self._end_reason.unsqueeze(-1).clone(),
            },
            leaf(keys.REWARD_TERMS): self._term_entries(terms),
            leaf(keys.TASK): {
                leaf(k): v.reshape(self.state_spec[k].shape).clone() for k, v in self._task_state().items()
            },
        }
        if terms is not None:
            total = torch.stack([terms[name] for name in self.reward_terms], dim=-1).sum(-1, keepdim=True)
            source[keys.REWARD] = total
        if done is not None:
            terminated, truncated = done
            source[keys.DONE] = (terminated | truncated).unsqueeze(-1)
            source[keys.TERMINATED] = terminated.unsqueeze(-1)
            source[keys.TRUNCATED] = truncated.unsqueeze(-1)
        # All values are fresh CPU tensors of batch [B]: skip TensorDict's checks.
        out = TensorDict._new_unsafe(source, batch_size=self.batch_size, device=torch.device("cpu"))
        return out if self.device == torch.device("cpu") else out.to(self.device)

    # ------------------------------------------------------------------ EnvBase hooks
    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        b = self.batch_size[0]
        reset = tensordict.get(keys.RESET, None) if tensordict is not None else None
        mask = torch.ones(b, dtype=torch.bool) if reset is None else reset.reshape(b).cpu().bool()
        ids = mask.nonzero().squeeze(-1).tolist()
        if ids:
            self._morph = select_rows(~mask, self._morph, self._initial_td)
            for i in ids:
                self._install(i, self._initial_models[i])
            self._structure_left[mask] = 0
            self._attribute_left[mask] = 0
            state = self._start_control(ids)
            finite = self._physics.finite()
            if not bool(finite.all()):
                state = state.where(finite, state.zeros_like())
        else:
            state, _ = self._state()
        design = self._design_scenes()
        return self._output(state, design if bool(design.any()) else None)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        b = self.batch_size[0]
        action = step_entry(tensordict, keys.ACTION, (b, self.max_nodes, 3)).detach().cpu()
        self._load_carried_state(tensordict)
        stage_in = tensordict.get(keys.STAGE, None)
        stage_in = self._stage if stage_in is None else stage_in.reshape(b).cpu()
        s_left = tensordict.get(keys.STRUCTURE_STEPS_LEFT, None)
        a_left = tensordict.get(keys.ATTRIBUTE_STEPS_LEFT, None)
        s_left = self._structure_left if s_left is None else s_left.reshape(b).cpu()
        a_left = self._attribute_left if a_left is None else a_left.reshape(b).cpu()
        control = stage_in == int(Stage.CONTROL)
        design = ~control
        any_design = bool(design.any())
        starting = design & (s_left == 0) & (a_left == 0)
        compile_failed = None
        if any_design:
            morph_in = tensordict.get(keys.MORPHOLOGY).detach().cpu()
            self._morph = select_rows(control, self._morph, morph_in)
            if bool(starting.any()):
                compile_failed = self._rebuild(starting.nonzero().squeeze(-1).tolist())
                if not bool(compile_failed.any()):
                    compile_failed = None
        # In place: the env is an nn.Module, whose attribute assignment is slow.
        self._structure_left.copy_(s_left)
        self._attribute_left.copy_(a_left)

        ctrl, bad_action, stepped = mask_control(action, self._morph[JOINT_MASK_KEY], control)
        if bool(stepped.any()):
            self._physics.set_control(ctrl.flatten(1).numpy())  # float32 -> float64 on assignment: exact
            self._physics.step(stepped.numpy())
        self._steps.add_(stepped)

        state, finite = self._state()
        stepped_finite = stepped & finite
        terms = self._task_rewards(state, ctrl, stepped_finite)
        terms = {name: torch.where(stepped_finite, value, 0.0) for name, value in terms.items()}
        out_of_task, task_reason = self._task_termination(state)
        non_finite = stepped & ~finite
        task_end = stepped_finite & out_of_task
        terminated = non_finite | task_end | bad_action
        if compile_failed is not None:
            terminated = terminated | compile_failed
        truncated = stepped & ~terminated & (self._steps >= self.max_control_steps)
        self._end_reason.copy_(end_reasons(truncated, task_end, task_reason, non_finite, bad_action, compile_failed))
        stage = stage_from_counters(s_left, a_left)
        if compile_failed is not None:
            stage = torch.where(compile_failed, int(Stage.CONTROL), stage)
        self._stage.copy_(stage)

        rest = design & ~starting if any_design else None
        return self._output(state, rest, terms, (terminated, truncated))

    # ------------------------------------------------------------------ user helpers
    def render_morphology(
        self,
        morphology: Morphology | TensorDictBase,
        width: int = 320,
        height: int = 240,
        camera: int | str | mujoco.MjvCamera | None = None,
    ) -> np.ndarray:
        """Renders a morphology standing at rest in the task scene (design stages, pictures).

        Args:
            morphology: a ``Morphology`` or one row of ``keys.MORPHOLOGY`` (batch ``[]``).
            width: image width in pixels.
            height: image height in pixels.
            camera: camera id, name or ``MjvCamera``; ``None`` for the agent's tracking camera.

        Returns:
            ``uint8 [height, width, 3]`` RGB image.

        Raises:
            MorphologyError: if the morphology does not compile.
        """
        if isinstance(morphology, TensorDictBase):
            key, morphology = content_key(morphology), Morphology.from_tensordict(morphology)
        else:
            key = content_key(morphology.to_tensordict(self.max_nodes))
        model, index, _ = self._compile_cached(morphology, key)
        data = mujoco.MjData(model)
        mujoco.mj_forward(model, data)  # tracking cameras need the subtree centres of mass
        return self._renderer.render(
            model, data, width=width, height=height, camera=index.camera_id if camera is None else camera
        )

    def morphology(self, index: int) -> Morphology:
        """The current morphology of element ``index`` (as used by its model)."""
        return Morphology.from_tensordict(self._morph[index])

    def morphology_to_mjcf(self, index: int = 0) -> str:
        """MJCF XML of element ``index``'s current (possibly evolved) morphology in the task scene."""
        return to_mjcf([self.morphology(index)], self.scene_options, max_nodes=self.max_nodes)

    @property
    def vector_channel_names(self) -> tuple[str, ...]:
        """Name of each ``keys.NODE_VECTORS`` channel (``equievo.channels.VECTOR_LAYOUT``)."""
        return VECTOR_CHANNEL_NAMES


__all__ = ["MorphologyTaskEnv"]
