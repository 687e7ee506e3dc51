"""Smoke test: the policy benchmark runs end to end on tiny sizes."""

from __future__ import annotations

import importlib.util
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[2] / "benchmarks" / "policy_throughput.py"


def test_policy_throughput_quick():
    spec = importlib.util.spec_from_file_location("policy_throughput", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    results = module.main(["--quick"])
    assert results["plain"]["actor_fwd_ratio"] == 1.0
    assert set(results) >= {"plain", "equievo"} and all(r["train_step"] > 0 for r in results.values())
