"""One grouping of runs: by task and every config value that differs, not the seed.

Runs of one task whose configs agree on every compared key are one group, whatever
their directory names; the seeds of a group are its replicates. Compared keys are the
keys of the flattened ``config.json`` present in every run of the task, except the seed
and :data:`IGNORED_KEYS` (settings that change where or how fast a run computes, not
what). So two presets are two groups, ``method.frame=goal`` is its own group, and a
Sumo run against ``plain`` is not grouped with one against ``equi``. A key that only
some runs of the task have (written by a newer version of the code) is not compared, and
is logged.

A seed that appears more than once in a group (the same run trained twice, e.g. in two
stores) is counted once: the first run in the order given (the first store's) is kept
and the others are listed in :attr:`RunGroup.duplicates` (and logged).
"""

from __future__ import annotations

import dataclasses
import functools
import logging
from collections.abc import Mapping, Sequence
from typing import Any

from equievo.analysis.names import method_label, task_label
from equievo.analysis.runs import Run
from equievo.configs import ConfigError, make_config

log = logging.getLogger(__name__)

#: Keys never compared: the replicate index and settings of where or how fast a run
#: computes (threads, device, output paths, checkpoint cadence, progress bar, logger).
IGNORED_KEYS: frozenset[str] = frozenset(
    {
        "seed",
        "resume",
        "chunk",
        "device",
        "collector.device",
        "collector.num_threads",
        "collector.torch_threads",
        "ppo.update_threads",
        "logging.output_dir",
        "logging.exp_name",
        "logging.checkpoint_every",
        "logging.progress_bar",
        "logging.backend",
        "logging.wandb_project",
        "logging.wandb_offline",
        "logging.wandb_group",
        "logging.wandb_tags",
        "logging.wandb_entity",
    }
)
#: Keys shown through the method's or the task's display name, not as ``key=value``.
NAMED_KEYS: frozenset[str] = frozenset({"task.name", "selfplay.opponent_method", "task.forward_reward_weight"})
#: Tasks with two learning sides: their label always names the opponent.
TWO_PLAYER_TASKS: frozenset[str] = frozenset({"ants_sumo"})


@dataclasses.dataclass(frozen=True)
class RunGroup:
    """Runs of one configuration, one per seed.

    Attributes:
        task: ``task.name``.
        label: the display name within its task (method, opponent, what differs).
        settings: the compared config values the runs share.
        runs: one run per seed, sorted by seed.
        duplicates: seed -> the runs of that seed left out (the first given is kept).
    """

    task: str
    label: str
    settings: Mapping[str, Any]
    runs: tuple[Run, ...]
    duplicates: Mapping[int, tuple[Run, ...]] = dataclasses.field(default_factory=dict)

    @property
    def seeds(self) -> list[int]:
        """The group's distinct seeds."""
        return [r.seed for r in self.runs]

    @property
    def title(self) -> str:
        """``<task display name>: <label>``."""
        return f"{task_label(self.task)}: {self.label}"


@functools.cache
def task_default(task: str, key: str) -> Any:
    """A task's default value of ``task.<key>`` (``None`` if the task is not known here)."""
    try:
        return getattr(make_config([f"task={task}"]).task, key)
    except (ConfigError, AttributeError):
        log.warning("task %r: default of task.%s unknown to this version of equievo", task, key)
        return None


def _compared_keys(runs: Sequence[Run]) -> list[str]:
    common = set.intersection(*(set(r.flat) for r in runs))
    partial = set.union(*(set(r.flat) for r in runs)) - common
    partial -= {k for k in partial if k in IGNORED_KEYS}
    if partial:
        log.info("task %s: keys not in every run, not compared: %s", runs[0].task, sorted(partial))
    return sorted(k for k in common if k not in IGNORED_KEYS)


def _value_text(value: Any) -> str:
    if isinstance(value, tuple):
        return "[" + ",".join(map(str, value)) + "]"
    return str(value)


def _labels(task: str, settings: Sequence[Mapping[str, Any]]) -> list[str]:
    """Display names of the groups of one task (one per entry of ``settings``)."""
    keys = sorted(set().union(*settings))
    varying = [k for k in keys if len({_value_text(s.get(k)) for s in settings}) > 1]
    classes: dict[tuple, list[int]] = {}
    for i, s in enumerate(settings):
        classes.setdefault((s.get("preset"), s.get("method.name")), []).append(i)
    # A key shown as key=value varies inside some (preset, method) class: a key that only
    # follows the preset or the method (the preset's sizes, evolve) is said by those.
    shown = [
        k
        for k in varying
        if k not in NAMED_KEYS
        and k != "preset"
        and not k.startswith("method.")
        and any(len({_value_text(settings[i].get(k)) for i in members}) > 1 for members in classes.values())
    ]
    method_other = [
        k
        for k in varying
        if k.startswith("method.")
        and k != "method.name"
        and not k.startswith(("method.frame", "method.equi_", "method.jsmlp", "method.evolve"))
    ]
    forward_default = task_default(task, "forward_reward_weight")
    labels = []
    for s in settings:
        label = method_label(s)
        if task in TWO_PLAYER_TASKS:
            opponent = s.get("selfplay.opponent_method") or ""
            label += f" vs {method_label({'method.name': opponent}) if opponent else 'itself'}"
        weight = s.get("task.forward_reward_weight")
        if weight is not None and weight != forward_default and (forward_default is not None or weight):
            label += f", forward reward ×{weight:g}"
        extras = [f"preset {s.get('preset')}"] if "preset" in varying else []
        extras += [f"{k}={_value_text(s.get(k))}" for k in (*method_other, *shown)]
        labels.append(label + (f" ({', '.join(extras)})" if extras else ""))
    return labels


def group_runs(runs: Sequence[Run]) -> list[RunGroup]:
    """Groups runs by task and every compared config value (module docstring).

    Args:
        runs: run records (:func:`equievo.analysis.runs.load_runs`).

    Returns:
        The groups, by task then label.
    """
    by_task: dict[str, list[Run]] = {}
    for run in runs:
        by_task.setdefault(run.task, []).append(run)
    groups: list[RunGroup] = []
    for task, members in sorted(by_task.items()):
        keys = _compared_keys(members)
        by_settings: dict[tuple, list[Run]] = {}
        for run in members:
            by_settings.setdefault(tuple((k, _value_text(run.flat[k])) for k in keys), []).append(run)
        settings = [{k: found[0].flat[k] for k in keys} for found in by_settings.values()]
        for label, shared, found in sorted(
            zip(_labels(task, settings), settings, by_settings.values(), strict=True), key=lambda item: item[0]
        ):
            kept: dict[int, Run] = {}
            duplicates: dict[int, list[Run]] = {}
            for run in found:
                if run.seed in kept:
                    duplicates.setdefault(run.seed, []).append(run)
                else:
                    kept[run.seed] = run
            for seed, extra in duplicates.items():
                log.warning(
                    "%s: seed %d appears %d times (%s); counted once, from %s",
                    task_label(task),
                    seed,
                    len(extra) + 1,
                    ", ".join(str(r.path) for r in extra),
                    kept[seed].path,
                )
            groups.append(
                RunGroup(
                    task,
                    label,
                    shared,
                    tuple(kept[s] for s in sorted(kept)),
                    {s: tuple(v) for s, v in duplicates.items()},
                )
            )
    return groups
