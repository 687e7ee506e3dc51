"""Batched MuJoCo stepping: B independent (model, data) pairs advanced together in C.

Each batch element owns an ``MjData`` over its own ``MjModel`` (elements may share a
model: a model is read-only while stepping). ``BatchedPhysics.step`` runs
``frame_skip`` substeps for every active element with ``mujoco.mj_step(m, d, nstep)``
from a thread pool (MuJoCo releases the GIL), then recomputes kinematics and
velocities (``mj_kinematics``, ``mj_comPos``, ``mj_comVel``) so that body positions
and velocities describe the state *after* the step (``mj_step`` leaves them one
integration behind), and copies the raw arrays into preallocated padded buffers.

Why a thread pool and not ``mujoco.rollout``: rollout only batches models of the same
size, and evolved morphologies all differ, so it would degenerate to one call per
element; on the fixed ant at B=64, 2 threads, the two measured within noise of each
other (4-9k control steps/s each on the shared 2-core machine). The pool handles any
mix of models and hands back full ``MjData`` (positions, frames, velocities).

Per element the worker does only contiguous slice copies; all gathers by node (body
ids, hinge addresses) are one batched tensor op over index tables (``body_index``,
``qpos_index``, ``dof_index``, ``actuator_index``) kept per element and refreshed when
an element adopts a new model.
"""

from __future__ import annotations

import logging
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import mujoco
import numpy as np
import torch

from equievo.envs.builder import AgentIndex
from equievo.envs.observation import BodyState

logger = logging.getLogger(__name__)


@dataclass
class RawState:
    """Views (torch, sharing memory with the numpy buffers) of the padded raw arrays.

    Attributes:
        xpos: ``[B, nbody_max, 3]`` float64 body positions, world frame.
        xmat: ``[B, nbody_max, 9]`` float64 body frames (row-major rotation matrices).
        cvel: ``[B, nbody_max, 6]`` float64 com-based velocities ``[angular, linear]``,
            world orientation, about ``subtree_com`` of each body's tree root.
        subtree_com: ``[B, nbody_max, 3]`` float64 subtree centres of mass.
        qpos: ``[B, nq_max]`` float64.
        qvel: ``[B, nv_max]`` float64.
    """

    xpos: torch.Tensor
    xmat: torch.Tensor
    cvel: torch.Tensor
    subtree_com: torch.Tensor
    qpos: torch.Tensor
    qvel: torch.Tensor


def _disable_autoreset(model: mujoco.MjModel) -> None:
    # MuJoCo silently resets a diverged state to qpos0 unless told not to; we want to
    # see the NaN and end the episode with END_REASON NON_FINITE_STATE instead.
    model.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_AUTORESET)


class BatchedPhysics:
    """B MuJoCo scenes, stepped together from a thread pool.

    Args:
        batch_size: number of elements ``B``.
        max_nodes: padded node count ``N`` of the index tables.
        frame_skip: physics substeps per control step.
        num_threads: worker threads; ``None``: ``os.cpu_count()``; 1 steps inline.
    """

    def __init__(self, batch_size: int, max_nodes: int, frame_skip: int, num_threads: int | None = None):
        if batch_size < 1:
            raise ValueError(f"BatchedPhysics argument 'batch_size': expected >= 1, got {batch_size}")
        if frame_skip < 1:
            raise ValueError(f"BatchedPhysics argument 'frame_skip': expected >= 1, got {frame_skip}")
        num_threads = (os.cpu_count() or 1) if num_threads is None else num_threads
        if num_threads < 1:
            raise ValueError(f"BatchedPhysics argument 'num_threads': expected >= 1, got {num_threads}")
        self.batch_size = batch_size
        self.max_nodes = max_nodes
        self.frame_skip = frame_skip
        self.num_threads = min(num_threads, batch_size)
        self.models: list[mujoco.MjModel | None] = [None] * batch_size
        self.datas: list[mujoco.MjData | None] = [None] * batch_size
        self.indices: list[AgentIndex | None] = [None] * batch_size
        self._sizes = np.zeros((batch_size, 4), dtype=np.int64)  # nbody, nq, nv, nu
        self._executor: ThreadPoolExecutor | None = None
        n3 = max_nodes * 3
        # Padded index tables; padding points at row 0 of the raw arrays (the world
        # body / qpos[0]) and is masked by the morphology masks downstream.
        self.body_index = torch.zeros(batch_size, max_nodes, dtype=torch.int64)
        self.root_index = torch.zeros(batch_size, dtype=torch.int64)
        self.qpos_index = torch.zeros(batch_size, n3, dtype=torch.int64)
        self.dof_index = torch.zeros(batch_size, n3, dtype=torch.int64)
        self._actuator_index = np.zeros((batch_size, n3), dtype=np.int64)
        self._allocate(nbody=max_nodes + 2, nq=n3 + 7, nv=n3 + 6, nu=n3)

    # ------------------------------------------------------------------ buffers
    def _allocate(self, nbody: int, nq: int, nv: int, nu: int) -> None:
        b = self.batch_size
        old = getattr(self, "_np", None)
        self._np = {
            "xpos": np.zeros((b, nbody, 3)),
            "xmat": np.zeros((b, nbody, 9)),
            "cvel": np.zeros((b, nbody, 6)),
            "subtree_com": np.zeros((b, nbody, 3)),
            "qpos": np.zeros((b, nq)),
            "qvel": np.zeros((b, nv)),
        }
        if old is not None:
            for name, array in old.items():
                new = self._np[name]
                new[:, : array.shape[1]] = array
        self._ctrl = np.zeros((b, nu + 1))  # last column: sink for padded actions
        self._actuator_index[self._actuator_index >= nu] = nu
        self.raw = RawState(**{name: torch.from_numpy(a) for name, a in self._np.items()})

    def _ensure_capacity(self, model: mujoco.MjModel) -> None:
        cap = (self._np["xpos"].shape[1], self._np["qpos"].shape[1], self._np["qvel"].shape[1], self._ctrl.shape[1] - 1)
        need = (model.nbody, model.nq, model.nv, model.nu)
        if any(n > c for n, c in zip(need, cap)):
            old_sink = cap[3]
            self._allocate(*(max(n, c) for n, c in zip(need, cap)))
            self._actuator_index[self._actuator_index == old_sink] = self._ctrl.shape[1] - 1

    # ------------------------------------------------------------------ elements
    def set_element(self, i: int, model: mujoco.MjModel, index: AgentIndex) -> mujoco.MjData:
        """Makes element ``i`` run ``model``; returns its (fresh or reset) ``MjData``.

        A new ``MjData`` is made only when the model changes; otherwise the existing one
        is reset with ``mj_resetData``. The caller sets the state, then calls
        ``forward``.
        """
        if self.models[i] is model and self.datas[i] is not None:
            data = self.datas[i]
            mujoco.mj_resetData(model, data)
            return data
        _disable_autoreset(model)
        self._ensure_capacity(model)
        data = mujoco.MjData(model)
        self.models[i], self.datas[i], self.indices[i] = model, data, index
        self._sizes[i] = (model.nbody, model.nq, model.nv, model.nu)
        for array in self._np.values():
            array[i] = 0.0
        sink = self._ctrl.shape[1] - 1
        body = index.body_id.copy()
        body[body < 0] = 0
        self.body_index[i] = torch.from_numpy(body)
        self.root_index[i] = int(index.root_body_id)
        for table, source in ((self.qpos_index, index.qpos_adr), (self.dof_index, index.dof_adr)):
            flat = source.reshape(-1).copy()
            flat[flat < 0] = 0
            table[i] = torch.from_numpy(flat)
        act = index.actuator_id.reshape(-1).copy()
        act[act < 0] = sink
        self._actuator_index[i] = act
        return data

    def forward(self, ids: np.ndarray | list[int]) -> None:
        """Runs ``mj_forward`` for elements ``ids`` and copies their state into the buffers."""
        for i in ids:
            mujoco.mj_forward(self.models[i], self.datas[i])
            self._copy_out(i)

    def _copy_out(self, i: int) -> None:
        d = self.datas[i]
        nbody, nq, nv, _ = self._sizes[i]
        a = self._np
        a["xpos"][i, :nbody] = d.xpos
        a["xmat"][i, :nbody] = d.xmat
        a["cvel"][i, :nbody] = d.cvel
        a["subtree_com"][i, :nbody] = d.subtree_com
        a["qpos"][i, :nq] = d.qpos
        a["qvel"][i, :nv] = d.qvel

    # ------------------------------------------------------------------ stepping
    def set_control(self, action: np.ndarray) -> None:
        """Scatters per-hinge controls ``[B, N * 3]`` into each element's actuator order."""
        self._ctrl[np.arange(self.batch_size)[:, None], self._actuator_index] = action

    def _run(self, ids, copy_out: bool) -> None:
        models, datas, ctrl, sizes, nstep = self.models, self.datas, self._ctrl, self._sizes, self.frame_skip
        for i in ids:
            m, d = models[i], datas[i]
            d.ctrl[:] = ctrl[i, : sizes[i, 3]]
            mujoco.mj_step(m, d, nstep=nstep)
            if copy_out:
                mujoco.mj_kinematics(m, d)
                mujoco.mj_comPos(m, d)
                mujoco.mj_comVel(m, d)
                self._copy_out(i)

    def step(self, active: np.ndarray, copy_out: bool = True) -> None:
        """Runs ``frame_skip`` substeps for every element where ``active`` is true.

        Args:
            active: ``[B]`` bool.
            copy_out: refresh kinematics and the buffers after stepping (the env does;
                the raw-physics benchmark does not).
        """
        ids = np.flatnonzero(active).tolist()
        if not ids:
            return
        threads = min(self.num_threads, len(ids))
        if threads == 1:
            self._run(ids, copy_out)
            return
        if self._executor is None:
            self._executor = ThreadPoolExecutor(self.num_threads, thread_name_prefix="equievo-physics")
        shared = iter(ids)  # workers pull the next element from one iterator: load balance
        futures = [self._executor.submit(self._run, shared, copy_out) for _ in range(threads)]
        for future in futures:
            future.result()

    def body_state(self) -> BodyState:
        """Gathers the per-node world-frame state of every element (batched tensor ops).

        Linear velocities are moved from the tree's subtree centre of mass (where
        ``cvel`` is expressed) to each body origin: ``v = v_com + w x (x - com)``, as
        ``mj_objectVelocity`` with ``flg_local=0`` does. Padding rows hold the world
        body's values (zeros); mask them with the morphology.

        Returns:
            A float32 ``BodyState``; hinge entries are not masked here.
        """
        raw, b = self.raw, self.batch_size
        rows = torch.arange(b).unsqueeze(1)
        body = self.body_index
        position = raw.xpos[rows, body]
        rotation = raw.xmat[rows, body].view(b, self.max_nodes, 3, 3)
        cvel = raw.cvel[rows, body]
        com = raw.subtree_com[torch.arange(b), self.root_index].unsqueeze(1)
        angular = cvel[..., :3]
        linear = cvel[..., 3:] + torch.cross(angular, position - com, dim=-1)
        joint_position = raw.qpos.gather(1, self.qpos_index).view(b, self.max_nodes, 3)
        joint_velocity = raw.qvel.gather(1, self.dof_index).view(b, self.max_nodes, 3)
        return BodyState(
            position.float(),
            rotation.float(),
            linear.float(),
            angular.float(),
            joint_position.float(),
            joint_velocity.float(),
        )

    def finite(self) -> torch.Tensor:
        """``[B]`` bool: the element's ``qpos`` and ``qvel`` are finite and below ``1e8`` (sane)."""
        raw = self.raw
        return (raw.qpos.abs() < 1e8).all(dim=1) & (raw.qvel.abs() < 1e8).all(dim=1)

    def close(self) -> None:
        """Stops the thread pool."""
        if self._executor is not None:
            self._executor.shutdown(wait=True)
            self._executor = None


__all__ = ["BatchedPhysics", "RawState"]
