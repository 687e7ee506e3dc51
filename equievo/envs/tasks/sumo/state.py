"""The per-episode state of Ants Sumo: start states, the gathered body state and the carried entries.

``SumoState`` is a mixin of ``AntsSumo`` (``equievo.envs.tasks.sumo.env``). ``_start_control``
draws a match's arena radius and start layout (``sumo_scene.start_layout``; the module
docstring of ``equievo.envs.tasks.sumo.env`` describes the distribution); ``body_state`` gathers
both agents' per-node state in batched tensor ops (``sumo_scene.PairTables``). What the
step input carries back, the episode's step count and the arena radius (docs/design.md
§6), is read by ``_load_carried_state``; ``_reset_mask`` and ``_per_agent`` read the
partial-reset masks and the per-agent design entries of an input; ``set_state`` places
both bodies explicitly (tests, demos).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase

from equievo import keys
from equievo.envs.morphology.observation import BodyState
from equievo.envs.tasks.sumo.outcome import Outcome
from equievo.envs.tasks.sumo.arena import NUM_AGENTS, set_arena_radius, start_layout
from equievo.episode import EndReason, Stage


class SumoState:
    """Start, gathered and carried state of an ``AntsSumo`` (mixin; see the module docstring)."""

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


__all__ = ["SumoState"]
