"""Per-design caches of a task env: compiled models keyed by morphology, and morphology statics.

A design episode ends in a compile of the evolved body; bodies repeat (every reset
restores the initial ones, and a population converges), so ``ModelCache`` keeps the
compiled single-agent scenes keyed by the morphology's bytes (``content_key``) and
evicts the oldest beyond its capacity. ``StaticsCache`` keeps the morphology-only
parts of the observation (``observation.MorphologyStatics``) and recomputes them only
when the morphology's values change.
"""

from __future__ import annotations

from collections.abc import Callable

import mujoco
import torch
from tensordict import TensorDictBase

from equievo.envs.morphology.observation import MorphologyStatics, morphology_statics
from equievo.envs.morphology.tree import MORPHOLOGY_LEAVES
from equievo.envs.scene.builder import AgentIndex

CompiledAgent = tuple[mujoco.MjModel, AgentIndex, int]
"""A compiled one-agent scene: the model, its agent's index and the goal marker's mocap id."""


def content_key(row: TensorDictBase) -> bytes:
    """The bytes of one morphology row's leaves (``MORPHOLOGY_LEAVES``): equal bodies, equal keys."""
    return b"".join(row[name].numpy().tobytes() for name in MORPHOLOGY_LEAVES)


class ModelCache:
    """Compiled scenes keyed by ``content_key``, the oldest evicted beyond ``capacity``.

    Args:
        capacity: the most models kept.
        on_evict: called with each evicted model (the physics drops its spare datas).
    """

    def __init__(self, capacity: int, on_evict: Callable[[mujoco.MjModel], None] | None = None):
        self.capacity = capacity
        self._on_evict = on_evict
        self._entries: dict[bytes, CompiledAgent] = {}

    def get(self, key: bytes, compile_fn: Callable[[], CompiledAgent]) -> CompiledAgent:
        """The entry of ``key``, compiled with ``compile_fn()`` on a miss."""
        hit = self._entries.get(key)
        if hit is not None:
            return hit
        entry = compile_fn()
        if len(self._entries) >= self.capacity:
            evicted = self._entries.pop(next(iter(self._entries)))[0]
            if self._on_evict is not None:
                self._on_evict(evicted)  # its spare MjData can never be taken again
        self._entries[key] = entry
        return entry

    def __len__(self) -> int:
        return len(self._entries)

    def __contains__(self, key: bytes) -> bool:
        return key in self._entries


class StaticsCache:
    """The observation's morphology-only parts, recomputed only when the morphology changes.

    The morphology is handed out in the observation, so a caller may replace one of its
    leaves or edit one in place (TorchRL's partial reset writes into it): when a leaf's
    identity or in-place version differs from the cached one, the values are compared
    with a snapshot and the statics recomputed only if they differ.
    """

    def __init__(self):
        # (leaves, their versions, a snapshot of their values, statics)
        self._cached: tuple[list, list, list, MorphologyStatics] | None = None

    def get(self, morphology: TensorDictBase) -> MorphologyStatics:
        """The statics of ``morphology`` (``[B]`` TensorDict of the morphology leaves)."""
        leaves = list(morphology.values())
        versions = [leaf._version for leaf in leaves]
        cached = self._cached
        if cached is not None and cached[1] == versions and all(a is b for a, b in zip(cached[0], leaves, strict=True)):
            return cached[3]
        if (
            cached is not None
            and len(cached[2]) == len(leaves)
            and all(
                a.shape == b.shape and a.dtype == b.dtype and torch.equal(a, b)
                for a, b in zip(cached[2], leaves, strict=True)
            )
        ):
            self._cached = (leaves, versions, cached[2], cached[3])
            return cached[3]
        snapshot = [leaf.clone() for leaf in leaves]
        self._cached = (leaves, versions, snapshot, morphology_statics(morphology))
        return self._cached[3]


__all__ = ["CompiledAgent", "ModelCache", "StaticsCache", "content_key"]
