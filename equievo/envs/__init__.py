"""Morphology model, MuJoCo scenes and the batched 3DS-MB task environments.

Importing this package is cheap: each public name's module loads on first access, so
``from equievo.envs import Morphology`` does not build the whole task stack (the
``MUJOCO_GL`` default is set by ``equievo`` itself, see its docstring).
"""

from __future__ import annotations

import importlib
from types import MappingProxyType

# public name -> module (under equievo.envs) that defines it
_EXPORTS = MappingProxyType(
    {
        "AgentIndex": "builder",
        "AntNavigation": "ant_navigation",
        "AntsSumo": "sumo",
        "AttributeStage": "design_stages",
        "BatchedPhysics": "physics",
        "BodyState": "observation",
        "Hinge": "morphology",
        "HumanoidNavigation": "humanoid_navigation",
        "Morphology": "morphology",
        "MorphologyError": "morphology",
        "MorphologyTaskEnv": "base",
        "NUM_SCALARS": "observation",
        "NUM_VECTORS": "observation",
        "Node": "morphology",
        "Outcome": "sumo_outcome",
        "PRESETS": "presets",
        "SCALAR_LAYOUT": "observation",
        "SceneIndex": "builder",
        "SceneOptions": "builder",
        "SceneRenderer": "render",
        "StructureStage": "design_stages",
        "SumoAttributeStage": "sumo_stage",
        "VECTOR_LAYOUT": "observation",
        "build_scene": "builder",
        "compile_scene": "builder",
        "graph_observation": "observation",
        "preset": "presets",
        "rest_pose_state": "observation",
        "stack_morphologies": "morphology",
        "to_mjcf": "builder",
    }
)

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'equievo.envs' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"equievo.envs.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
