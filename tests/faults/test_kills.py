"""SIGKILL a real training run (tiny preset, no design stages) at 20 moments, some inside a
checkpoint write: ``resume=auto`` must continue it each time, no checkpoint may ever be
unreadable, and the final weights, optimiser states, loss logs and evaluation must equal
an uninterrupted run's bitwise. One subprocess runs ``benchmarks/fault_soak.py``, which
forks every attempt (the interpreter and imports are paid once)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
KILLS = 20


@pytest.mark.slow  # 21 forked attempts and a reference run: ~1.5-3.5 min on the shared 2-core machine
def test_twenty_kills_resume_to_the_uninterrupted_run_bitwise(tmp_path):
    done = subprocess.run(
        [
            sys.executable,
            str(ROOT / "benchmarks" / "fault_soak.py"),
            f"kills={KILLS}",
            "iterations=8",
            "method=plain",
            "delay=0.05",
            "seed=0",
            f"out={tmp_path}",
        ],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=1800,
    )
    assert done.returncode == 0, done.stderr[-4000:]
    summary = json.loads(done.stdout[done.stdout.index("{") :])
    print(json.dumps(summary))  # the figures, in the test log
    assert summary["problems"] == [] and summary["unreadable_checkpoints"] == 0
    assert summary["kills_tried"] == KILLS
    assert summary["kills_landed"] >= KILLS - 2  # a random moment may fall after a short attempt's end
    assert summary["kills_in_write"] >= 1 and summary["kills_random"] >= 1
    assert summary["resumed"] >= 1 and summary["finished"]
    assert summary["bitwise_equal"], summary["differences"]
