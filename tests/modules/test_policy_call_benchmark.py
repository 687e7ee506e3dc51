"""Smoke test: ``benchmarks/policy_call.py`` runs end to end on tiny sizes and restores what it switches."""

from __future__ import annotations

import importlib.util
from pathlib import Path

from equievo.modules import native

SCRIPT = Path(__file__).resolve().parents[2] / "benchmarks" / "policy_call.py"


def test_policy_call_quick(capsys):
    spec = importlib.util.spec_from_file_location("policy_call", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    kernel = native.orthonormal_frame
    results = module.main(["--quick", "--collect-rounds", "1"])
    out = capsys.readouterr().out
    calls, fps = results["calls@2"], results["collect@2"]
    assert set(calls["times"]) == {*module.VARIANTS, "plain"} and set(fps) == {*module.VARIANTS, "plain"}
    assert calls["diff"] == 0.0  # every fast path: the same outputs from the same seed
    assert all(t["wall_ms"] > 0 and t["cpu_ms"] > 0 for t in calls["times"].values())
    assert "policy call, B=2" in out and "collection, B=2 x T=10" in out
    assert native.orthonormal_frame is kernel  # the fast variant is what the benchmark leaves behind
