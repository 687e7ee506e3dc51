"""Building a :class:`~equievo.configs.schema.Config`: from command-line overrides (Hydra's
compose API), from Hydra's ``DictConfig`` inside ``@hydra.main``, from a checkpoint's dict,
and resuming a checkpoint with overrides on top.

``resume=auto`` (:func:`auto_resume`) decides per run from its directory whether to skip,
continue or start it, so a grid restarted under any Hydra launcher picks up where it stopped.

Hydra's errors (an unknown task, method or preset, with the valid options; an unknown
key; a value of the wrong type) and the schema's range checks all surface as
:class:`~equievo.configs.fields.ConfigError` naming the key.
"""

from __future__ import annotations

import dataclasses
import json
import logging
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import MappingProxyType
from typing import Any, Literal

from hydra import compose, initialize
from hydra.core.global_hydra import GlobalHydra
from hydra.core.hydra_config import HydraConfig
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.core.override_parser.types import OverrideType
from hydra.errors import HydraException
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from equievo.configs.fields import ConfigError
from equievo.configs.groups import PRIMARY_CONFIGS, register_configs, schema_node
from equievo.configs.schema import Config
from equievo.configs.task import TASK_CONFIGS, check_task_fields, task_fields
from equievo.utils.checkpoint import load_checkpoint

log = logging.getLogger(__name__)

#: Command-line keys that pick a config group (not settable on a resumed run).
GROUPS: frozenset[str] = frozenset({"task", "method", "preset", "opponent_method"})
#: Fields that only their group sets: overriding one alone would mix two registry entries.
GROUP_FIELDS: dict[str, str] = {"task.name": "task", "method.name": "method"}
_MISSING = object()


def _message(error: BaseException) -> str:
    """Hydra's message and, where Hydra wraps OmegaConf's error, the cause (key, type)."""
    cause = error.__cause__
    return f"{error}\n{cause}" if cause is not None and str(cause) not in str(error) else str(error)


def check_group_fields(overrides: Sequence[str]) -> None:
    """Refuses ``task.name=`` and ``method.name=``: ``task=`` and ``method=`` pick a task's
    or method's whole entry, its name alone would not.

    Raises:
        ConfigError: naming the key and the group to use instead.
    """
    for text in overrides:
        key = text.split("=", 1)[0].lstrip("+~")
        if key in GROUP_FIELDS:
            group = GROUP_FIELDS[key]
            raise ConfigError(f"{key}: set by the {group} group, use {group}=<name> instead, got {text!r}.")


def check_task_overrides(overrides: Sequence[str], config_name: str = "train") -> None:
    """Refuses a ``task.<field>`` override that the chosen task does not have.

    The task is the last ``task=<name>`` of ``overrides``, else ``config_name``'s default
    (:data:`~equievo.configs.groups.PRIMARY_CONFIGS`); an unknown task is left to Hydra,
    which lists the valid ones.

    Raises:
        ConfigError: naming the field, the task and the fields it takes.
    """
    task = PRIMARY_CONFIGS.get(config_name)
    fields = []
    for text in overrides:
        key, _, value = text.partition("=")
        key = key.lstrip("+~")
        if key == "task":
            task = value
        elif key.startswith("task.") and key.count(".") >= 1:
            fields.append(key.split(".")[1])
    if task in TASK_CONFIGS:
        check_task_fields(task, fields)


def to_config(node: DictConfig) -> Config:
    """The checked :class:`Config` of a composed ``DictConfig`` (runs every range check).

    Raises:
        ConfigError: naming the key of a value out of its range or of the wrong type.
    """
    try:
        cfg = OmegaConf.to_object(node)
    except OmegaConfBaseException as error:
        raise ConfigError(str(error)) from error
    if not isinstance(cfg, Config):
        raise ConfigError(f"expected a config of the Config schema, got {type(cfg).__name__}.")
    return cfg


def compose_config(overrides: Sequence[str] = (), config_name: str = "train") -> DictConfig:
    """Hydra's composition of ``config_name`` with ``overrides`` (not yet checked).

    Raises:
        ConfigError: Hydra's message (an unknown group option lists the valid ones).
    """
    register_configs()
    check_group_fields(overrides)
    check_task_overrides(overrides, config_name)
    try:
        if GlobalHydra.instance().is_initialized():  # inside a @hydra.main job
            return compose(config_name=config_name, overrides=list(overrides))
        with initialize(version_base=None):
            return compose(config_name=config_name, overrides=list(overrides))
    except (HydraException, OmegaConfBaseException) as error:
        raise ConfigError(_message(error)) from error


def make_config(overrides: Sequence[str] = (), config_name: str = "train") -> Config:
    """Builds a checked :class:`Config` from Hydra ``key=value`` overrides.

    Args:
        overrides: e.g. ``["task=ant_navigation", "method=evo", "preset=tiny",
            "ppo.lr_policy=1e-4", "method.frame=goal", "seed=3"]``: ``task=``,
            ``method=``, ``preset=`` and ``opponent_method=`` pick group options, other
            keys are field paths (Hydra's syntax: lists as ``[64,64]``, ``null``).
        config_name: the primary config (``train``, or ``train_sumo`` whose default
            task is ``ants_sumo``).

    Returns:
        The config.

    Raises:
        ConfigError: on an unknown task, method, preset or key, a badly typed value or a
            value out of its range.

    Examples:
        >>> cfg = make_config(["method=plain", "preset=tiny", "ppo.epochs=2"])
        >>> (cfg.method.evolve, cfg.ppo.epochs, cfg.collector.iterations)
        (False, 2, 2)
    """
    return to_config(compose_config(overrides, config_name))


#: Fields added after checkpoints were already being written, whose default differs from
#: what those checkpoints ran with: a saved config that lacks one gets this value, so a
#: run resumes (or evaluates) with the networks it was trained with.
LEGACY_VALUES = MappingProxyType(
    {
        ("network", "parity"): "paper",
        ("task", "freeze_first_child"): False,  # issue 18: the first-child rule, now on with the four-leg start
        ("task", "mask_structure_choices"): True,  # issue 18: unmasked structure choices, as the paper's code
        ("network", "plain_network"): "gnn",  # issue 18: method=plain is an MLP, as the paper's code
        ("selfplay", "side_samples"): "half",  # issue 18: each sumo side learns from a whole batch
        ("selfplay", "opponent_draw"): "iteration",  # issue 18: one opponent per episode, as the paper's code
        ("ppo", "advantage_scope"): "minibatch",  # issue 18: advantages standardised over the batch, as the code
    }
)
#: Fields that older checkpoints hold and the schema no longer has: dropped when read
#: (``collector.device``, which the top-level ``device`` replaced).
LEGACY_REMOVED: frozenset[tuple[str, str]] = frozenset({("collector", "device")})
#: The task fields of the one ``TaskConfig`` that every task had before the per-task
#: groups, with that class's defaults: a saved config holds all of them, and a field its
#: task does not take is dropped when it has this value (the task never read it) and
#: refused otherwise (:func:`drop_other_task_fields`).
LEGACY_TASK_DEFAULTS: Mapping[str, Any] = MappingProxyType(
    {
        "goal_distance": (3.0, 4.0),
        "goal_radius": 0.5,
        "success_reward": 1000.0,
        "distance_weight": 10.0,
        "forward_reward_weight": 0.0,
        "healthy_z": (0.28, 0.8),
        "contact_cost_weight": 0.0,
        "contact_cost_max": 10.0,
        "time_base": "control",
        "ctrl_range": None,
        "joint_damping": 1.0,
        "joint_armature": 1.0,
        "frozen_nodes": (),
        "arena_radius": (2.5, 4.5),
        "win_reward": 2000.0,
        "lose_penalty": 2000.0,
        "draw_penalty": 1000.0,
        "push_weight": 10.0,
        "move_weight": 10.0,
        "dense_anneal_iterations": 0,
    }
)

#: Top-level checkpoint keys each primary config's training script writes and resumes from.
CHECKPOINT_KEYS = MappingProxyType(
    {
        "train": ("actor", "critic", "optimizers", "rng", "env_rng", "iteration", "frames", "config"),
        "train_sumo": (
            "actors",
            "critics",
            "optimizers",
            "pool",
            "methods",
            "rng",
            "env_rng",
            "iteration",
            "frames",
            "config",
        ),
    }
)


def _same(value: Any, default: Any) -> bool:
    plain = tuple(value) if isinstance(value, (list, tuple)) else value
    return plain == default and type(plain) is not bool


def drop_other_task_fields(task: dict[str, Any]) -> dict[str, Any]:
    """A saved ``task`` section without the fields its task does not take, where they hold
    their old default (:data:`LEGACY_TASK_DEFAULTS`; each dropped one logged at debug).

    Raises:
        ConfigError: naming the field, the task, the old default and the saved value, for a
            field of another task saved with another value (a setting the task never read).
    """
    name = task.get("name", "ant_navigation")
    if name not in TASK_CONFIGS:
        return task
    known = task_fields(name)
    out = {}
    for field, value in task.items():
        if field in known or field not in LEGACY_TASK_DEFAULTS:
            out[field] = value  # an unknown field is refused by the schema
        elif _same(value, LEGACY_TASK_DEFAULTS[field]):
            log.debug("task.%s: task %r does not take it; the saved default %r dropped", field, name, value)
        else:
            raise ConfigError(
                f"task.{field}: the saved config's task {name!r} does not take it (its env never "
                f"read it), expected the old default {LEGACY_TASK_DEFAULTS[field]!r} or no value, "
                f"got {value!r}."
            )
    return out


def with_legacy_values(saved: Mapping[str, Any]) -> dict[str, Any]:
    """A copy of a saved config dict with :data:`LEGACY_VALUES` filled in where absent, the
    :data:`LEGACY_REMOVED` fields dropped and the other tasks' fields of the one old
    ``TaskConfig`` dropped (:func:`drop_other_task_fields`)."""
    data = {k: dict(v) if isinstance(v, Mapping) else v for k, v in saved.items()}
    if isinstance(data.get("task"), dict):
        data["task"] = drop_other_task_fields(data["task"])
    for section, field in LEGACY_REMOVED:
        if isinstance(data.get(section), dict):
            data[section].pop(field, None)
    for (section, field), value in LEGACY_VALUES.items():
        if isinstance(data.get(section), dict) and field not in data[section]:
            data[section][field] = value
    return data


def config_from_dict(data: Mapping[str, Any]) -> Config:
    """Reads a dict written by :meth:`Config.to_dict` (a checkpoint's ``"config"``).

    Missing keys keep the schema's defaults (checkpoints written before a field existed,
    e.g. before ``selfplay`` or ``resume``), except the fields of :data:`LEGACY_VALUES`,
    which get the value such checkpoints ran with; unknown keys and bad values are refused.

    Raises:
        ConfigError: on an unknown key or a bad value, naming it.
    """
    return to_config(saved_node(data))


def saved_node(saved: Mapping[str, Any]) -> DictConfig:
    """The schema node of a saved config dict (:func:`with_legacy_values` applied), its task
    section of the saved ``task.name``'s class.

    Raises:
        ConfigError: on an unknown task, key or a bad value, naming it.
    """
    data = with_legacy_values(saved)
    task = data.get("task", {}).get("name", "ant_navigation") if isinstance(data.get("task"), dict) else None
    try:
        return OmegaConf.merge(schema_node(task), OmegaConf.create(data))
    except OmegaConfBaseException as error:
        raise ConfigError(f"config: {error}") from error


def apply_overrides(node: DictConfig, overrides: Sequence[str]) -> DictConfig:
    """Sets ``key=value`` overrides (Hydra's grammar) on an existing config, in place.

    Args:
        node: a structured config (unknown keys are refused).
        overrides: field overrides; group choices (``method=...``) are refused, a
            resumed run keeps its groups.

    Returns:
        ``node``.

    Raises:
        ConfigError: on a group choice, a sweep, an unknown key or a bad value.
    """
    try:
        parsed = OverridesParser.create().parse_overrides(list(overrides))
    except HydraException as error:
        raise ConfigError(str(error)) from error
    for override in parsed:
        key, text = override.key_or_group, override.input_line
        if override.type != OverrideType.CHANGE or override.package or override.is_sweep_override():
            raise ConfigError(f"{text!r}: a resumed run takes plain key=value overrides only.")
        check_group_fields([text])
        if key in GROUPS:
            raise ConfigError(
                f"{key}: a resumed run keeps its task, method, preset and opponent; "
                f"set fields instead (e.g. collector.iterations=60), got {text!r}."
            )
        if key.startswith("task.") and key.count(".") >= 1:
            check_task_fields(node.task.name, [key.split(".")[1]])
        if OmegaConf.select(node, key, default=_MISSING) is _MISSING:
            raise ConfigError(f"unknown config key {key!r} (from {text!r}).")
        try:
            OmegaConf.update(node, key, override.value(), merge=False)
        except OmegaConfBaseException as error:
            raise ConfigError(str(error)) from error
    return node


def resume_config(saved: Mapping[str, Any], overrides: Sequence[str] = (), resume: str = "") -> Config:
    """A resumed run's config: the checkpoint's, with field overrides on top.

    Args:
        saved: the checkpoint's ``"config"`` dict (current or pre-Hydra layout).
        overrides: field overrides, e.g. ``["collector.iterations=60"]``.
        resume: the checkpoint's path, recorded in ``resume``.

    Raises:
        ConfigError: on a group choice, an unknown key or a bad value.
    """
    node = saved_node(saved)
    apply_overrides(node, [o for o in overrides if not o.startswith("resume=")])
    node.resume = resume
    return to_config(node)


def split_resume(argv: Sequence[str]) -> tuple[str, list[str]]:
    """``(path of resume=, the other arguments)``; the path is ``""`` without one."""
    resume = ""
    rest = []
    for arg in argv:
        if arg.startswith("resume="):
            resume = arg.split("=", 1)[1]
        else:
            rest.append(arg)
    return resume, rest


def read_run(argv: Sequence[str], config_name: str = "train") -> tuple[Config, dict | None]:
    """A script's config and, with ``resume=<path>``, the checkpoint it continues.

    Args:
        argv: the command line's ``key=value`` overrides.
        config_name: the script's primary config.

    Returns:
        ``(config, checkpoint)``; the checkpoint is ``None`` for a fresh run.
    """
    resume, rest = split_resume(argv)
    if not resume:
        return make_config(rest, config_name), None
    if resume == AUTO:
        return auto_resume(make_config([*rest, f"resume={AUTO}"], config_name), config_name)
    checkpoint = load_checkpoint(resume, required=CHECKPOINT_KEYS.get(config_name, ("config",)))
    return resume_config(checkpoint["config"], rest, resume), checkpoint


def read_hydra_run(node: DictConfig, config_name: str = "train") -> tuple[Config, dict | None]:
    """:func:`read_run` inside ``@hydra.main``: ``node`` is Hydra's composed config."""
    overrides = list(HydraConfig.get().overrides.task)
    check_group_fields(overrides)
    if not node.get("resume"):
        return to_config(node), None
    if node.get("resume") == AUTO:
        return auto_resume(to_config(node), config_name)
    return read_run(overrides, config_name)


# ---- the run directory's state and resume=auto --------------------------------------

#: ``resume=`` value that decides from the run directory (:func:`auto_resume`).
AUTO = "auto"
#: Fields of one invocation rather than of the run: an automatic resume takes them from
#: the command line, every other field from the checkpoint.
INVOCATION_FIELDS: tuple[str, ...] = ("chunk", "logging.output_dir", "logging.progress_bar")
#: Fields that say which run a directory holds: an automatic resume refuses a checkpoint
#: whose config differs from the command line's in one of them (or below one).
IDENTITY_FIELDS: tuple[str, ...] = ("preset", "seed", "task", "method", "selfplay")
RunState = Literal["done", "partial", "missing"]


def run_directory(cfg: Config) -> Path:
    """``<logging.output_dir>/<run name>``: where a run writes everything."""
    return Path(cfg.logging.output_dir) / cfg.run_name


def run_state(directory: str | Path) -> RunState:
    """``done`` (``eval.json`` exists), ``partial`` (only ``checkpoints/last.pt``) or ``missing``."""
    directory = Path(directory)
    if (directory / "eval.json").exists():
        return "done"
    return "partial" if (directory / "checkpoints" / "last.pt").exists() else "missing"


def _flat(data: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in data.items():
        if isinstance(value, Mapping):
            out.update(_flat(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def check_same_run(saved: Config, wanted: Config, path: str | Path) -> None:
    """Refuses to continue a checkpoint of another run than the command line's.

    Differences in :data:`IDENTITY_FIELDS` (task, method, seed, ...) are errors; others
    (e.g. a default changed since the run started) are logged, and the checkpoint's
    values kept, so a resumed run stays the run it was.

    Raises:
        ConfigError: naming the first differing identity field, both values and ``path``.
    """
    skip = (*INVOCATION_FIELDS, "resume", "logging.exp_name")
    old, new = _flat(saved.to_dict()), _flat(wanted.to_dict())
    for key in sorted(set(old) | set(new)):
        if key in skip or old.get(key) == new.get(key):
            continue
        if any(key == f or key.startswith(f"{f}.") for f in IDENTITY_FIELDS):
            raise ConfigError(
                f"{key}: {path} holds another run, expected {new.get(key)!r} (the command "
                f"line's), got {old.get(key)!r} (the checkpoint's)."
            )
        log.warning(
            "%s: the checkpoint %s has %r, the command line %r; resuming with the checkpoint's",
            key,
            path,
            old.get(key),
            new.get(key),
        )


def auto_resume(cfg: Config, config_name: str = "train") -> tuple[Config, dict | None]:
    """``resume=auto``: the config and checkpoint a run continues from, by its directory's state.

    - ``done``: ``(cfg, None)`` with ``cfg.resume == "auto"``; the training scripts then
      skip the run (:func:`finished_run`).
    - ``partial``: the checkpoint ``checkpoints/last.pt`` and its saved config, with the
      :data:`INVOCATION_FIELDS` (``chunk``, ...) of ``cfg``, after :func:`check_same_run`.
    - ``missing``: ``cfg`` as a fresh run (``resume`` empty).

    Args:
        cfg: the command line's config (``resume="auto"``).
        config_name: the script's primary config (which checkpoint keys to expect).

    Raises:
        ConfigError: if the checkpoint holds another run.
    """
    directory = run_directory(cfg)
    state = run_state(directory)
    if state == "done":
        return cfg, None
    if state == "missing":
        return dataclasses.replace(cfg, resume=""), None
    path = directory / "checkpoints" / "last.pt"
    checkpoint = load_checkpoint(path, required=CHECKPOINT_KEYS.get(config_name, ("config",)))
    saved = config_from_dict(checkpoint["config"])
    if saved.run_name != cfg.run_name:
        raise ConfigError(f"logging.exp_name: {path} holds run {saved.run_name!r}, expected {cfg.run_name!r}.")
    check_same_run(saved, cfg, path)
    wanted = _flat(cfg.to_dict())
    overrides = [f"{key}={json.dumps(wanted[key])}" for key in INVOCATION_FIELDS]
    log.info("%s: partial at iteration %d, resuming", directory, checkpoint["iteration"])
    return resume_config(checkpoint["config"], overrides, str(path)), checkpoint


def finished_run(cfg: Config) -> dict | None:
    """The final evaluation (``eval.json``) of a finished run started with ``resume=auto``,
    which the training scripts then skip; ``None`` for a run to train."""
    path = run_directory(cfg) / "eval.json"
    if cfg.resume != AUTO or not path.exists():
        return None
    log.info("%s is finished (eval.json): skipped", path.parent)
    return json.loads(path.read_text())
