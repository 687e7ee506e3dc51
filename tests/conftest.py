"""Test-session set-up: headless MuJoCo rendering unless the caller chose a backend.

Several test modules import ``mujoco`` before ``equievo``; MuJoCo reads ``MUJOCO_GL``
at its first import, so the default is set here, before any test module is collected.
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
