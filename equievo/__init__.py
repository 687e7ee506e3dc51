"""equievo: TorchRL components for subequivariant morphology-behaviour co-evolution.

Importing ``equievo`` sets the default ``MUJOCO_GL=egl`` (headless rendering, README)
when the variable is unset. It must happen here, not in ``equievo.envs``: MuJoCo picks
its OpenGL backend when ``mujoco`` is first imported, and TorchRL's own
``torchrl.modules`` / ``torchrl.envs`` import ``mujoco`` (TorchRL 0.14 probes for
``mujoco.mjx``), so ``import equievo.modules`` loads MuJoCo before any equievo env
module runs. Nothing else heavy is imported here or by ``equievo.envs``' package init:
``equievo.load_policy`` (:mod:`equievo.policy_loading`) is loaded on first access.
"""

import importlib
import os

os.environ.setdefault("MUJOCO_GL", "egl")

from equievo import keys  # noqa: E402  (after the MUJOCO_GL default)
from equievo.episode import EndReason, Stage  # noqa: E402

__version__ = "0.1.0"

#: Public names served lazily: name -> the module that defines it (imported on first access).
_LAZY = {"load_policy": "equievo.policy_loading", "LoadedPolicy": "equievo.policy_loading"}


def __getattr__(name: str):
    """``equievo.load_policy`` and ``equievo.LoadedPolicy``, imported on first access."""
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'equievo' has no attribute {name!r}; expected one of {sorted(__all__)}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))


__all__ = ["EndReason", "LoadedPolicy", "Stage", "keys", "load_policy", "__version__"]
