"""Morphology model, MuJoCo scenes and the batched 3DS-MB task environments.

Importing this package is cheap: each public name's module loads on first access, so
``from equievo.envs import Morphology`` does not build the whole task stack (the
``MUJOCO_GL`` default is set by ``equievo`` itself, see its docstring).
"""

from __future__ import annotations

import importlib
from types import MappingProxyType

# public name -> module that defines it (under equievo.envs unless it starts with "equievo.")
_EXPORTS = MappingProxyType(
    {
        "AgentIndex": "scene.builder",
        "AntNavigation": "tasks.navigation.ant",
        "AntsSumo": "tasks.sumo.env",
        "AttributeStage": "stages.attribute",
        "BatchedPhysics": "scene.physics",
        "BodyState": "morphology.observation",
        "Hinge": "morphology.tree",
        "HumanoidNavigation": "tasks.navigation.humanoid",
        "Morphology": "morphology.tree",
        "MorphologyError": "morphology.tree",
        "MorphologyTaskEnv": "tasks.task_env",
        "NUM_SCALARS": "equievo.channels",
        "NUM_VECTORS": "equievo.channels",
        "Node": "morphology.tree",
        "Outcome": "tasks.sumo.outcome",
        "PRESETS": "morphology.presets",
        "SCALAR_LAYOUT": "equievo.channels",
        "SceneIndex": "scene.builder",
        "SceneOptions": "scene.builder",
        "SceneRenderer": "scene.render",
        "StructureStage": "stages.structure",
        "SumoAttributeStage": "stages.sumo_attribute",
        "VECTOR_LAYOUT": "equievo.channels",
        "build_scene": "scene.builder",
        "compile_scene": "scene.builder",
        "environment_class": "registry",
        "environment_names": "registry",
        "get_environment": "registry",
        "graph_observation": "morphology.observation",
        "preset": "morphology.presets",
        "register_environment": "registry",
        "rest_pose_state": "morphology.observation",
        "stack_morphologies": "morphology.tree",
        "to_mjcf": "scene.builder",
    }
)

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'equievo.envs' has no attribute {name!r}")
    value = getattr(
        importlib.import_module(module if module.startswith("equievo.") else f"equievo.envs.{module}"), name
    )
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
