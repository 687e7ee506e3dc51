"""A run directory holds one run: no mixing, one writer, a record of every invocation.

The training scripts wrap a run in :func:`open_run`. On entry, under the directory's
lock (:class:`~equievo.utils.run_lock.RunLock`: a second process on the same directory
is refused with a :class:`~equievo.utils.run_lock.RunLockedError` naming the first):

1. **One run.** A fresh start (no ``resume=``) in a directory that already holds a run is
   refused with a :class:`MixedRunError`: naming every differing config field (this
   run's value and the directory's) when the configs differ; naming the run's state
   (finished, or its last checkpoint's iteration) when the same config is started again,
   since a second start would mix both runs' rows and checkpoints. ``resume=auto`` or
   ``resume=<checkpoint>`` continues a run instead (``resume=auto`` has checked the
   checkpoint's config itself, :func:`equievo.configs.build.check_same_run`). A directory
   of the same config without ``checkpoints/last.pt`` (a run killed before its first
   ``last.pt``, possibly after its first ``iter_*.pt``) is restarted: there is nothing
   to continue, and the restart rewrites the same files.
2. **Logs match the checkpoint.** Rows logged after the checkpoint a run resumes (a run
   killed between a log row and the next checkpoint, a row cut by a full disk) are cut
   off: every checkpoint records its CSV logs' sizes (:func:`log_sizes`), and the CSV
   files are truncated to them (older checkpoints: rows of later steps are dropped).
   Temporary files of interrupted atomic writes are removed.
3. **Metadata.** ``metadata.json`` (atomic) holds the run's name and config and one
   :func:`~equievo.utils.run_metadata.invocation_record` per invocation (commit, package
   versions, command line, start time, the checkpoint it resumed).

On the way out the lock is released; an ``OSError`` of a full disk raised inside (a log
row that could not be written) becomes a :class:`~equievo.utils.atomic.DiskFullError`
naming the run and its last good checkpoint. Checkpoints themselves are written
atomically (:func:`equievo.utils.checkpoint.save_checkpoint`), so a full disk leaves the
previous ``last.pt`` intact and no half-written one.
"""

from __future__ import annotations

import contextlib
import errno
import json
import logging
import os
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

from equievo.configs import Config, config_from_dict, run_directory
from equievo.configs.build import INVOCATION_FIELDS
from equievo.utils.atomic import (
    DISK_FULL_ERRNOS,
    TMP_SUFFIX,
    DiskFullError,
    atomic_write_bytes,
    atomic_write_text,
    is_disk_full,
    remove_stale_temporaries,
)
from equievo.utils.checkpoint import CheckpointError, load_checkpoint
from equievo.utils.run_lock import LOCK_NAME, RunLock
from equievo.utils.run_metadata import invocation_record

logger = logging.getLogger(__name__)

#: The run's record: name, config, one entry per invocation.
METADATA = "metadata.json"
#: The config file the CSV logger writes (:func:`equievo.utils.loggers.make_logger`).
CONFIG = "config.json"
#: Where the CSV logger writes its scalars.
SCALARS = "scalars"
#: Checkpoint key of the CSV logs' sizes at the checkpoint (:func:`log_sizes`).
LOG_SIZES_KEY = "log_sizes"
#: Fields that do not tell two runs apart (one invocation's, and the resume pointer).
NOT_IDENTITY = (*INVOCATION_FIELDS, "resume", "logging.exp_name")


class MixedRunError(ValueError):
    """A fresh run started in a directory that holds another run (or the same one)."""


def _flat(data: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in data.items():
        if isinstance(value, Mapping):
            out.update(_flat(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def _normalised(config: Mapping[str, Any]) -> dict[str, Any]:
    """A saved config in the current layout (legacy fields filled), flattened; as saved if
    it no longer builds."""
    try:
        return _flat(config_from_dict(config).to_dict())
    except Exception:  # an unbuildable old config is still compared field by field
        return _flat(config)


def differing_fields(held: Mapping[str, Any], wanted: Mapping[str, Any]) -> dict[str, tuple[Any, Any]]:
    """``{field: (wanted value, held value)}`` of two configs, without :data:`NOT_IDENTITY`."""
    old, new = _normalised(held), _flat(wanted)
    out = {}
    for key in sorted(set(old) | set(new)):
        if any(key == f or key.startswith(f"{f}.") for f in NOT_IDENTITY):
            continue
        if old.get(key, "<absent>") != new.get(key, "<absent>"):
            out[key] = (new.get(key, "<absent>"), old.get(key, "<absent>"))
    return out


def _is_temporary(path: Path) -> bool:
    """A temporary file of an interrupted atomic write (``.<name>.<random>.tmp``)."""
    return path.name.startswith(".") and path.name.endswith(TMP_SUFFIX)


def held_run(directory: str | os.PathLike) -> tuple[str, dict[str, Any]] | None:
    """The config of the run ``directory`` holds, and the file it was read from.

    Returns:
        ``None`` when the directory holds no run (missing, empty, or only its lock file
        and temporaries of interrupted writes, e.g. a run killed while writing its metadata).

    Raises:
        MixedRunError: if it holds run files but no readable config.
    """
    directory = Path(directory)
    if not directory.is_dir():
        return None
    contents = [p for p in directory.iterdir() if p.name != LOCK_NAME and not _is_temporary(p)]
    if not contents:
        return None
    metadata = directory / METADATA
    if metadata.is_file():
        with contextlib.suppress(ValueError, OSError):
            config = json.loads(metadata.read_text()).get("config")
            if isinstance(config, dict):
                return str(metadata), config
    last = directory / "checkpoints" / "last.pt"
    if last.is_file():
        with contextlib.suppress(CheckpointError, OSError):
            config = load_checkpoint(last).get("config")
            if isinstance(config, dict):
                return str(last), config
    config_file = directory / CONFIG
    if config_file.is_file():
        with contextlib.suppress(ValueError, OSError):
            return str(config_file), json.loads(config_file.read_text())
    names = sorted(p.name for p in contents)
    raise MixedRunError(
        f"run directory {str(directory)!r} holds files {names} but no readable config ({METADATA}, "
        f"checkpoints/last.pt or {CONFIG}); it is not this run's. Choose another logging.output_dir or "
        "logging.exp_name, or delete the directory."
    )


def held_state(directory: Path) -> str | None:
    """``"finished ..."``, ``"at iteration N ..."`` (its ``last.pt``) or ``None`` (nothing to
    continue: no ``last.pt``, e.g. killed between its first ``iter_*.pt`` and ``last.pt``)."""
    if (directory / "eval.json").is_file():
        return "finished (eval.json)"
    last = directory / "checkpoints" / "last.pt"
    if not last.is_file():
        return None
    with contextlib.suppress(CheckpointError, OSError, KeyError):
        return f"at iteration {load_checkpoint(last)['iteration']} (checkpoints/last.pt)"
    return "with an unreadable checkpoints/last.pt"


def check_one_run(directory: str | os.PathLike, cfg: Config, checkpoint: Mapping[str, Any] | None) -> None:
    """Refuses a fresh start in a directory holding a run (see the module docstring).

    Raises:
        MixedRunError: naming both configs' differing fields, or the held run's state.
    """
    if cfg.resume or checkpoint is not None:
        return
    directory = Path(directory)
    held = held_run(directory)
    if held is None:
        return
    source, config = held
    diff = differing_fields(config, cfg.to_dict())
    if diff:
        fields = "; ".join(f"{key}: this run {new!r}, the directory's {old!r}" for key, (new, old) in diff.items())
        raise MixedRunError(
            f"run directory {str(directory)!r} holds another run (config in {source}), which this run would mix "
            f"with; the configs differ in {len(diff)} fields: {fields}. Choose another logging.output_dir or "
            "logging.exp_name, or delete the directory."
        )
    state = held_state(directory)
    if state is not None:
        raise MixedRunError(
            f"run directory {str(directory)!r} already holds this run, {state}; starting it again would mix two "
            "runs' logs and checkpoints. Pass resume=auto to continue it (a finished run is skipped), "
            "resume=<checkpoint> to continue from another checkpoint, or delete the directory."
        )
    logger.warning("%s: the same run without checkpoints/last.pt (stopped before its first): restarting it", directory)


def _csv_files(directory: Path) -> list[Path]:
    return sorted((directory / SCALARS).rglob("*.csv")) if (directory / SCALARS).is_dir() else []


def log_sizes(directory: str | os.PathLike) -> dict[str, int]:
    """``{path under the run directory: bytes}`` of its CSV logs now (saved in checkpoints)."""
    directory = Path(directory)
    return {str(p.relative_to(directory)): p.stat().st_size for p in _csv_files(directory)}


def _rows_up_to(text: str, iteration: int) -> str:
    keep = []
    for line in text.splitlines(keepends=True):
        if not line.endswith("\n"):
            break  # a row cut off by a kill or a full disk
        try:
            step = int(line.split(",", 1)[0])
        except ValueError:
            continue
        if step <= iteration:
            keep.append(line)
    return "".join(keep)


def rewind_logs(directory: str | os.PathLike, checkpoint: Mapping[str, Any] | None) -> list[str]:
    """Cuts the CSV logs back to what they held when ``checkpoint`` was written.

    With the checkpoint's :data:`LOG_SIZES_KEY` each file is truncated to its recorded size
    (files it does not list are emptied); without it, rows of steps after the checkpoint's
    iteration and a cut-off last row are dropped. No checkpoint (a restart): every row.

    Returns:
        The files changed (relative paths).
    """
    directory = Path(directory)
    sizes = checkpoint.get(LOG_SIZES_KEY) if checkpoint is not None else {}
    iteration = int(checkpoint.get("iteration", 0)) if checkpoint is not None else 0
    changed = []
    for path in _csv_files(directory):
        rel = str(path.relative_to(directory))
        data = path.read_bytes()
        if sizes is not None:
            kept = data[: int(sizes.get(rel, 0))]
        else:
            kept = _rows_up_to(data.decode("utf-8", errors="replace"), iteration).encode("utf-8")
        if kept != data:
            atomic_write_bytes(path, kept, what="log")
            changed.append(rel)
    if changed:
        logger.info("%s: cut %d log files back to the checkpoint at iteration %d", directory, len(changed), iteration)
    return changed


def write_metadata(directory: str | os.PathLike, cfg: Config, checkpoint: Mapping[str, Any] | None) -> Path:
    """Adds this invocation to ``metadata.json`` (and the run's current config), atomically."""
    directory = Path(directory)
    path = directory / METADATA
    invocations: list = []
    if path.is_file() and (cfg.resume or checkpoint is not None):
        with contextlib.suppress(ValueError, OSError, AttributeError):
            invocations = list(json.loads(path.read_text()).get("invocations", []))
    iteration = int(checkpoint.get("iteration", 0)) if checkpoint is not None else 0
    invocations.append(invocation_record(cfg.resume if checkpoint is not None else "", iteration))
    record = {"run": cfg.run_name, "config": cfg.to_dict(), "invocations": invocations}
    return atomic_write_text(path, json.dumps(record, indent=2, sort_keys=True), what="run metadata")


def last_good_checkpoint(directory: Path) -> str:
    """``checkpoints/last.pt (iteration N)``, or that there is none yet."""
    last = directory / "checkpoints" / "last.pt"
    with contextlib.suppress(CheckpointError, OSError, KeyError):
        return f"{last} (iteration {load_checkpoint(last)['iteration']}) is intact"
    return "no checkpoint was written yet"


@contextlib.contextmanager
def open_run(cfg: Config, checkpoint: Mapping[str, Any] | None = None) -> Iterator[Path]:
    """Holds ``cfg``'s run directory for the block (see the module docstring).

    Args:
        cfg: the run's config (its directory is ``<logging.output_dir>/<run name>``).
        checkpoint: the checkpoint the run resumes (``None`` for a fresh start).

    Yields:
        The run directory.

    Raises:
        RunLockedError: if another process holds the directory.
        MixedRunError: if a fresh start finds another run (or the same one) there.
        DiskFullError: if the disk fills up inside the block, naming the last good checkpoint.
    """
    directory = run_directory(cfg)
    lock = RunLock(directory)
    lock.acquire()
    try:
        check_one_run(directory, cfg, checkpoint)
        for folder in (directory, directory / "checkpoints", *(p.parent for p in _csv_files(directory))):
            remove_stale_temporaries(folder)
        rewind_logs(directory, checkpoint)
        write_metadata(directory, cfg, checkpoint)
        try:
            yield directory
        except DiskFullError:
            raise
        except OSError as error:
            if not is_disk_full(error):
                raise
            written = f"{error.filename!r}" if error.filename else "its logs"
            code = error.errno if error.errno in DISK_FULL_ERRNOS else errno.ENOSPC
            raise DiskFullError(
                code,
                f"run directory {str(directory)!r}: the disk is full ({os.strerror(code)}) while writing "
                f"{written}; {last_good_checkpoint(directory)}. Free space and continue with resume=auto.",
            ) from error
    finally:
        lock.release()
