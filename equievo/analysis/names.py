"""Display names, declared once: tasks, method switches, metrics, axes (the methods' and the
frames' are ``equievo.methods``': ``METHOD_LABELS``, ``FRAME_SUFFIXES``)."""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType
from typing import Any

from equievo.methods import FRAME_SUFFIXES, METHOD_LABELS

#: ``task.name`` -> its name in figures and tables.
TASK_NAMES: Mapping[str, str] = MappingProxyType(
    {
        "ant_navigation": "Ant Navigation",
        "humanoid_navigation": "Humanoid Navigation",
        "ants_sumo": "Ants Sumo",
    }
)

#: Method switches (``method.<name>`` true) -> the suffix of the method's display name.
SWITCH_SUFFIXES: Mapping[str, str] = MappingProxyType(
    {
        "equi_actor_only": " (equivariant actor only)",
        "equi_critic_only": " (equivariant critic only)",
        "jsmlp": "+JSMLP",
    }
)

#: Logged metric -> axis label.
METRIC_LABELS: Mapping[str, str] = MappingProxyType(
    {
        "train/episode_return": "training episode return",
        "train/episode_length": "training episode length (control steps)",
        "train/goals_reached": "goals reached per training episode",
        "train/reward_distance": "distance reward per training episode",
        "train/reward_forward": "forward reward per training episode",
        "train/reward_per_step": "reward per step",
        "train/side0_return": "side-0 training episode return",
        "train/side1_return": "side-1 training episode return",
        "train/side0_win_rate": "side-0 win rate (training matches)",
        "design/node_count": "nodes of the designed bodies",
        "design/gear": "mean gear of the designed bodies",
        "design/limb_length": "mean limb length of the designed bodies (m)",
        "eval/return_mean": "deterministic evaluation return",
    }
)

#: Curve axis -> its label.
AXIS_LABELS: Mapping[str, str] = MappingProxyType(
    {
        "frames": "frames collected",
        "wall": "training wall-clock time (collect + update), minutes",
        "iteration": "iteration",
    }
)


def task_label(task: str) -> str:
    """The display name of ``task.name`` (the name itself when undeclared)."""
    return TASK_NAMES.get(task, task)


def method_label(flat: Mapping[str, Any]) -> str:
    """The method's display name from a flattened config: ``EquiEvo``, ``Evo+DN``,
    ``EquiEvo (equivariant actor only)``, ``Evo+JSMLP``...

    The learned frame is the method's own (EquiEvo, Equi) and ``none`` the default of Evo
    and plain; only the hand-crafted frames of Fig. 7 get a suffix.
    """
    name = str(flat.get("method.name", "?"))
    label = METHOD_LABELS.get(name, name) + FRAME_SUFFIXES.get(str(flat.get("method.frame")), "")
    for switch, suffix in SWITCH_SUFFIXES.items():
        if flat.get(f"method.{switch}"):
            label += suffix
    return label


def metric_label(metric: str) -> str:
    """The axis label of a logged metric (``train/x_y`` -> ``train: x y`` when undeclared)."""
    return METRIC_LABELS.get(metric, metric.replace("/", ": ").replace("_", " "))
