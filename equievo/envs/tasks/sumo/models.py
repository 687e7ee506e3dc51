"""The compiled models of Ants Sumo: one template per morphology pair, a private copy per scene.

``PairTemplates`` compiles a pair of bodies once into a two-agent scene
(``compile_scene``, the friction cone set, agent 1 recoloured) and keeps it as a template
keyed by the pair's bytes (``content_key``); the oldest evolved template is evicted
beyond ``MODEL_CACHE_SIZE`` while the pinned (initial) pairs stay. The arena radius is
written into the model (``equievo.envs.tasks.sumo.arena.set_arena_radius``), so every
scene of ``AntsSumo`` steps its own shallow copy of its template (``AntsSumo._adopt``).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from types import MappingProxyType

import mujoco

from equievo.envs.morphology.tree import Morphology
from equievo.envs.scene.builder import AgentIndex, SceneIndex, SceneOptions, compile_scene
from equievo.envs.tasks.sumo.arena import pair_index

MODEL_CACHE_SIZE = 64
"""The most pair templates kept (initial pairs are never evicted)."""
AGENT1_RGBA = (0.35, 0.55, 0.85, 1.0)
"""Colour of agent 1's geoms, to tell the two agents apart in pictures."""
CONES: Mapping[str, mujoco.mjtCone] = MappingProxyType(
    {"pyramidal": mujoco.mjtCone.mjCONE_PYRAMIDAL, "elliptic": mujoco.mjtCone.mjCONE_ELLIPTIC}
)
"""MuJoCo's friction cones by the name ``AntsSumo``'s ``friction_cone`` takes."""

Template = tuple[mujoco.MjModel, SceneIndex, AgentIndex]
"""A compiled pair: the model, its two-agent index and the merged index ``pair_index`` gives."""


class PairTemplates:
    """The compiled two-agent scenes of morphology pairs, keyed by ``content_key`` (see the module docstring).

    Args:
        scene_options: the scene settings every pair is compiled with.
        max_nodes: padded node count ``N`` per agent.
        friction_cone: a key of ``CONES``.
        pinned: keys of the pairs never evicted (the env's initial pairs).
    """

    def __init__(self, scene_options: SceneOptions, max_nodes: int, friction_cone: str, pinned: Iterable[bytes]):
        self.scene_options = scene_options
        self.max_nodes = max_nodes
        self.friction_cone = friction_cone
        self._pinned = frozenset(pinned)
        self._templates: dict[bytes, Template] = {}

    def __len__(self) -> int:
        return len(self._templates)

    def __contains__(self, key: bytes) -> bool:
        return key in self._templates

    def get(self, key: bytes, pair: Sequence[Morphology]) -> Template:
        """The template of morphology pair ``pair`` (``key``: its ``content_key``), compiled on a miss."""
        hit = self._templates.get(key)
        if hit is not None:
            return hit
        model, scene = compile_scene(list(pair), self.scene_options, max_nodes=self.max_nodes)
        model.opt.cone = CONES[self.friction_cone]
        model.geom_rgba[scene[1].geom_ids] = AGENT1_RGBA
        entry = (model, scene, pair_index(scene))
        if len(self._templates) >= MODEL_CACHE_SIZE:  # evict the oldest evolved pair; initial pairs stay
            stale = next((k for k in self._templates if k not in self._pinned), None)
            if stale is not None:
                self._templates.pop(stale)
        self._templates[key] = entry
        return entry


__all__ = ["AGENT1_RGBA", "CONES", "MODEL_CACHE_SIZE", "PairTemplates", "Template"]
