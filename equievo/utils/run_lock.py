"""One writer per run directory: an advisory lock file that names its holder.

The lock is a POSIX record lock (``fcntl.lockf``) on ``<run dir>/.lock``: the kernel
drops it when its process ends, however it ends (``SIGKILL`` included), so a dead
process's lock is taken over without a timeout or a guess. Record locks are not
inherited by ``fork``\\ ed children (collector workers), so a worker outliving its
trainer does not keep the run locked. The file holds the holder's pid, host, start time
and command line; a second process refused the lock reads it to name the first in its
:class:`RunLockedError`. A lock file whose holder has ended is taken over with a log
line naming the old holder.
"""

from __future__ import annotations

import datetime
import errno
import fcntl
import json
import logging
import os
import socket
import sys
from pathlib import Path
from typing import Any

from equievo.utils.atomic import DISK_FULL_ERRNOS, disk_full_error

logger = logging.getLogger(__name__)

#: The lock file's name inside the run directory.
LOCK_NAME = ".lock"

#: Run directories this process holds (path -> pid), so that a second open in the same
#: process (where record locks do not conflict) is refused too.
_HELD: dict[str, int] = {}


class RunLockedError(RuntimeError):
    """A run directory another process (or this one) already writes."""


def holder_info() -> dict[str, Any]:
    """This process as a lock holder: pid, host, start time (UTC, ISO 8601), command line."""
    return {
        "pid": os.getpid(),
        "host": socket.gethostname(),
        "started": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "command": list(sys.argv),
    }


def describe_holder(info: dict[str, Any] | None) -> str:
    """``pid 123 on host h since 2026-...`` (or ``an unknown process``)."""
    if not info:
        return "an unknown process (the lock file names none)"
    command = " ".join(str(a) for a in info.get("command", [])) or "?"
    return (
        f"pid {info.get('pid', '?')} on host {info.get('host', '?')} since {info.get('started', '?')} "
        f"(command: {command})"
    )


def _read_info(fd: int) -> dict[str, Any] | None:
    raw = os.pread(fd, 1 << 16, 0)
    try:
        info = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError):
        return None
    return info if isinstance(info, dict) else None


class RunLock:
    """The lock of one run directory.

    Args:
        directory: the run directory (created if missing).

    Example:
        >>> lock = RunLock(run_dir); lock.acquire()   # doctest: +SKIP
        >>> ...; lock.release()
    """

    def __init__(self, directory: str | os.PathLike) -> None:
        self.directory = Path(directory)
        self.path = self.directory / LOCK_NAME
        self._fd: int | None = None

    def acquire(self) -> dict[str, Any] | None:
        """Takes the lock, or refuses naming its holder.

        Returns:
            The previous holder's info when a dead holder's lock was taken over, else
            ``None``.

        Raises:
            RunLockedError: naming the holder (pid, host, start time, command).
        """
        key = str(self.path.resolve())
        if _HELD.get(key) == os.getpid():
            raise RunLockedError(
                f"run directory {str(self.directory)!r} is already in use by this process (pid {os.getpid()}); "
                "one process trains one run at a time."
            )
        self.directory.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.lockf(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as error:
            info = _read_info(fd)
            os.close(fd)
            if error.errno not in (errno.EACCES, errno.EAGAIN):
                raise
            raise RunLockedError(
                f"run directory {str(self.directory)!r} is in use: locked by {describe_holder(info)}. "
                "Two processes may not write one run; wait for that one to end (or stop it), or choose "
                "another logging.output_dir or logging.exp_name."
            ) from None
        previous = _read_info(fd)
        mine = holder_info()
        data = json.dumps(mine).encode("utf-8")
        try:
            os.ftruncate(fd, 0)
            os.pwrite(fd, data, 0)
            os.fsync(fd)
        except OSError as error:
            os.close(fd)  # drops the lock
            if error.errno in DISK_FULL_ERRNOS:
                raise disk_full_error(self.path, len(data), error, what="run lock") from error
            raise
        self._fd = fd
        _HELD[key] = os.getpid()
        if previous and previous.get("pid") != mine["pid"]:
            logger.warning("%s: took over the lock of %s, which has ended", self.directory, describe_holder(previous))
            return previous
        return None

    def release(self) -> None:
        """Drops the lock (the file stays, naming its last holder)."""
        if self._fd is None:
            return
        _HELD.pop(str(self.path.resolve()), None)
        try:
            fcntl.lockf(self._fd, fcntl.LOCK_UN)
        finally:
            os.close(self._fd)
            self._fd = None

    @property
    def held(self) -> bool:
        """Whether this object holds the lock."""
        return self._fd is not None
