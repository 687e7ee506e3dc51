"""Kill a real training run at random moments and check that ``resume=auto`` makes it whole.

One process imports the training script once, then ``fork``\\ s each attempt (so a kill
costs no interpreter start): first an uninterrupted reference run, then the same run in
another directory, each attempt started with ``resume=auto`` and ``SIGKILL``\\ ed

- at a random moment (uniform over an attempt's start-up and first three iterations, as
  timed on the reference run), or
- inside a checkpoint write: every atomic write sleeps halfway through its temporary file
  (``EQUIEVO_TEST_WRITE_DELAY``), and the kill is sent when one appears in
  ``checkpoints/``,

until ``kills`` kills were sent; then it runs to its end. After every kill each file in
``checkpoints/`` must load (``load_checkpoint``: CRC-checked, weights_only) and no
temporary file may stand as ``last.pt``; at the end the killed run's final checkpoint
(actor, critic, optimisers, iteration, frames) must equal the reference's bitwise, its
loss, training and evaluation CSV logs byte for byte, and its evaluation the reference's.

Run it as::

    python benchmarks/fault_soak.py                      # 20 kills, tiny preset, EquiEvo, 12 iterations
    python benchmarks/fault_soak.py kills=200 iterations=60 seed=3 out=/tmp/soak
    python benchmarks/fault_soak.py method=plain         # what tests/faults runs (no design stages: faster)

It prints one JSON summary (kills tried / landed / inside a write, resumes, unreadable
checkpoints, lock take-overs, bitwise equality, wall time); ``tests/faults`` runs it
small and asserts on the summary.
"""

from __future__ import annotations

import json
import os
import random
import signal
import sys
import tempfile
import time
import traceback
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "examples"))
sys.path.insert(0, str(ROOT))

import torch  # noqa: E402
import train  # noqa: E402

from equievo.configs import make_config  # noqa: E402
from equievo.utils.atomic import TMP_SUFFIX, WRITE_DELAY_ENV  # noqa: E402
from equievo.utils.checkpoint import load_checkpoint  # noqa: E402

#: The run every attempt trains (tiny preset, a checkpoint every iteration).
BASE = [
    "preset=tiny",
    "collector.num_threads=1",
    "collector.torch_threads=1",
    "ppo.update_threads=1",
    "logging.checkpoint_every=1",
    "logging.progress_bar=false",
]
#: Result keys of the final evaluation that measure time, not the policy.
TIMING_KEYS = ("time", "fps", "seconds", "wall")


def _child(argv: list[str], log_path: Path, delay: float) -> None:
    """The forked attempt: train, then leave without running the parent's exit handlers."""
    code = 0
    try:
        fd = os.open(log_path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        os.dup2(fd, 1)
        os.dup2(fd, 2)
        os.environ[WRITE_DELAY_ENV] = str(delay)
        import logging

        logging.basicConfig(
            level=logging.INFO, stream=sys.stderr, force=True, format="%(asctime)s %(name)s %(levelname)s %(message)s"
        )
        train.main(argv)
    except BaseException:  # noqa: BLE001  (the parent reads the log)
        traceback.print_exc()
        code = 1
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)


def _spawn(argv: list[str], log_path: Path, delay: float) -> int:
    pid = os.fork()
    if pid == 0:
        _child(argv, log_path, delay)
    return pid


#: Exit codes of children reaped by :func:`_alive` (a reaped child cannot be waited for again).
_REAPED: dict[int, int] = {}


def _wait(pid: int) -> int:
    if pid in _REAPED:
        return _REAPED.pop(pid)
    _, status = os.waitpid(pid, 0)
    return os.waitstatus_to_exitcode(status)


def _alive(pid: int) -> bool:
    if pid in _REAPED:
        return False
    done, status = os.waitpid(pid, os.WNOHANG)
    if done == 0:
        return True
    _REAPED[pid] = os.waitstatus_to_exitcode(status)
    return False


def _tail(path: Path, lines: int = 6) -> str:
    """The last lines of an attempt's log (why it failed), for the summary."""
    if not path.is_file():
        return "(no log)"
    return " | ".join(path.read_text(errors="replace").strip().splitlines()[-lines:])


def check_checkpoints(run_dir: Path) -> tuple[int, list[str]]:
    """``(readable checkpoints, problems)``: every ``*.pt`` must load; a temporary file
    may exist (a killed write), never under a checkpoint's name."""
    problems, readable = [], 0
    for path in sorted((run_dir / "checkpoints").glob("*.pt")):
        try:
            load_checkpoint(path, required=("actor", "critic", "optimizers", "iteration", "config"))
            readable += 1
        except Exception as error:  # noqa: BLE001  (reported, counted)
            problems.append(f"{path.name}: {error}")
    return readable, problems


def _equal(a, b, where: str = "") -> list[str]:
    if isinstance(a, torch.Tensor):
        ok = isinstance(b, torch.Tensor) and a.dtype == b.dtype and a.shape == b.shape and torch.equal(a, b)
        return [] if ok else [where]
    if isinstance(a, dict):
        if not isinstance(b, dict) or set(a) != set(b):
            return [where + " (keys)"]
        return [d for k in a for d in _equal(a[k], b[k], f"{where}.{k}")]
    if isinstance(a, (list, tuple)):
        if not isinstance(b, (list, tuple)) or len(a) != len(b):
            return [where + " (length)"]
        return [d for i, (x, y) in enumerate(zip(a, b, strict=True)) for d in _equal(x, y, f"{where}[{i}]")]
    return [] if a == b else [where]


def compare_runs(reference: Path, killed: Path) -> list[str]:
    """Where the killed run's final state differs from the reference's (empty: bitwise equal)."""
    diffs = []
    ref = load_checkpoint(reference / "checkpoints" / "last.pt")
    got = load_checkpoint(killed / "checkpoints" / "last.pt")
    for key in ("actor", "critic", "optimizers", "iteration", "frames"):
        diffs += _equal(ref[key], got[key], key)
    for csv in sorted((reference / "scalars").rglob("*.csv")):
        rel = csv.relative_to(reference)
        if rel.parts[1] in ("loss", "train", "eval") and not any(t in rel.name for t in TIMING_KEYS):
            other = killed / rel
            if not other.is_file() or other.read_bytes() != csv.read_bytes():
                diffs.append(str(rel))
    ref_eval = json.loads((reference / "eval.json").read_text())
    got_eval = json.loads((killed / "eval.json").read_text())
    for key, value in ref_eval.items():
        if not any(t in key for t in TIMING_KEYS) and got_eval.get(key) != value:
            diffs.append(f"eval.json[{key}]")
    return diffs


def soak(
    out: Path,
    kills: int = 20,
    iterations: int = 12,
    seed: int = 0,
    delay: float = 0.1,
    in_write_share: float = 0.4,
    method: str = "equievo",
    max_attempts: int | None = None,
) -> dict:
    """Runs the reference, then the killed run; returns the summary (see the module docstring)."""
    t0 = time.perf_counter()
    rng = random.Random(seed)
    ref_out, run_out = out / "reference", out / "killed"
    argv = [*BASE, f"method={method}", f"collector.iterations={iterations}"]
    run_name = make_config(argv).run_name
    ref_dir, run_dir = ref_out / run_name, run_out / run_name
    logs = out / "logs"
    logs.mkdir(parents=True, exist_ok=True)

    t_ref, wall_ref = time.perf_counter(), time.time()
    code = _wait(_spawn([*argv, f"logging.output_dir={ref_out}"], logs / "reference.log", 0.0))
    reference_s = time.perf_counter() - t_ref
    if code != 0:
        raise RuntimeError(f"the reference run failed (exit {code}); see {logs / 'reference.log'}")
    # A random kill lands in an attempt's start-up or its first three iterations (measured on
    # the reference: the time to its first checkpoint, then per iteration).
    first = (ref_dir / "checkpoints" / "iter_0001.pt").stat().st_mtime - wall_ref
    final = (ref_dir / "checkpoints" / f"iter_{iterations:04d}.pt").stat().st_mtime - wall_ref
    per_iteration = (final - first) / max(iterations - 1, 1)
    span = max(0.5, first + 3 * per_iteration)

    summary = {
        "kills_tried": 0,
        "kills_landed": 0,
        "kills_in_write": 0,
        "kills_random": 0,
        "attempts": 0,
        "resumed": 0,
        "unreadable_checkpoints": 0,
        "problems": [],
        "lock_takeovers": 0,
        "temporaries_left_by_kills": 0,
        "reference_s": round(reference_s, 2),
        "kill_span_s": round(span, 2),
    }
    max_attempts = max_attempts or 4 * kills + 10
    finished = False
    while summary["attempts"] < max_attempts:
        attempt = summary["attempts"]
        summary["attempts"] += 1
        log_path = logs / f"attempt_{attempt:03d}.log"
        had_checkpoint = (run_dir / "checkpoints" / "last.pt").is_file()
        pid = _spawn([*argv, f"logging.output_dir={run_out}", "resume=auto"], log_path, delay)
        summary["resumed"] += int(had_checkpoint)
        if summary["kills_tried"] < kills:
            summary["kills_tried"] += 1
            in_write = rng.random() < in_write_share
            nth_write = rng.randint(1, 3)  # inside this attempt's 1st, 2nd or 3rd checkpoint write
            deadline = time.perf_counter() + (4 * reference_s if in_write else rng.uniform(0.0, span))
            landed, writes = False, set()
            while _alive(pid):
                if in_write:
                    writes.update(p.name for p in (run_dir / "checkpoints").glob(f".*{TMP_SUFFIX}"))
                if in_write and len(writes) >= nth_write or not in_write and time.perf_counter() >= deadline:
                    os.kill(pid, signal.SIGKILL)
                    landed = True
                    break
                if time.perf_counter() >= deadline:
                    break
                time.sleep(0.002)
            code = _wait(pid)
            if landed and code == -signal.SIGKILL:
                summary["kills_landed"] += 1
                summary["kills_in_write" if in_write else "kills_random"] += 1
                summary["temporaries_left_by_kills"] += len(list((run_dir / "checkpoints").glob(f".*{TMP_SUFFIX}")))
            elif code not in (0, -signal.SIGKILL):
                summary["problems"].append(f"attempt {attempt}: exit {code}: {_tail(log_path)}")
                break
        else:
            code = _wait(pid)
            if code != 0:
                summary["problems"].append(f"attempt {attempt}: exit {code}: {_tail(log_path)}")
                break
        # an attempt killed right after the fork has no log
        if log_path.is_file() and "took over the lock" in log_path.read_text(errors="replace"):
            summary["lock_takeovers"] += 1
        _, problems = check_checkpoints(run_dir) if run_dir.is_dir() else (0, [])
        summary["unreadable_checkpoints"] += len(problems)
        summary["problems"] += [f"attempt {attempt}: {p}" for p in problems]
        if code == 0 and (run_dir / "eval.json").is_file():
            finished = True  # fewer kills than asked if the run ended first (more iterations=)
            break
    summary["finished"] = finished
    diffs = compare_runs(ref_dir, run_dir) if finished else ["the killed run did not finish"]
    summary["bitwise_equal"] = not diffs
    summary["differences"] = diffs[:20]
    summary["wall_s"] = round(time.perf_counter() - t0, 2)
    return summary


def main(argv: list[str] | None = None) -> dict:
    """``key=value`` arguments: ``kills``, ``iterations``, ``seed``, ``delay``, ``in_write_share``,
    ``method`` (the trained method, default ``equievo``: design stages and all), ``out``."""
    args = dict(a.split("=", 1) for a in (sys.argv[1:] if argv is None else argv))
    out = Path(args.pop("out", "") or tempfile.mkdtemp(prefix="equievo_soak_"))
    kinds = {"kills": int, "iterations": int, "seed": int, "delay": float, "in_write_share": float, "method": str}
    unknown = set(args) - set(kinds)
    if unknown:
        raise SystemExit(f"unknown arguments {sorted(unknown)}, expected {sorted(kinds)} and out")
    summary = soak(out, **{k: kinds[k](v) for k, v in args.items()})
    summary["out"] = str(out)
    print(json.dumps(summary, indent=2))
    return summary


if __name__ == "__main__":
    main()
