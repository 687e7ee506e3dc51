"""equievo: TorchRL components for subequivariant morphology-behaviour co-evolution.

Importing ``equievo`` sets the default ``MUJOCO_GL=egl`` (headless rendering, SPEC §1)
when the variable is unset. It must happen here, not in ``equievo.envs``: MuJoCo picks
its OpenGL backend when ``mujoco`` is first imported, and TorchRL's own
``torchrl.modules`` / ``torchrl.envs`` import ``mujoco`` (TorchRL 0.14 probes for
``mujoco.mjx``), so ``import equievo.modules`` loads MuJoCo before any equievo env
module runs. Nothing else heavy is imported here or by ``equievo.envs``' package init.
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")

from equievo import keys  # noqa: E402  (after the MUJOCO_GL default)
from equievo.episode import EndReason, Stage  # noqa: E402

__version__ = "0.1.0"

__all__ = ["EndReason", "Stage", "keys", "__version__"]
