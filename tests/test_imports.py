"""The package layout: networks and losses import without MuJoCo or any env module; no deferred imports."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "equievo"
#: Every import inside a function of ``equievo/``, each with its reason in a comment beside it:
#: ray is optional (the ray extra), the torchrl module is private, matplotlib's backend is set
#: just before pyplot is imported. An import deferred only to dodge an import circle is not one.
DEFERRED_IMPORTS = {
    ("collectors.py", "ray"),
    ("collectors.py", "ray.exceptions"),
    ("collectors.py", "torchrl.weight_update"),
    ("tournament.py", "matplotlib"),
    ("tournament.py", "matplotlib.pyplot"),
}


def _function_imports(root: Path) -> set[tuple[str, str]]:
    """``(file relative to root, module)`` of every import statement inside a function."""
    found = set()
    for path in sorted(root.rglob("*.py")):
        for function in ast.walk(ast.parse(path.read_text())):
            if not isinstance(function, (ast.FunctionDef, ast.AsyncFunctionDef)):
                continue
            for node in ast.walk(function):
                if isinstance(node, ast.Import):
                    found |= {(path.relative_to(root).as_posix(), alias.name) for alias in node.names}
                elif isinstance(node, ast.ImportFrom):
                    found.add((path.relative_to(root).as_posix(), "." * node.level + (node.module or "")))
    return found


def test_function_level_imports_are_only_the_listed_ones():
    assert _function_imports(PACKAGE) == DEFERRED_IMPORTS


def test_a_new_function_level_import_is_found(tmp_path):
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "m.py").write_text(
        "import os\n\n\nclass A:\n    def f(self):\n        from equievo import keys\n"
    )
    assert _function_imports(tmp_path) == {("sub/m.py", "equievo")}  # the module-level import is not one


def _run(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize(
    "package", ["equievo.modules", "equievo.objectives", "equievo.utils", "equievo.episode", "equievo.testing"]
)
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


#: Package -> the equievo packages and top-floor modules it must not import (docs/design.md, Layout).
_TOP_FLOOR = {"collectors", "evaluation", "matches", "selfplay", "tournament", "policy_loading", "run_dir", "testing"}
FORBIDDEN = {
    "utils": {"configs", "envs", "modules", "objectives", "analysis", *_TOP_FLOOR},
    "modules": {"configs", "envs", "objectives", "utils", "analysis", *_TOP_FLOOR},
    "objectives": {"configs", "envs", "utils", "analysis", *_TOP_FLOOR},
    "configs": {"modules", "objectives", "analysis", *_TOP_FLOOR},
}


def _equievo_imports(path: Path) -> set[str]:
    """The first component under ``equievo.`` of every module-level or deferred import of ``path``."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        names = [a.name for a in node.names] if isinstance(node, ast.Import) else []
        if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module] if node.module != "equievo" else [f"equievo.{a.name}" for a in node.names]
        found |= {n.split(".")[1] for n in names if n.startswith("equievo.")}
    return found


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_no_package_imports_a_floor_above_it(package):
    wrong = {
        f"{path.relative_to(PACKAGE).as_posix()} imports equievo.{name}"
        for path in sorted((PACKAGE / package).rglob("*.py"))
        for name in _equievo_imports(path) & FORBIDDEN[package]
    }
    assert not wrong, sorted(wrong)
