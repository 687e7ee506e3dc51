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
    done = subprocess.run(
        [sys.executable, str(ROOT / "examples" / f"{script}.py"), "--help"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
        env={**__import__("os").environ, "PYTHONPATH": str(ROOT)},
    )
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


def test_train_help_lists_every_config_field_with_its_docstring_help():
    from equievo.configs.help import field_help

    done = subprocess.run(
        [sys.executable, str(ROOT / "examples" / "train.py"), "--help"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
        env={**__import__("os").environ, "PYTHONPATH": str(ROOT)},
    )
    assert done.returncode == 0, done.stderr
    text = done.stdout
    assert "== Configuration groups ==" in text and "preset: paper, quick, standard, tiny" in text
    rows = field_help()
    assert len(rows) > 60 and all(help_ for _, _, _, help_ in rows), [k for k, _, _, h in rows if not h]
    lines = text.splitlines()
    for key, default, _rules, help_ in rows:
        at = next((i for i, line in enumerate(lines) if line.startswith(f"  {key}={default}")), None)
        assert at is not None, key
        assert " ".join(line.strip() for line in lines[at + 1 : at + 4]).startswith(help_.split(" ")[0]), key
    # e.g. the docstring of PPOConfig's clip_epsilon, with its declared range
    assert "  ppo.clip_epsilon=0.2  (> 0)" in lines and lines[lines.index("  ppo.clip_epsilon=0.2  (> 0)") + 1].strip()


def test_setting_help_overrides_the_docstring():
    import dataclasses

    from equievo.configs.fields import setting
    from equievo.configs.help import docstring_attributes, field_help

    @dataclasses.dataclass
    class Section:
        """A section.

        Attributes:
            a: from the docstring,
                over two lines.
            b: not shown.
        """

        a: int = setting(1, ge=0)
        b: float = setting(0.5, help="from setting(help=...)")

    assert docstring_attributes(Section) == {"a": "from the docstring, over two lines.", "b": "not shown."}
    assert field_help(Section(), "s") == [
        ("s.a", "1", ">= 0", "from the docstring, over two lines."),
        ("s.b", "0.5", "", "from setting(help=...)"),
    ]
