"""The package layout: networks and losses import without MuJoCo or any env module."""

from __future__ import annotations

import subprocess
import sys

import pytest


def _run(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize("package", ["equievo.modules", "equievo.objectives", "equievo.utils", "equievo.episode", "equievo.testing"])
def test_imports_without_mujoco(package):
    # sys.modules["mujoco"] = None makes every `import mujoco` raise ImportError, so this
    # fails if `package` (or anything it imports from equievo) needs MuJoCo.
    code = (
        "import sys; sys.modules['mujoco'] = None\n"
        f"import {package}\n"
        "loaded = sorted(m for m in sys.modules if m.startswith('equievo.envs'))\n"
        "assert not loaded, loaded\n"
    )
    result = _run(code)
    assert result.returncode == 0, result.stderr


def test_blocked_mujoco_is_detected():
    # negative control: the env package's modules do need MuJoCo
    result = _run("import sys; sys.modules['mujoco'] = None\nfrom equievo.envs import AntNavigation\n")
    assert result.returncode != 0
    assert "mujoco" in result.stderr


def test_envs_package_init_is_lazy():
    code = (
        "import sys\n"
        "from equievo.envs import Morphology\n"
        "assert 'equievo.envs.scene.physics' not in sys.modules\n"
        "assert 'equievo.envs.tasks.sumo.env' not in sys.modules\n"
        "import equievo.envs as envs\n"
        "assert set(envs.__all__) <= set(dir(envs))\n"
        "for name in envs.__all__: getattr(envs, name)\n"
    )
    result = _run(code)
    assert result.returncode == 0, result.stderr


def test_unknown_envs_attribute_names_it():
    import equievo.envs

    with pytest.raises(AttributeError, match="NoSuchEnv"):
        equievo.envs.NoSuchEnv  # noqa: B018


def test_mujoco_gl_default_set_before_torchrl_imports_mujoco():
    code = "import os; os.environ.pop('MUJOCO_GL', None)\nimport equievo.modules\nprint(os.environ['MUJOCO_GL'])\n"
    result = _run(code)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "egl"
