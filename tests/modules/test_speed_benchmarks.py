"""Smoke test of the profile of the equievo networks (a tiny real run; no timings checked)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

BENCHMARKS = Path(__file__).resolve().parents[2] / "benchmarks"


def test_profile_update_quick(capsys):
    spec = importlib.util.spec_from_file_location("profile_update", BENCHMARKS / "profile_update.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    res = module.main(["--quick", "--rows", "3"])
    assert {"step", "actor_lrf", "critic_lrf", "other", "policy", "policy_lrf"} <= set(res)
    out = capsys.readouterr().out
    assert "PPO step (fwd + bwd): top 3 operators" in out
    assert "policy call" in out


def test_roofline_quick(capsys):
    spec = importlib.util.spec_from_file_location("roofline", BENCHMARKS / "roofline.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    res = module.main(["--quick", "--threads", "1"])
    assert set(res) == {"equievo", "plain"}
    for figures in res.values():
        assert figures["step_gflop"] > 0 and figures["policy_gflop"] > 0 and figures["peak@1"] > 0
        assert 0 < figures["step_fraction@1"]
    assert res["equievo"]["step_gflop"] > res["plain"]["step_gflop"]  # the method's extra arithmetic is counted
    assert "of peak" in capsys.readouterr().out
