"""Morphology model, MuJoCo scenes and the batched 3DS-MB task environments.

``render`` is imported first: it sets the default ``MUJOCO_GL=egl`` before anything
imports ``mujoco`` (MuJoCo reads the variable at import).
"""

from equievo.envs import render as _render  # noqa: F401  (first: MUJOCO_GL default)
from equievo.envs.ant_navigation import AntNavigation
from equievo.envs.base import MorphologyTaskEnv
from equievo.envs.builder import AgentIndex, SceneIndex, SceneOptions, build_scene, compile_scene, to_mjcf
from equievo.envs.humanoid_navigation import HumanoidNavigation
from equievo.envs.morphology import Hinge, Morphology, MorphologyError, Node, stack_morphologies
from equievo.envs.observation import (
    NUM_SCALARS,
    NUM_VECTORS,
    SCALAR_LAYOUT,
    VECTOR_LAYOUT,
    BodyState,
    graph_observation,
    rest_pose_state,
)
from equievo.envs.physics import BatchedPhysics
from equievo.envs.presets import PRESETS, preset
from equievo.envs.render import SceneRenderer
from equievo.envs.stage import EndReason, Stage, stage_from_counters
from equievo.envs.stages import AttributeStage, StructureStage
from equievo.envs.sumo import AntsSumo
from equievo.envs.sumo_outcome import Outcome
from equievo.envs.sumo_stage import SumoAttributeStage

__all__ = [
    "AgentIndex",
    "AntNavigation",
    "AntsSumo",
    "AttributeStage",
    "BatchedPhysics",
    "BodyState",
    "EndReason",
    "Hinge",
    "HumanoidNavigation",
    "Morphology",
    "MorphologyError",
    "MorphologyTaskEnv",
    "NUM_SCALARS",
    "NUM_VECTORS",
    "Node",
    "Outcome",
    "PRESETS",
    "SCALAR_LAYOUT",
    "SceneIndex",
    "SceneOptions",
    "SceneRenderer",
    "Stage",
    "StructureStage",
    "SumoAttributeStage",
    "VECTOR_LAYOUT",
    "build_scene",
    "compile_scene",
    "graph_observation",
    "preset",
    "rest_pose_state",
    "stack_morphologies",
    "stage_from_counters",
    "to_mjcf",
]
