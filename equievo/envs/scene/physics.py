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

Per element the worker does only contiguous slice copies, between numpy views made
once when the element adopts its ``MjData`` (the data's arrays never move); all
gathers by node (body ids, hinge addresses) are one batched tensor op over index
tables (``qpos_index``, ``dof_index`` and a flat body index) kept per element and
refreshed when an element adopts a new model.

``MjData`` reuse: making an ``MjData`` costs about 0.6-0.9 ms here (measured the same
with the default 14 MB arena and with 64 KB, so a smaller arena would not help),
``mj_resetData`` about 0.005 ms. When an element leaves a model,
its ``MjData`` is kept as a spare of that model (at most ``spare_datas`` spares in
all, least recently released dropped first); an element that adopts a model with a
spare takes it and resets it with ``mj_resetData``, which restores everything a new
``MjData`` holds (state, warmstart, controls, mocap poses, contact and constraint
counts; the arena is scratch that every step rewrites before reading), so a run with
reuse is bit-identical to one with fresh datas.
"""

from __future__ import annotations

import logging
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import mujoco
import numpy as np
import torch

from equievo.envs.morphology.observation import BodyState
from equievo.envs.scene.builder import AgentIndex

logger = logging.getLogger(__name__)

# Column layout of the per-body buffer: position, frame (row-major), com velocity.
_XPOS, _XMAT, _CVEL, _COM = slice(0, 3), slice(3, 12), slice(12, 18), slice(18, 21)
_BODY_WIDTH = 21


@dataclass
class RawState:
    """Views (torch, sharing memory with the numpy buffers) of the padded raw arrays.

    Attributes:
        xpos: ``[B, nbody_max, 3]`` float64 body positions, world frame.
        xmat: ``[B, nbody_max, 9]`` float64 body frames (row-major rotation matrices).
        cvel: ``[B, nbody_max, 6]`` float64 com-based velocities ``[angular, linear]``,
            world orientation, about ``subtree_com`` of each body's tree root.
        subtree_com: ``[B, nbody_max, 3]`` float64 subtree centre of mass of every body
            (a scene with several agents reads each agent's root row).
        root_com: ``[B, 3]`` float64 subtree centre of mass of the element's (first)
            agent's root body.
        qpos: ``[B, nq_max]`` float64.
        qvel: ``[B, nv_max]`` float64.
    """

    xpos: torch.Tensor
    xmat: torch.Tensor
    cvel: torch.Tensor
    subtree_com: torch.Tensor
    root_com: torch.Tensor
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
        spare_datas: most released ``MjData`` kept for reuse (module docstring);
            ``None``: ``batch_size``; 0 makes a fresh ``MjData`` at every model change.
    """

    def __init__(
        self,
        batch_size: int,
        max_nodes: int,
        frame_skip: int,
        num_threads: int | None = None,
        spare_datas: int | None = None,
    ):
        if batch_size < 1:
            raise ValueError(f"BatchedPhysics argument 'batch_size': expected >= 1, got {batch_size}")
        if frame_skip < 1:
            raise ValueError(f"BatchedPhysics argument 'frame_skip': expected >= 1, got {frame_skip}")
        num_threads = (os.cpu_count() or 1) if num_threads is None else num_threads
        if num_threads < 1:
            raise ValueError(f"BatchedPhysics argument 'num_threads': expected >= 1, got {num_threads}")
        spare_datas = batch_size if spare_datas is None else spare_datas
        if spare_datas < 0:
            raise ValueError(f"BatchedPhysics argument 'spare_datas': expected >= 0, got {spare_datas}")
        self.batch_size = batch_size
        self.max_nodes = max_nodes
        self.frame_skip = frame_skip
        self.num_threads = min(num_threads, batch_size)
        self.spare_datas = spare_datas
        self.models: list[mujoco.MjModel | None] = [None] * batch_size
        self.datas: list[mujoco.MjData | None] = [None] * batch_size
        self.indices: list[AgentIndex | None] = [None] * batch_size
        self._sizes = np.zeros((batch_size, 4), dtype=np.int64)  # nbody, nq, nv, nu
        self._executor: ThreadPoolExecutor | None = None
        # Spare datas by model: id(model) -> (model, [MjData]); insertion order is
        # release order (oldest first). Holding the model keeps its id unique.
        self._spare: dict[int, tuple[mujoco.MjModel, list[mujoco.MjData]]] = {}
        self._spare_count = 0
        # Per element: (source, destination) array pairs copied after a step, and the
        # (control row, data.ctrl) pair copied before it.
        self._links: list[tuple[tuple[np.ndarray, np.ndarray], ...]] = [()] * batch_size
        self._ctrl_links: list[tuple[np.ndarray, np.ndarray] | None] = [None] * batch_size
        n3 = max_nodes * 3
        # Padded index tables; padding points at row 0 of the raw arrays (the world
        # body / qpos[0]) and is masked by the morphology masks downstream.
        self._body_id = np.zeros((batch_size, max_nodes), dtype=np.int64)
        self.qpos_index = torch.zeros(batch_size, n3, dtype=torch.int64)
        self.dof_index = torch.zeros(batch_size, n3, dtype=torch.int64)
        self._actuator_index = np.zeros((batch_size, n3), dtype=np.int64)
        self._rows = np.arange(batch_size)[:, None]
        self._allocate(nbody=max_nodes + 2, nq=n3 + 7, nv=n3 + 6, nu=n3)

    # ------------------------------------------------------------------ buffers
    def _allocate(self, nbody: int, nq: int, nv: int, nu: int) -> None:
        b = self.batch_size
        old = getattr(self, "_np", None)
        self._np = {
            "body": np.zeros((b, nbody, _BODY_WIDTH)),
            "root_com": np.zeros((b, 3)),
            "qpos": np.zeros((b, nq)),
            "qvel": np.zeros((b, nv)),
        }
        if old is not None:
            for name, array in old.items():
                new = self._np[name]
                new[:, : array.shape[1]] = array
        self._ctrl = np.zeros((b, nu + 1))  # last column: sink for padded actions
        self._actuator_index[self._actuator_index >= nu] = nu
        body = torch.from_numpy(self._np["body"])
        self._body_flat = body.view(b * nbody, _BODY_WIDTH)
        self._flat_body_index = torch.from_numpy((self._body_id + np.arange(b)[:, None] * nbody).reshape(-1))
        self.raw = RawState(
            xpos=body[..., _XPOS],
            xmat=body[..., _XMAT],
            cvel=body[..., _CVEL],
            subtree_com=body[..., _COM],
            root_com=torch.from_numpy(self._np["root_com"]),
            qpos=torch.from_numpy(self._np["qpos"]),
            qvel=torch.from_numpy(self._np["qvel"]),
        )
        for i in range(b):
            if self.datas[i] is not None:
                self._link(i)

    def _ensure_capacity(self, model: mujoco.MjModel) -> None:
        cap = (self._np["body"].shape[1], self._np["qpos"].shape[1], self._np["qvel"].shape[1], self._ctrl.shape[1] - 1)
        need = (model.nbody, model.nq, model.nv, model.nu)
        if any(n > c for n, c in zip(need, cap, strict=True)):
            old_sink = cap[3]
            self._allocate(*(max(n, c) for n, c in zip(need, cap, strict=True)))
            self._actuator_index[self._actuator_index == old_sink] = self._ctrl.shape[1] - 1

    def _link(self, i: int) -> None:
        """Makes the copy views of element ``i`` (after a new data or new buffers)."""
        d = self.datas[i]
        nbody, nq, nv, nu = (int(v) for v in self._sizes[i])
        a = self._np
        body = a["body"][i, :nbody]
        root = int(self.indices[i].root_body_id)
        self._links[i] = (
            (d.xpos, body[:, _XPOS]),
            (d.xmat, body[:, _XMAT]),
            (d.cvel, body[:, _CVEL]),
            (d.subtree_com, body[:, _COM]),
            (d.subtree_com[root], a["root_com"][i]),
            (d.qpos, a["qpos"][i, :nq]),
            (d.qvel, a["qvel"][i, :nv]),
        )
        self._ctrl_links[i] = (self._ctrl[i, :nu], d.ctrl)

    # ------------------------------------------------------------------ data reuse
    def _take_data(self, model: mujoco.MjModel) -> mujoco.MjData:
        """A spare ``MjData`` of ``model`` reset with ``mj_resetData``, or a new one."""
        entry = self._spare.get(id(model))
        if entry is None or entry[0] is not model:
            return mujoco.MjData(model)
        data = entry[1].pop()
        self._spare_count -= 1
        if not entry[1]:
            del self._spare[id(model)]
        mujoco.mj_resetData(model, data)
        return data

    def _give_data(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        """Keeps ``data`` as a spare of ``model``, dropping the oldest spares past the limit."""
        if self.spare_datas == 0:
            return
        entry = self._spare.pop(id(model), None)
        if entry is None or entry[0] is not model:
            entry = (model, [])
        entry[1].append(data)
        self._spare[id(model)] = entry  # re-inserted last: most recently released
        self._spare_count += 1
        while self._spare_count > self.spare_datas:
            oldest = next(iter(self._spare))
            spares = self._spare[oldest][1]
            spares.pop(0)
            self._spare_count -= 1
            if not spares:
                del self._spare[oldest]

    def forget(self, model: mujoco.MjModel) -> None:
        """Drops the spare datas of ``model`` (e.g. when a model cache evicts it)."""
        entry = self._spare.get(id(model))
        if entry is not None and entry[0] is model:
            self._spare_count -= len(entry[1])
            del self._spare[id(model)]

    @property
    def num_spare_datas(self) -> int:
        """How many released ``MjData`` are kept for reuse now."""
        return self._spare_count

    # ------------------------------------------------------------------ elements
    def set_element(self, i: int, model: mujoco.MjModel, index: AgentIndex) -> mujoco.MjData:
        """Makes element ``i`` run ``model``; returns its (reused or new, always reset) ``MjData``.

        When the model is unchanged the element's data is reset with
        ``mj_resetData``; otherwise it is kept as a spare of the old model and the
        element takes a spare of the new model (reset) or a new ``MjData``. The caller
        sets the state, then calls ``forward``.
        """
        if self.models[i] is model and self.datas[i] is not None:
            data = self.datas[i]
            mujoco.mj_resetData(model, data)
            return data
        _disable_autoreset(model)
        self._ensure_capacity(model)
        data = self._take_data(model)  # before giving: the limit must not drop the spare taken
        if self.datas[i] is not None:
            self._give_data(self.models[i], self.datas[i])
        self.models[i], self.datas[i], self.indices[i] = model, data, index
        self._sizes[i] = (model.nbody, model.nq, model.nv, model.nu)
        for array in self._np.values():
            array[i] = 0.0
        sink = self._ctrl.shape[1] - 1
        body = index.body_id.copy()
        body[body < 0] = 0
        self._body_id[i] = body
        self._flat_body_index[i * self.max_nodes : (i + 1) * self.max_nodes] = torch.from_numpy(
            body + i * self._np["body"].shape[1]
        )
        for table, source in ((self.qpos_index, index.qpos_adr), (self.dof_index, index.dof_adr)):
            flat = source.reshape(-1).copy()
            flat[flat < 0] = 0
            table[i] = torch.from_numpy(flat)
        act = index.actuator_id.reshape(-1).copy()
        act[act < 0] = sink
        self._actuator_index[i] = act
        self._link(i)
        return data

    def forward(self, ids: np.ndarray | list[int]) -> None:
        """Runs ``mj_forward`` for elements ``ids`` and copies their state into the buffers."""
        for i in ids:
            mujoco.mj_forward(self.models[i], self.datas[i])
            self._copy_out(i)

    def _copy_out(self, i: int) -> None:
        for source, destination in self._links[i]:
            np.copyto(destination, source)

    # ------------------------------------------------------------------ stepping
    def set_control(self, action: np.ndarray) -> None:
        """Scatters per-hinge controls ``[B, N * 3]`` into each element's actuator order."""
        self._ctrl[self._rows, self._actuator_index] = action

    def _run(self, ids, copy_out: bool) -> None:
        models, datas, ctrl_links, links, nstep = (
            self.models,
            self.datas,
            self._ctrl_links,
            self._links,
            self.frame_skip,
        )
        copyto, step = np.copyto, mujoco.mj_step
        kinematics, com_pos, com_vel = mujoco.mj_kinematics, mujoco.mj_comPos, mujoco.mj_comVel
        for i in ids:
            m, d = models[i], datas[i]
            source, destination = ctrl_links[i]
            copyto(destination, source)
            step(m, d, nstep=nstep)
            if copy_out:
                kinematics(m, d)
                com_pos(m, d)
                com_vel(m, d)
                for source, destination in links[i]:
                    copyto(destination, source)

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
        raw, b, n = self.raw, self.batch_size, self.max_nodes
        body = self._body_flat.index_select(0, self._flat_body_index).view(b, n, _BODY_WIDTH)
        position = body[..., _XPOS]
        angular = body[..., 12:15]
        linear = body[..., 15:18] + torch.cross(angular, position - raw.root_com.unsqueeze(1), dim=-1)
        joint_position = raw.qpos.gather(1, self.qpos_index).view(b, n, 3)
        joint_velocity = raw.qvel.gather(1, self.dof_index).view(b, n, 3)
        return BodyState(
            position.float(),
            body[..., _XMAT].float().view(b, n, 3, 3),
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
        """Stops the thread pool and drops the spare datas."""
        if self._executor is not None:
            self._executor.shutdown(wait=True)
            self._executor = None
        self._spare.clear()
        self._spare_count = 0


__all__ = ["BatchedPhysics", "RawState"]
