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


def test_policy_throughput_quick_with_padding():
    spec = importlib.util.spec_from_file_location("policy_throughput", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    gen_batch = module.pad_graph(module.random_graph_batch(2, 3, module.S, module.C, module.A, min_nodes=3), 3, 8)
    assert gen_batch.get(module.keys.NODE_MASK).shape == (2, 8) and gen_batch.get(module.keys.GOAL).shape == (2, 3)
    assert (gen_batch.get(module.keys.PARENT)[:, 3:] == -1).all()
    results = module.main(["--quick", "--real-nodes", "5"])
    assert all(r["train_step"] > 0 for r in results.values())
