"""Smoke test of the training-throughput benchmark (figures come from full runs, not tests)."""

import importlib.util
import math
from pathlib import Path


def test_train_throughput_quick():
    path = Path(__file__).resolve().parents[2] / "benchmarks" / "train_throughput.py"
    spec = importlib.util.spec_from_file_location("train_throughput", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    results = module.main(["--quick", "--methods", "plain", "equievo"])
    for method in ("plain", "equievo"):
        assert results[method]["collect_fps"] > 0 and math.isfinite(results[method]["iteration_s"])
    assert results["raw_fps"]["control_steps_per_s"] > 0
