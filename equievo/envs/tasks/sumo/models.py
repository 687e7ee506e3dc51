"""The compiled models of Ants Sumo: one template per morphology pair, a private copy per scene.

``SumoModels`` is a mixin of ``AntsSumo`` (``equievo.envs.tasks.sumo.env``). A pair of bodies is
compiled once into a two-agent scene (``compile_scene``, the friction cone set, agent 1
recoloured) and kept as a template keyed by the pair's bytes (``content_key``); the
oldest evolved template is evicted beyond ``MODEL_CACHE_SIZE`` while the initial pairs
stay. The arena radius is written into the model (``sumo_scene.set_arena_radius``), so
every scene steps its own shallow copy of its template (``_adopt``).
"""

from __future__ import annotations

import copy
from collections.abc import Mapping, Sequence
from types import MappingProxyType

import mujoco
from tensordict import TensorDictBase

from equievo.envs.scene.builder import AgentIndex, SceneIndex, compile_scene
from equievo.envs.scene.model_cache import content_key
from equievo.envs.morphology.tree import Morphology
from equievo.envs.tasks.sumo.arena import NUM_AGENTS, pair_index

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


class SumoModels:
    """Pair templates and each scene's model copy of an ``AntsSumo`` (mixin; see the module docstring)."""

    def _template(self, key: bytes, pair: Sequence[Morphology]) -> Template:
        """The template of morphology pair ``pair`` (``key``: its ``content_key``), compiled on a miss."""
        hit = self._templates.get(key)
        if hit is not None:
            return hit
        model, scene = compile_scene(list(pair), self.scene_options, max_nodes=self.max_nodes)
        model.opt.cone = CONES[self.friction_cone]
        model.geom_rgba[scene[1].geom_ids] = AGENT1_RGBA
        entry = (model, scene, pair_index(scene))
        if len(self._templates) >= MODEL_CACHE_SIZE:  # evict the oldest evolved pair; initial pairs stay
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

    def _adopt_design(self, i: int, row: TensorDictBase) -> None:
        """Compiles (or finds) the designed pair ``row`` (``[2]`` morphology rows) of scene ``i`` and adopts it."""
        pair = [Morphology.from_tensordict(row[a]) for a in range(NUM_AGENTS)]
        self._adopt(i, content_key(row), pair)


__all__ = ["AGENT1_RGBA", "CONES", "MODEL_CACHE_SIZE", "SumoModels", "Template"]
