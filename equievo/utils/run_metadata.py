"""What a run records about each invocation: commit, package versions, command line, time.

:func:`invocation_record` is one entry of ``metadata.json``'s ``invocations`` list
(:mod:`equievo.run_dir` writes the file): the git commit of the ``equievo`` tree
(``None`` outside a git checkout, ``dirty`` when tracked files differ from it), the
versions of the packages a result depends on, the command line, working directory, host,
pid, start time, and where the invocation started (a fresh run, or the checkpoint and
iteration it resumed).
"""

from __future__ import annotations

import datetime
import importlib.metadata
import os
import platform
import socket
import subprocess
import sys
from pathlib import Path
from typing import Any

import equievo

#: Distributions whose versions each run records (absent ones are recorded as ``None``).
PACKAGES: tuple[str, ...] = (
    "equievo",
    "torch",
    "torchrl",
    "tensordict",
    "mujoco",
    "dm-control",
    "numpy",
    "hydra-core",
    "omegaconf",
    "ray",
    "wandb",
)
#: Seconds a git query may take before the commit is recorded as unknown.
GIT_TIMEOUT_S = 10.0


def package_versions(packages: tuple[str, ...] = PACKAGES) -> dict[str, str | None]:
    """``{distribution: version or None}`` of ``packages``, plus ``python``."""
    versions: dict[str, str | None] = {"python": platform.python_version()}
    for name in packages:
        try:
            versions[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            versions[name] = None
    return versions


def _git(tree: Path, *args: str) -> str | None:
    try:
        done = subprocess.run(
            ["git", "-C", str(tree), *args], capture_output=True, text=True, timeout=GIT_TIMEOUT_S, check=False
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return done.stdout.strip() if done.returncode == 0 else None


def git_state(tree: str | os.PathLike | None = None) -> dict[str, Any]:
    """``{"commit": hash or None, "dirty": bool or None}`` of the git tree holding ``tree``
    (default: the imported ``equievo`` package)."""
    tree = Path(tree) if tree is not None else Path(equievo.__file__).resolve().parent
    commit = _git(tree, "rev-parse", "HEAD")
    if commit is None:
        return {"commit": None, "dirty": None}
    status = _git(tree, "status", "--porcelain", "--untracked-files=no")
    return {"commit": commit, "dirty": None if status is None else bool(status)}


def invocation_record(resumed_from: str = "", iteration: int = 0) -> dict[str, Any]:
    """This invocation: time, command line, host, pid, git state, package versions.

    Args:
        resumed_from: the checkpoint it resumed (``""`` for a fresh start).
        iteration: the iteration it starts from.
    """
    return {
        "started": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "command": [sys.executable, *sys.argv],
        "cwd": os.getcwd(),
        "host": socket.gethostname(),
        "pid": os.getpid(),
        "resumed_from": resumed_from,
        "start_iteration": int(iteration),
        "git": git_state(),
        "packages": package_versions(),
    }
