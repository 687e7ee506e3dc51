"""Atomic, weights_only-safe training checkpoints.

A checkpoint is a plain nested dict of tensors and primitives (model and optimiser
``state_dict``\\ s, normaliser state, RNG states, iteration, frames and the config as
``Config.to_dict()``), so it loads with ``torch.load(weights_only=True)``: loading
executes no code from the file. The state is serialised in memory, then
written to a temporary file in the same directory, flushed to disk and renamed over the
target (:func:`equievo.utils.atomic.atomic_write_bytes`), so an interrupted write (a
kill, a full disk: :class:`~equievo.utils.atomic.DiskFullError`) leaves the previous
checkpoint intact.

Loading verifies the file before it unpickles anything: an empty file, a truncated
file (no zip central directory), a damaged record (``torch.save`` writes an
uncompressed zip whose records carry CRC-32 checksums, which ``torch.load`` itself
does not check) and a state lacking keys the caller requires each raise a
:class:`CheckpointError` that says which of these it is. A file refused as unsafe
by the weights_only unpickler is reported with the unsupported global it named,
never with the advice to retry with ``weights_only=False``.
"""

from __future__ import annotations

import io
import logging
import os
import pickle
import random
import re
import zipfile
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

from equievo.utils.atomic import atomic_write_bytes

logger = logging.getLogger(__name__)


class CheckpointError(ValueError):
    """A checkpoint file that is empty, truncated, damaged, unsafe or incomplete."""


_PRIMITIVES = (str, int, float, bool, type(None), torch.Tensor, torch.Size, torch.dtype)


def check_weights_only_safe(obj: Any, where: str = "state") -> None:
    """Checks that ``obj`` holds only what ``torch.load(weights_only=True)`` reads.

    Allowed: dicts with str or int keys, lists, tuples, tensors, ``torch.Size``,
    ``torch.dtype``, str, int, float, bool and ``None``.

    Args:
        obj: the object to check.
        where: the path of ``obj`` inside the state, used in the error message.

    Raises:
        TypeError: naming the path and the type of the first unsafe entry.
    """
    if isinstance(obj, _PRIMITIVES):
        return
    if isinstance(obj, Mapping):
        for key, value in obj.items():
            if not isinstance(key, (str, int)):
                raise TypeError(f"{where}: checkpoint dict keys must be str or int, got {type(key).__name__}.")
            check_weights_only_safe(value, f"{where}[{key!r}]")
        return
    if isinstance(obj, (list, tuple)):
        for i, value in enumerate(obj):
            check_weights_only_safe(value, f"{where}[{i}]")
        return
    raise TypeError(
        f"{where}: {type(obj).__module__}.{type(obj).__qualname__} cannot be stored in a "
        "weights_only checkpoint; convert it to tensors and primitives (e.g. a config via "
        "to_dict(), a numpy array via torch.as_tensor)."
    )


def save_checkpoint(path: str | os.PathLike, state: Mapping[str, Any]) -> Path:
    """Writes ``state`` to ``path`` atomically.

    Args:
        path: the checkpoint file; its directory is created if needed.
        state: a nested dict of tensors and primitives (see
            :func:`check_weights_only_safe`).

    Returns:
        The path written.

    Raises:
        TypeError: if ``state`` holds something a weights_only load would refuse.
        DiskFullError: if the disk is full; the previous file at ``path`` is intact and
            no temporary file is left.
    """
    path = Path(path)
    check_weights_only_safe(state)
    buffer = io.BytesIO()
    torch.save(dict(state), buffer)
    atomic_write_bytes(path, buffer.getbuffer(), what="checkpoint")
    logger.info("saved checkpoint %s", path)
    return path


def verify_checkpoint_file(path: str | os.PathLike) -> None:
    """Checks that ``path`` is a complete, undamaged ``torch.save`` zip archive.

    Reads every record once and compares its CRC-32 with the one stored in the
    archive; nothing is unpickled.

    Args:
        path: the checkpoint file.

    Raises:
        FileNotFoundError: if ``path`` does not exist.
        CheckpointError: naming what is wrong (empty, truncated or not a zip archive,
            a damaged record).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint {str(path)!r} does not exist.")
    size = path.stat().st_size
    if size == 0:
        raise CheckpointError(f"checkpoint {str(path)!r} is empty (0 bytes).")
    if not zipfile.is_zipfile(path):
        raise CheckpointError(
            f"checkpoint {str(path)!r} ({size} bytes) is truncated or not a torch.save archive: "
            "its zip directory is missing."
        )
    try:
        with zipfile.ZipFile(path) as archive:
            bad = archive.testzip()
    except (zipfile.BadZipFile, OSError, EOFError) as err:  # damaged headers or directory
        raise CheckpointError(f"checkpoint {str(path)!r} is damaged: {err}.") from err
    if bad is not None:
        raise CheckpointError(f"checkpoint {str(path)!r} is damaged: record {bad!r} fails its CRC-32 check.")


#: How torch's weights_only unpickler names the global it refused: ``Unsupported global:
#: GLOBAL mod.name was not an allowed global`` (a class or function not allowlisted) or
#: ``unsupported GLOBAL mod.name whose module mod is blocked`` (``os``, ``posix``, ...).
_REFUSED_GLOBAL = re.compile(r"GLOBAL\s+([\w.]+)")
#: Lines of torch's message that carry its advice (retry with ``weights_only=False``,
#: allowlist the global), never repeated in equievo's messages.
_ADVICE = (
    "weights_only",
    "Re-running",
    "add_safe_globals",
    "safe_globals",
    "trusted source",
    "trust the source",
    "two options",
    "documentation of torch.load",
)


def _unsafe_reason(err: Exception) -> str:
    """What a weights_only refusal refused (the global's name), without torch's advice."""
    text = str(err)
    match = _REFUSED_GLOBAL.search(text)
    if match is not None:
        name = match.group(1)
        module = name.rsplit(".", 1)[0]
        blocked = f"module {module} is blocked" in text
        return f"refused global {name!r}" + (f", whose module {module!r} torch blocks" if blocked else "")
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    for line in lines:
        if not any(word in line for word in _ADVICE):
            return line
    return f"{type(err).__name__} from the weights_only unpickler"


def load_checkpoint(
    path: str | os.PathLike,
    map_location: str | torch.device = "cpu",
    required: Iterable[str] = (),
) -> dict:
    """Verifies and loads a checkpoint with ``torch.load(weights_only=True)``.

    Args:
        path: the checkpoint file.
        map_location: where tensors are loaded. Defaults to the CPU.
        required: top-level keys the caller needs; a state lacking any of them is
            refused.

    Returns:
        The state dict that was saved.

    Raises:
        FileNotFoundError: if ``path`` does not exist.
        CheckpointError: if the file is empty, truncated, damaged (see
            :func:`verify_checkpoint_file`), holds objects a weights_only load refuses,
            is not a dict, or lacks a required key.
    """
    path = Path(path)
    verify_checkpoint_file(path)
    try:
        state = torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as err:
        raise CheckpointError(
            f"checkpoint {str(path)!r} was refused as unsafe: it holds objects other than "
            f"tensors and primitives ({_unsafe_reason(err)}). equievo writes only "
            "weights_only-safe checkpoints; this file was not written by save_checkpoint."
        ) from None
    except (RuntimeError, EOFError) as err:
        raise CheckpointError(f"checkpoint {str(path)!r} could not be read: {_unsafe_reason(err)}") from None
    if not isinstance(state, dict):
        raise CheckpointError(
            f"checkpoint {str(path)!r}: expected a dict at the top level, got {type(state).__name__}."
        )
    missing = [key for key in required if key not in state]
    if missing:
        raise CheckpointError(
            f"checkpoint {str(path)!r} is incomplete: missing keys {missing}; it has {sorted(state)}."
        )
    return state


def get_rng_states() -> dict[str, Any]:
    """Captures the global RNG states (torch CPU, Python ``random``, numpy) as primitives.

    A ``torch.Generator`` owned by an env or a module is saved with
    ``generator.get_state()`` (a uint8 tensor) beside these.

    Returns:
        A weights_only-safe dict for :func:`set_rng_states`.
    """
    version, internal, gauss = random.getstate()
    np_name, np_keys, np_pos, np_has_gauss, np_gauss = np.random.get_state()
    return {
        "torch": torch.get_rng_state(),
        "python": [version, list(internal), gauss],
        "numpy": {
            "name": str(np_name),
            "keys": torch.as_tensor(np_keys.astype(np.int64)),
            "pos": int(np_pos),
            "has_gauss": int(np_has_gauss),
            "gauss": float(np_gauss),
        },
    }


def set_rng_states(states: Mapping[str, Any]) -> None:
    """Restores the global RNG states captured by :func:`get_rng_states`.

    Args:
        states: the dict returned by :func:`get_rng_states` (possibly after a
            save/load round trip).
    """
    torch.set_rng_state(states["torch"])
    version, internal, gauss = states["python"]
    random.setstate((version, tuple(internal), gauss))
    npst = states["numpy"]
    np.random.set_state(
        (
            npst["name"],
            npst["keys"].numpy().astype(np.uint32),
            npst["pos"],
            npst["has_gauss"],
            npst["gauss"],
        )
    )
