"""Atomic file writes and the named error of a full disk.

A file is written to a temporary file in its own directory, flushed and ``fsync``\\ ed,
then renamed over the target with ``os.replace`` and the directory ``fsync``\\ ed: a
reader sees the old file or the new one, never a half-written one, whatever kills the
writer (a signal, a crash, a full disk). A write that fails because the disk (or the
user's quota) is full removes its temporary file and raises :class:`DiskFullError`,
which names the file, the bytes it needed and the bytes free.

The environment variable :data:`WRITE_DELAY_ENV` (seconds) makes every atomic write
pause halfway through its temporary file: the fault-injection tests use it to land a
``SIGKILL`` inside a checkpoint write. It is read at each write and unset in normal use.
"""

from __future__ import annotations

import errno
import logging
import os
import shutil
import tempfile
import time
from pathlib import Path

logger = logging.getLogger(__name__)

#: ``errno`` values that mean "no space left": a full disk or an exhausted quota.
DISK_FULL_ERRNOS: frozenset[int] = frozenset({errno.ENOSPC, errno.EDQUOT})
#: Test hook: seconds each atomic write sleeps halfway through its temporary file.
WRITE_DELAY_ENV = "EQUIEVO_TEST_WRITE_DELAY"
#: Suffix of the temporary files (``.<name>.<random>.tmp`` beside the target).
TMP_SUFFIX = ".tmp"


class DiskFullError(OSError):
    """A write that failed because the disk or the quota is full (``ENOSPC``/``EDQUOT``)."""


def is_disk_full(error: BaseException) -> bool:
    """Whether ``error`` (or an error it was raised from) is a full disk or quota."""
    seen = set()
    while error is not None and id(error) not in seen:
        seen.add(id(error))
        if isinstance(error, OSError) and error.errno in DISK_FULL_ERRNOS:
            return True
        error = error.__cause__ or error.__context__
    return False


def free_bytes(path: str | os.PathLike) -> int | None:
    """Free bytes on the file system holding ``path`` (its nearest existing parent)."""
    path = Path(path)
    while not path.exists() and path != path.parent:
        path = path.parent
    try:
        return shutil.disk_usage(path).free
    except OSError:
        return None


def disk_full_error(path: str | os.PathLike, needed: int | None, error: OSError, what: str = "file") -> DiskFullError:
    """The :class:`DiskFullError` of a failed write of ``path``."""
    need = f"{needed} bytes" if needed is not None else "more space"
    return DiskFullError(
        error.errno,
        f"{what} {str(path)!r}: the disk is full ({os.strerror(error.errno)}): needed {need}, "
        f"{free_bytes(path)} bytes free; the previous {Path(path).name} (if any) is intact.",
    )


def _fsync_directory(directory: Path) -> None:
    """Makes a rename in ``directory`` durable (not every platform allows it)."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def atomic_write_bytes(path: str | os.PathLike, data: bytes | memoryview, what: str = "file") -> Path:
    """Writes ``data`` to ``path`` atomically (temporary file, ``fsync``, ``os.replace``).

    Args:
        path: the target; its directory is created if needed.
        data: the bytes.
        what: what the file is, for the error message (``"checkpoint"``, ``"log"``).

    Returns:
        The path written.

    Raises:
        DiskFullError: if the disk or quota is full; ``path`` is left as it was.
    """
    path = Path(path)
    view = memoryview(data)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp_name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=TMP_SUFFIX)
    except OSError as error:
        if error.errno in DISK_FULL_ERRNOS:
            raise disk_full_error(path, len(view), error, what) from error
        raise
    try:
        with os.fdopen(fd, "wb") as f:
            delay = float(os.environ.get(WRITE_DELAY_ENV, "0") or 0)
            half = len(view) // 2 if delay > 0 else len(view)
            f.write(view[:half])
            if delay > 0:
                f.flush()
                time.sleep(delay)
            f.write(view[half:])
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp_name, path)
    except BaseException as error:
        try:
            os.unlink(tmp_name)
        except FileNotFoundError:
            pass
        if isinstance(error, OSError) and error.errno in DISK_FULL_ERRNOS:
            raise disk_full_error(path, len(view), error, what) from error
        raise
    _fsync_directory(path.parent)
    return path


def atomic_write_text(path: str | os.PathLike, text: str, what: str = "file") -> Path:
    """:func:`atomic_write_bytes` of ``text`` in UTF-8."""
    return atomic_write_bytes(path, text.encode("utf-8"), what)


def remove_stale_temporaries(directory: str | os.PathLike) -> list[Path]:
    """Removes the temporary files that killed writers left in ``directory`` (not below).

    Call it only while no writer is active there (the run directory's lock is held).

    Returns:
        The files removed.
    """
    directory = Path(directory)
    if not directory.is_dir():
        return []
    removed = []
    for tmp in directory.glob(f".*{TMP_SUFFIX}"):
        try:
            tmp.unlink()
            removed.append(tmp)
        except FileNotFoundError:
            pass
    if removed:
        logger.info("removed %d temporary files of interrupted writes in %s", len(removed), directory)
    return removed
