"""A disk that fills up: a small tmpfs this module mounts (root only; skipped with the
reason otherwise). Every case must give a named ``DiskFullError``, leave the last good
checkpoint intact and leave nothing half-written, neither as ``last.pt`` nor as a
temporary file."""

from __future__ import annotations

import errno
import json
import os
import shutil
import subprocess
from pathlib import Path

import pytest
import torch
import train  # noqa: E402  (examples/, see conftest.py)

from equievo import run_dir as rd
from equievo.configs import make_config
from equievo.utils.atomic import TMP_SUFFIX, DiskFullError, atomic_write_text
from equievo.utils.checkpoint import load_checkpoint, save_checkpoint

PLAIN = ["preset=tiny", "method=plain", "collector.num_threads=1"]
#: The tmpfs's size: room for a tiny run's first checkpoints and logs.
SIZE = "16m"


@pytest.fixture
def disk(tmp_path):
    """A 16 MiB tmpfs mounted at ``tmp_path / "disk"``, unmounted afterwards."""
    mount = tmp_path / "disk"
    mount.mkdir()
    if shutil.which("mount") is None:
        pytest.skip("no mount command to create a size-capped tmpfs")
    done = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={SIZE}", "tmpfs", str(mount)], capture_output=True, text=True
    )
    if done.returncode != 0:
        pytest.skip(f"cannot mount a size-capped tmpfs here: {done.stderr.strip() or done.returncode}")
    try:
        yield mount
    finally:
        subprocess.run(["umount", "-l", str(mount)], check=False)


def fill(path: Path, leave: int) -> Path:
    """Fills the file system of ``path`` until ``leave`` bytes are free (a ballast file)."""
    ballast = path / "ballast"
    free = shutil.disk_usage(path).free
    with ballast.open("wb") as f:
        remaining = max(free - leave, 0)
        chunk = b"\0" * (1 << 16)
        while remaining > 0:
            try:
                remaining -= f.write(chunk[: min(len(chunk), remaining)])
                f.flush()
            except OSError as error:
                assert error.errno == errno.ENOSPC
                break
    return ballast


def no_temporaries(directory: Path) -> bool:
    return not [p for p in directory.rglob(f"*{TMP_SUFFIX}")]


def test_a_checkpoint_on_a_full_disk_is_named_and_the_previous_one_kept(disk):
    path = disk / "checkpoints" / "last.pt"
    save_checkpoint(path, {"iteration": 1, "w": torch.zeros(10)})
    good = path.read_bytes()
    fill(disk, leave=16 * 1024)
    with pytest.raises(DiskFullError) as info:
        save_checkpoint(path, {"iteration": 2, "w": torch.zeros(200_000)})
    message = str(info.value)
    assert info.value.errno == errno.ENOSPC and str(path) in message and "disk is full" in message
    assert "needed" in message and "bytes free" in message and "intact" in message
    assert path.read_bytes() == good and load_checkpoint(path)["iteration"] == 1
    assert no_temporaries(disk)


def test_a_log_write_on_a_full_disk_names_the_run_and_its_last_good_checkpoint(disk):
    cfg = make_config([*PLAIN, f"logging.output_dir={disk}"])
    with rd.open_run(cfg) as run:
        save_checkpoint(run / "checkpoints" / "last.pt", {"iteration": 3, "w": torch.zeros(4)})
    ballast = fill(disk, leave=64 * 1024)  # the run's metadata fits, 1 MB of log rows does not
    with pytest.raises(DiskFullError) as info:
        with rd.open_run(cfg, checkpoint={"iteration": 3}) as run:
            with (run / "row.csv").open("a") as f:
                f.write("1,0.5\n" * 200_000)
    message = str(info.value)
    assert info.value.errno == errno.ENOSPC and str(run) in message and "disk is full" in message
    assert "last.pt (iteration 3) is intact" in message and "resume=auto" in message
    assert load_checkpoint(run / "checkpoints" / "last.pt")["iteration"] == 3
    assert no_temporaries(disk)
    ballast.unlink()


def test_a_full_disk_at_the_start_of_a_run_is_named(disk):
    cfg = make_config([*PLAIN, f"logging.output_dir={disk}"])
    fill(disk, leave=0)
    with pytest.raises(DiskFullError, match=r"(run lock|run metadata) .*disk is full"):
        with rd.open_run(cfg):
            pass
    assert no_temporaries(disk) and not (disk / cfg.run_name / "metadata.json").exists()


def test_a_training_run_on_a_filling_disk_stops_with_a_named_error_and_resumes(disk, tmp_path):
    argv = [*PLAIN, f"logging.output_dir={disk}", "collector.iterations=4"]
    train.main([*argv, "chunk=2"])
    run = disk / make_config(argv).run_name
    last = run / "checkpoints" / "last.pt"
    good = last.read_bytes()
    ballast = fill(disk, leave=48 * 1024)  # the metadata and log rows fit, a checkpoint does not
    with pytest.raises(DiskFullError) as info:
        train.main([*argv, "resume=auto"])
    assert "disk is full" in str(info.value) and str(run) in str(info.value)
    assert last.read_bytes() == good and load_checkpoint(last)["iteration"] == 2
    assert no_temporaries(disk)
    # space freed: resume=auto finishes the run, equal to one that never hit the full disk
    ballast.unlink()
    result = train.main([*argv, "resume=auto"])
    assert result["eval"]["iteration"] == 4
    straight = train.main([*PLAIN, f"logging.output_dir={tmp_path}", "collector.iterations=4"])
    ref = load_checkpoint(Path(straight["run_dir"]) / "checkpoints" / "last.pt")
    got = load_checkpoint(last)
    for key, value in ref["actor"].items():
        assert torch.equal(got["actor"][key], value), key
    rows = (run / "scalars" / "loss" / "loss_objective.csv").read_text()
    assert rows == (Path(straight["run_dir"]) / "scalars" / "loss" / "loss_objective.csv").read_text()
    assert json.loads((run / "eval.json").read_text())["return_mean"] == straight["eval"]["return_mean"]


def test_atomic_text_on_a_full_disk_leaves_the_old_file(disk):
    target = disk / "eval.json"
    atomic_write_text(target, "{}")
    fill(disk, leave=0)
    with pytest.raises(DiskFullError, match="eval.json"):
        atomic_write_text(target, "x" * 100_000)
    assert target.read_text() == "{}" and no_temporaries(disk)
    assert os.path.getsize(target) == 2
