"""The config groups: tasks, methods, presets and opponents, registered in Hydra's ConfigStore.

The training scripts compose their config from a primary config (``train`` for
``examples/train.py``, ``train_sumo`` for ``examples/train_sumo.py``) whose defaults list
is, in order (each layer overrides the one before, command-line ``key=value`` last)::

    equievo_schema            # equievo.configs.schema.Config: every field's default
    task: ant_navigation      # TASKS: the task's defaults (package task)
    preset: quick             # PRESETS: sizes and budgets (package _global_)
    method: equievo           # METHODS: name, evolve, frame (package method)
    opponent_method: null     # Ants Sumo: side 1's method (package selfplay)
    variant: null             # an experiment variant (package _global_, variant_node)

``task=``, ``preset=``, ``method=`` and ``opponent_method=`` pick options of these
groups; ``variant=<name>`` applies one of the experiment variants
(:data:`equievo.configs.experiments.VARIANTS`: a method and its switches, and the run name
``<task>_<variant>_seed<seed>``), so a sweep over ``variant=`` is an experiment's grid; Hydra
lists the valid options of an unknown one. The primary configs also set
Hydra itself: no change of working directory, no ``outputs/`` or ``.hydra`` directory
(``hydra.run.dir=.``, ``hydra.output_subdir=null``), logs to stdout only; runs write
where ``logging.output_dir`` says, and so does a sweep's ``multirun.yaml``; ``--help``
lists every field with its help (:mod:`equievo.configs.help`).
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Mapping, Sequence
from types import MappingProxyType
from typing import Any

from hydra.core.config_store import ConfigStore
from hydra.core.override_parser.overrides_parser import OverridesParser
from omegaconf import MISSING, DictConfig, OmegaConf

from equievo.configs.experiments import VARIANTS
from equievo.configs.fields import ConfigError
from equievo.configs.help import hydra_help_template
from equievo.configs.schema import PRESET_NAMES, Config
from equievo.configs.task import (
    TASK_CONFIGS,
    TASK_NAMES,
    AntsSumoConfig,
    HumanoidNavigationConfig,
    NavigationConfig,
    TaskConfig,
)
from equievo.methods import METHOD_NAMES, METHODS

#: The name of the schema node (the dataclass :class:`Config`) in the ConfigStore.
SCHEMA = "equievo_schema"
#: Primary config name -> its default task.
PRIMARY_CONFIGS: Mapping[str, str] = MappingProxyType({"train": "ant_navigation", "train_sumo": "ants_sumo"})
#: Hydra's own settings in every primary config: stay in the working directory and write
#: nothing of Hydra's for a run (no outputs/<date>/, no .hydra/, no <job>.log); a
#: ``--multirun`` sweep leaves only Hydra's record of it, ``multirun.yaml``, in
#: ``logging.output_dir`` beside its runs.
HYDRA_SETTINGS: Mapping[str, Any] = MappingProxyType(
    {
        "run": {"dir": "."},
        "sweep": {"dir": "${logging.output_dir}", "subdir": "."},
        "output_subdir": None,
        "job": {"chdir": False},
    }
)


def schema_node(task: str | None = None) -> DictConfig:
    """The structured schema :class:`Config` as an OmegaConf node, its ``task`` section typed
    as task ``task``'s class (:data:`~equievo.configs.task.TASK_CONFIGS`, at the class's
    defaults) or, for ``None``, left missing for the ``task`` group to fill (the group's
    node then sets the section's class).

    Raises:
        ConfigError: naming ``task.name`` for an unknown task.
    """
    node = OmegaConf.structured(Config)
    if task is None:
        node.task = MISSING
    elif task in TASK_CONFIGS:
        node.task = OmegaConf.structured(TASK_CONFIGS[task])
    else:
        raise ConfigError(f"task.name: expected one of {list(TASK_CONFIGS)}, got {task!r}.")
    return node


def _ant_navigation() -> NavigationConfig:
    return NavigationConfig(name="ant_navigation")


def _humanoid_navigation() -> HumanoidNavigationConfig:
    # Paper §4.1 and App. E.1, issues #10 and #18, as the paper's code (turn-to-goal-sgdevhuman-v0): the gym
    # humanoid (17 motors, ctrlrange +-0.4, torso root dropped from z 1.4, its band (1, 2));
    # attributes only (CompetEvo scaling: sizes 1 + 0.3 s, gears 1 + 0.15 s, arms unscaled);
    # rewards success 1000, forward 1.25, distance 1 (both over the physics timestep),
    # control 0.1, contact 0.5e-6 (cap 10), survive 5. The older equievo humanoid:
    # task.initial_morphology=humanoid task.fixed_morphology=humanoid task.frozen_nodes=[]
    # task.ctrl_range=null task.joint_damping=1 task.joint_armature=1 task.start=rest_pose
    # task.gear_scale=0.3 task.time_base=control (docs/design.md).
    return HumanoidNavigationConfig(
        name="humanoid_navigation",
        structure_steps=0,
        attribute_steps=1,
        initial_morphology="gym_humanoid",
        fixed_morphology="gym_humanoid",
        attribute_mode="competevo",
        size_scale=0.3,
        gear_scale=0.15,
        # equievo.envs.morphology.gym_humanoid's arm nodes, ctrl range, damping and armature (literals: the
        # configs import no env module; tests/envs/test_gym_humanoid.py checks they agree)
        frozen_nodes=(13, 14, 16, 17),
        time_base="timestep",
        ctrl_range=0.4,
        joint_damping=5.0,
        joint_armature=0.01,
        distance_weight=1.0,
        ctrl_cost_weight=0.1,
        survive_reward=5.0,
        forward_reward_weight=1.25,
        contact_cost_weight=0.5e-6,
        contact_cost_max=10.0,
        healthy_z=(1.0, 2.0),
        start="paper_code_humanoid",
    )


def _ants_sumo() -> AntsSumoConfig:
    # Paper §4.1, §4.2 and App. E.1, issue #10: 500 control steps, attributes only in CompetEvo's scaling form
    # (its sumo amplitudes: limbs within +-50%, gears within +-40% of the template), ring
    # radius U(2.5, 4.5); rewards win +2000, lose -2000, draw -1000, control 0.1, push 10,
    # move 10, survive 2; CompetEvo's dense-to-sparse annealing over 1000 iterations (its
    # configs' termination_epoch); hinge noise +-0.1 at the start (the env's default); torsos
    # dropped from z 1.5 (the code's init_pos; issue 18).
    return AntsSumoConfig(
        name="ants_sumo",
        max_control_steps=500,
        structure_steps=0,
        attribute_steps=1,
        initial_morphology="ant",
        fixed_morphology="ant",
        attribute_mode="competevo",
        size_scale=0.5,
        gear_scale=0.4,
        ctrl_cost_weight=0.1,
        survive_reward=2.0,
        init_noise=0.1,
        dense_anneal_iterations=1000,
        start="paper_code_sumo",
    )


#: Task group: registry name -> the task's defaults (an instance of its class,
#: ``equievo.configs.task.TASK_CONFIGS``). ``ants_sumo`` trains with
#: ``examples/train_sumo.py`` (``examples/train.py task=ants_sumo`` hands over to it).
TASKS: Mapping[str, Callable[[], TaskConfig]] = MappingProxyType(
    {
        "ant_navigation": _ant_navigation,
        "humanoid_navigation": _humanoid_navigation,
        "ants_sumo": _ants_sumo,
    }
)

_TINY_WIDTHS = (8, 8)

#: Preset name -> dotted overrides applied on top of the task defaults.
#: ``paper`` and ``standard`` keep the task's own episode length (1000 control steps for
#: navigation, 500 for Ants Sumo: the paper's); ``quick`` and ``tiny`` shorten every
#: task's episodes to fit their budgets and do not claim to reproduce the paper.
PRESETS: Mapping[str, Mapping[str, Any]] = MappingProxyType(
    {
        # Paper Table 2 (Ant: 500 iterations of 50,000 steps). 40 envs: T = 1250 >= 1000
        # control + 6 design steps, so every env completes a whole episode in each batch.
        # Iterations per task (PAPER_ITERATIONS): paper §4.2 and its code's max_epoch_num,
        # 2000 for Humanoid Navigation, 500 otherwise.
        "paper": {
            "collector.num_envs": 40,
            "collector.frames_per_batch": 50_000,
            "collector.iterations": "${equievo_paper_iterations:${task.name}}",
            "ppo.minibatch_size": 2048,
            "ppo.epochs": 10,
        },
        # Between quick and paper: plain in at most 60 minutes on this project's 2-core machine
        # (shared, so timings vary ~2.5x with the load). Measured with this preset itself
        # (`method=plain preset=standard collector.iterations=2`): 9.0-12.6 s collect +
        # 17.6-18.8 s update = 27-31 s per iteration, so 45 iterations = 23 min. The slowest
        # rate seen (`method=plain preset=quick` under load 6: 1.26 ms per frame collect,
        # 0.82 ms per sample and epoch update) gives 16,384 x (1.26 + 4 x 0.82) ms = 74 s per
        # iteration, 45 x 74 s = 56 min: inside 60 either way. 737k frames (3% of the paper's
        # 25M). T = 16,384 / 16 = 1024 >= 1000 control + 6 design steps: each batch holds one
        # whole episode per env. EquiEvo's update costs ~5x plain's per sample today (quick:
        # ~4.6 ms per sample and epoch), so it needs the speed work to fit in 2 hours.
        "standard": {
            "collector.num_envs": 16,
            "collector.frames_per_batch": 16_384,
            "collector.iterations": 45,
            "ppo.minibatch_size": 2048,
            "ppo.epochs": 4,
            "ppo.lr_policy": 1e-4,
            "logging.checkpoint_every": 5,
            "logging.eval_episodes": 3,
        },
        # `make train` (EquiEvo) under 10 minutes on 2 CPU cores, venv install included.
        # Measured on a fresh clone (2026-12-16, after the packed networks): 6
        # iterations of this batch with 2 epochs took 96 s with the final evaluation, so the
        # preset now runs 15 iterations of 4 epochs (61,440 frames; see docs/results.md for
        # its measured wall time). Episodes of 200 control steps (T = 256 >= 200 + 6 design
        # steps): a smoke-sized run, not a reproduction.
        "quick": {
            "collector.num_envs": 16,
            "collector.frames_per_batch": 4096,
            "collector.iterations": 15,
            "ppo.minibatch_size": 512,
            "ppo.epochs": 4,
            "ppo.lr_policy": 1e-4,
            "task.max_control_steps": 200,
            "logging.checkpoint_every": 5,
            "logging.eval_episodes": 3,
        },
        # Smoke tests: a few hundred frames, two iterations, small networks.
        "tiny": {
            "collector.num_envs": 2,
            "collector.frames_per_batch": 64,
            "collector.iterations": 2,
            "ppo.minibatch_size": 32,
            "ppo.epochs": 1,
            "task.max_control_steps": 20,
            "task.max_nodes": 20,  # the humanoid has 18 nodes
            "network.structure_hidden": _TINY_WIDTHS,
            "network.attribute_hidden": _TINY_WIDTHS,
            "network.control_hidden": _TINY_WIDTHS,
            "network.vector_channels": (4, 4),
            "network.scalar_channels": _TINY_WIDTHS,
            "network.value_hidden": _TINY_WIDTHS,
            "network.value_mlp": (16,),
            "logging.checkpoint_every": 1,
            "logging.eval_episodes": 1,
            "logging.progress_bar": False,
        },
    }
)


#: Task -> iterations of the ``paper`` preset: paper §4.2 and the code's configs'
#: ``max_epoch_num`` (Ant Navigation 500, Humanoid Navigation 2000; Ants Sumo 500).
PAPER_ITERATIONS: Mapping[str, int] = MappingProxyType(
    {
        "ant_navigation": 500,
        "humanoid_navigation": 2000,
        "ants_sumo": 500,
    }
)
#: The OmegaConf resolver the ``paper`` preset's ``collector.iterations`` calls with ``task.name``.
PAPER_ITERATIONS_RESOLVER = "equievo_paper_iterations"


def paper_iterations(task: str) -> int:
    """The ``paper`` preset's iterations of ``task`` (:data:`PAPER_ITERATIONS`).

    Raises:
        ConfigError: naming ``task.name`` when the task has no entry.
    """
    if task not in PAPER_ITERATIONS:
        raise ConfigError(
            f"task.name: the paper preset has no iteration count for {task!r}, "
            f"expected one of {sorted(PAPER_ITERATIONS)}."
        )
    return PAPER_ITERATIONS[task]


def nested(dotted: Mapping[str, Any]) -> dict[str, Any]:
    """``{"a.b": 1, "c": 2}`` -> ``{"a": {"b": 1}, "c": 2}`` (tuples as lists)."""
    out: dict[str, Any] = {}
    for key, value in dotted.items():
        *sections, name = key.split(".")
        node = out
        for section in sections:
            node = node.setdefault(section, {})
        node[name] = list(value) if isinstance(value, tuple) else value
    return out


def primary_config(task: str) -> dict[str, Any]:
    """A primary config: the schema, then the task, preset, method and opponent groups."""
    return {
        "defaults": [
            SCHEMA,
            "_self_",
            {"task": task},
            {"preset": "quick"},
            {"method": "equievo"},
            {"opponent_method": None},
            {"variant": None},
            {"override hydra/job_logging": "stdout"},
        ],
        "hydra": {**copy.deepcopy(dict(HYDRA_SETTINGS)), "help": {"template": hydra_help_template()}},
    }


#: Groups a variant may choose (as ``override /<group>`` in its defaults list).
VARIANT_GROUPS = ("method", "opponent_method")


def variant_node(name: str, overrides: Sequence[str]) -> dict[str, Any]:
    """The ``variant`` group option of an experiment variant (package ``_global_``).

    Group choices (``method=evo``) become ``override /method: evo`` in its defaults list,
    field overrides (``method.frame=goal``) its values, and ``logging.exp_name`` is
    ``${task.name}_<name>_seed${seed}``: the experiment suite's run name.

    Raises:
        ConfigError: on an override of another group than :data:`VARIANT_GROUPS`, or a sweep.
    """
    defaults: list[Any] = []
    node: dict[str, Any] = {}
    for override in OverridesParser.create().parse_overrides(list(overrides)):
        key, value = override.key_or_group, override.value()
        if override.is_sweep_override() or override.package:
            raise ConfigError(f"variant {name}: {override.input_line!r}, expected a plain key=value override.")
        if "." not in key:
            if key not in VARIANT_GROUPS:
                raise ConfigError(
                    f"variant {name}: {key}= may not be set by a variant, expected one of "
                    f"{VARIANT_GROUPS} or a field, got {override.input_line!r}."
                )
            defaults.append({f"override /{key}": value})
            continue
        *sections, field = key.split(".")
        target = node
        for section in sections:
            target = target.setdefault(section, {})
        target[field] = value
    node.setdefault("logging", {})["exp_name"] = "${task.name}_" + name + "_seed${seed}"
    return {"defaults": [*defaults, "_self_"], **node}


def register_configs(store: ConfigStore | None = None, force: bool = False) -> ConfigStore:
    """Stores the schema, the groups and the primary configs (once: idempotent).

    Args:
        store: the ConfigStore to fill (default: Hydra's ``ConfigStore.instance()``).
        force: store again even where the primary configs are already there.

    Returns:
        The store.
    """
    store = store if store is not None else ConfigStore.instance()
    if not OmegaConf.has_resolver(PAPER_ITERATIONS_RESOLVER):
        OmegaConf.register_new_resolver(PAPER_ITERATIONS_RESOLVER, paper_iterations)
    if not force and all(f"{name}.yaml" in store.repo for name in PRIMARY_CONFIGS):
        return store
    store.store(name=SCHEMA, node=schema_node())
    for name in TASK_NAMES:
        store.store(group="task", name=name, node=TASKS[name]())
    for name in METHOD_NAMES:
        store.store(group="method", name=name, node=dict(METHODS[name]))
        store.store(group="opponent_method", name=name, node={"opponent_method": name}, package="selfplay")
    for name in PRESET_NAMES:
        store.store(group="preset", name=name, node={"preset": name, **nested(PRESETS[name])}, package="_global_")
    for name, overrides in VARIANTS.items():
        store.store(group="variant", name=name, node=variant_node(name, overrides), package="_global_")
    for name, task in PRIMARY_CONFIGS.items():
        store.store(name=name, node=primary_config(task))
    return store
