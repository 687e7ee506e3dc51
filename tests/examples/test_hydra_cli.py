"""The Hydra command line of the real scripts: a ``--multirun`` sweep over seeds and methods,
``resume=`` through ``@hydra.main``, Hydra's errors, and no stray Hydra output.

Each test runs ``examples/train.py`` in a subprocess from an empty working directory on
the tiny preset with 5-step episodes and one iteration per run.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from equievo.utils.checkpoint import load_checkpoint

ROOT = Path(__file__).resolve().parents[2]
TINY = ["preset=tiny", "collector.num_threads=1", "collector.iterations=1", "task.max_control_steps=5"]


def run_script(args: list[str], cwd: Path, script: str = "train.py") -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(ROOT), MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    return subprocess.run(
        [sys.executable, str(ROOT / "examples" / script), *args],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    cwd, out = tmp_path_factory.mktemp("cwd"), tmp_path_factory.mktemp("sweep")
    done = run_script(["--multirun", "seed=0,1", "method=plain,evo", *TINY, f"logging.output_dir={out}"], cwd)
    assert done.returncode == 0, done.stderr[-3000:]
    return cwd, out


def test_multirun_sweeps_seeds_and_methods(sweep):
    cwd, out = sweep
    runs = sorted(p.name for p in out.iterdir() if p.is_dir())
    assert runs == [f"ant_navigation_{m}_seed{s}" for m in ("evo", "plain") for s in (0, 1)]
    for name in runs:
        config = load_checkpoint(out / name / "checkpoints" / "last.pt")["config"]
        assert config["logging"]["output_dir"] == str(out)
        assert f"ant_navigation_{config['method']['name']}_seed{config['seed']}" == name
        assert config["method"]["evolve"] == (config["method"]["name"] == "evo")
        assert json.loads((out / name / "eval.json").read_text())["iteration"] == 1
    assert (out / "multirun.yaml").exists()  # Hydra's record of the sweep, beside the runs


def test_hydra_leaves_the_working_directory_alone(sweep):
    cwd, _ = sweep
    assert list(cwd.iterdir()) == []  # no outputs/, multirun/, .hydra/ or <job>.log


def test_resume_through_the_command_line(sweep, tmp_path):
    _, out = sweep
    last = out / "ant_navigation_plain_seed1" / "checkpoints" / "last.pt"
    done = run_script([f"resume={last}", "collector.iterations=2", f"logging.output_dir={tmp_path}"], tmp_path)
    assert done.returncode == 0, done.stderr[-3000:]
    resumed = load_checkpoint(tmp_path / "ant_navigation_plain_seed1" / "checkpoints" / "last.pt")
    assert resumed["iteration"] == 2 and resumed["frames"] == 2 * 64
    assert resumed["config"]["resume"] == str(last) and resumed["config"]["task"]["max_control_steps"] == 5
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ant_navigation_plain_seed1"]


@pytest.mark.parametrize(
    "args, message",
    [
        (["task=cartpole"], "Available options in 'task'"),
        (["task.goal_radius=nan"], "task.goal_radius: expected a finite number > 0, got nan"),
        (["task=ants_sumo", "task.goal_radius=0.3"], "task.goal_radius: task 'ants_sumo' has no such field"),
    ],
)
def test_command_line_errors_name_the_choice_or_key(args, message, tmp_path):
    done = run_script([*args, f"logging.output_dir={tmp_path}"], tmp_path)
    assert done.returncode != 0 and message in done.stderr + done.stdout
    assert list(tmp_path.iterdir()) == []
