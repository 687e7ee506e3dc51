"""``--help`` of the key=value scripts lists every accepted key with its help; unknown keys are refused."""

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SCRIPTS = ["evaluate", "experiments", "tournament", "plot", "summarize", "figures"]


@pytest.mark.parametrize("script", SCRIPTS)
def test_help_lists_every_key_with_its_help(script):
    module = __import__(script)
    done = subprocess.run([sys.executable, str(ROOT / "examples" / f"{script}.py"), "--help"], cwd=ROOT,
                          capture_output=True, text=True, timeout=300,
                          env={**__import__("os").environ, "PYTHONPATH": str(ROOT)})
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert lines[0].startswith(f"usage: {script}.py")
    for key, (default, help_) in module.ARGUMENTS.items():
        assert any(line.startswith(f"  {key}={default}") and line.rstrip().endswith(help_) for line in lines), key


@pytest.mark.parametrize("script", ["evaluate", "tournament"])
def test_an_unknown_key_is_refused_naming_it(script):
    module = __import__(script)
    parse = module.parse if script == "evaluate" else module.parse_args
    with pytest.raises(SystemExit, match=r"unknown argument 'bogus=1'.*--help lists them"):
        parse(["bogus=1"])
