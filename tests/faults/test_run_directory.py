"""A run directory holds one run: the mixed-run refusal, the metadata, the lock between
two processes (and the take-over of a dead one's lock), the logs cut back to the
checkpoint a run resumes."""

from __future__ import annotations

import datetime
import json
import os
import signal
import socket
import subprocess
import time
from pathlib import Path

import pytest
import torch
import train  # noqa: E402  (examples/, see conftest.py)

from equievo import run_dir as rd
from equievo.configs import make_config
from equievo.utils.run_lock import LOCK_NAME, RunLock, RunLockedError

#: The cheapest real run: no design stages, one iteration.
PLAIN = ["preset=tiny", "method=plain", "collector.num_threads=1", "collector.iterations=1"]


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """A finished 1-iteration run, and the directory it lives in."""
    out = tmp_path_factory.mktemp("runs")
    result = train.main([*PLAIN, f"logging.output_dir={out}"])
    return out, Path(result["run_dir"])


def test_a_different_run_in_the_same_directory_is_refused_naming_both_configs(finished):
    out, run = finished
    before = {p: p.stat().st_mtime_ns for p in run.rglob("*") if p.is_file()}
    with pytest.raises(rd.MixedRunError) as info:
        train.main([*PLAIN, f"logging.output_dir={out}", "collector.iterations=3", "ppo.lr_policy=0.001"])
    message = str(info.value)
    assert str(run) in message and "metadata.json" in message  # the directory's config, by file
    assert "collector.iterations: this run 3, the directory's 1" in message
    assert "ppo.lr_policy: this run 0.001" in message
    assert "2 fields" in message
    after = {p: p.stat().st_mtime_ns for p in run.rglob("*") if p.is_file() and p.name != LOCK_NAME}
    assert after == {p: t for p, t in before.items() if p.name != LOCK_NAME}  # nothing written


def test_the_same_run_started_again_is_refused_and_resume_auto_skips_it(finished):
    out, run = finished
    with pytest.raises(rd.MixedRunError, match=r"already holds this run, finished .*resume=auto"):
        train.main([*PLAIN, f"logging.output_dir={out}"])
    assert train.main([*PLAIN, f"logging.output_dir={out}", "resume=auto"])["skipped"]


def test_each_run_records_commit_packages_command_and_time(finished):
    _, run = finished
    metadata = json.loads((run / "metadata.json").read_text())
    assert metadata["run"] == run.name
    assert metadata["config"] == json.loads((run / "config.json").read_text())
    (entry,) = metadata["invocations"]
    head = subprocess.run(
        ["git", "-C", str(Path(train.__file__).parent), "rev-parse", "HEAD"], capture_output=True, text=True
    )
    if head.returncode == 0:
        assert entry["git"]["commit"] == head.stdout.strip() and isinstance(entry["git"]["dirty"], bool)
    assert entry["packages"]["torch"] == torch.__version__
    assert entry["packages"]["torchrl"] and entry["packages"]["mujoco"] and entry["packages"]["python"]
    assert entry["command"] and entry["pid"] > 0 and entry["host"] == socket.gethostname()
    started = datetime.datetime.fromisoformat(entry["started"])
    assert abs((datetime.datetime.now(datetime.UTC) - started).total_seconds()) < 24 * 3600
    assert entry["resumed_from"] == "" and entry["start_iteration"] == 0


def test_a_resume_appends_its_invocation(tmp_path):
    train.main([*PLAIN, f"logging.output_dir={tmp_path}", "collector.iterations=2", "chunk=1"])
    run = tmp_path / make_config(PLAIN).run_name
    train.main([*PLAIN, f"logging.output_dir={tmp_path}", "collector.iterations=2", "resume=auto"])
    first, second = json.loads((run / "metadata.json").read_text())["invocations"]
    assert first["start_iteration"] == 0 and second["start_iteration"] == 1
    assert second["resumed_from"].endswith("last.pt")
    rows = (run / "scalars" / "loss" / "loss_objective.csv").read_text().splitlines()
    assert [r.split(",")[0] for r in rows] == ["1", "2"]


def _hold_lock(directory: Path) -> tuple[int, int]:
    """A second process (forked) that takes the run directory's lock and sleeps; returns
    its pid and the read end of a pipe it writes once it holds the lock."""
    read, write = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: lock, tell the parent, wait to be killed
        try:
            RunLock(directory).acquire()
            os.write(write, b"1")
            time.sleep(120)
        finally:
            os._exit(0)
    os.close(write)
    assert os.read(read, 1) == b"1"
    os.close(read)
    return pid, read


def test_a_second_process_on_the_run_directory_is_refused_naming_the_first(tmp_path):
    run = tmp_path / make_config(PLAIN).run_name
    holder, _ = _hold_lock(run)
    try:
        with pytest.raises(RunLockedError) as info:
            train.main([*PLAIN, f"logging.output_dir={tmp_path}"])
        message = str(info.value)
        assert f"pid {holder} on host {socket.gethostname()} since 20" in message and str(run) in message
        assert not (run / "metadata.json").exists() and not (run / "checkpoints").exists()
    finally:
        os.kill(holder, signal.SIGKILL)
        os.waitpid(holder, 0)
    # the holder died without releasing: its lock is taken over, the run trains
    result = train.main([*PLAIN, f"logging.output_dir={tmp_path}"])
    assert result["eval"] is not None
    assert json.loads((run / LOCK_NAME).read_text())["pid"] == os.getpid()


def test_one_process_cannot_open_one_run_twice(tmp_path):
    cfg = make_config([*PLAIN, f"logging.output_dir={tmp_path}"])
    with rd.open_run(cfg):
        with pytest.raises(RunLockedError, match="already in use by this process"):
            with rd.open_run(cfg):
                pass
    with rd.open_run(cfg):  # released on the way out
        pass


def test_logs_are_cut_back_to_the_checkpoint(tmp_path):
    csv = tmp_path / "scalars" / "loss" / "a.csv"
    csv.parent.mkdir(parents=True)
    csv.write_text("1,0.5\n2,0.25\n")
    sizes = rd.log_sizes(tmp_path)
    with csv.open("a") as f:
        f.write("3,0.125\n4,0.1")  # a row after the checkpoint, and one cut off by a kill
    other = tmp_path / "scalars" / "b.csv"
    other.write_text("3,1.0\n")  # a log first written after the checkpoint
    assert rd.rewind_logs(tmp_path, {"iteration": 2, rd.LOG_SIZES_KEY: sizes}) == [
        "scalars/b.csv",
        "scalars/loss/a.csv",
    ]
    assert csv.read_text() == "1,0.5\n2,0.25\n" and other.read_text() == ""
    # a checkpoint without the sizes: rows of later steps and a cut-off row are dropped
    csv.write_text("1,0.5\n2,0.25\n3,0.125\n4,0.1")
    rd.rewind_logs(tmp_path, {"iteration": 2})
    assert csv.read_text() == "1,0.5\n2,0.25\n"


def test_a_run_killed_while_writing_its_metadata_holds_no_run(tmp_path):
    (tmp_path / LOCK_NAME).write_text('{"pid": 1}')
    (tmp_path / ".metadata.json.k3j2.tmp").write_text('{"run": "half')  # the interrupted write
    assert rd.held_run(tmp_path) is None
    (tmp_path / "stray.txt").write_text("x")  # anything else is a run's file
    with pytest.raises(rd.MixedRunError, match=r"holds files \['stray.txt'\] but no readable config"):
        rd.held_run(tmp_path)


def test_a_run_killed_between_its_first_iteration_checkpoint_and_last_pt_restarts(tmp_path):
    argv = [*PLAIN, f"logging.output_dir={tmp_path}", "collector.iterations=2"]
    train.main([*argv, "chunk=1"])
    run = tmp_path / make_config(argv).run_name
    (run / "checkpoints" / "last.pt").unlink()  # as if killed after iter_0001.pt, before last.pt
    result = train.main([*argv, "resume=auto"])
    assert result["eval"]["iteration"] == 2
    rows = (run / "scalars" / "loss" / "loss_objective.csv").read_text().splitlines()
    assert [r.split(",")[0] for r in rows] == ["1", "2"]  # the first start's rows cut, not doubled
