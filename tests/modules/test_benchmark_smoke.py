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
    assert set(results) >= {"plain", "equievo"} and all(r["train_step"] > 0 for r in results.values())
    for metric in ("actor_fwd", "critic_fwd", "train_step"):  # ratios are to plain's time
        ratio = results["equievo"][metric] / results["plain"][metric]
        assert abs(results["equievo"][f"{metric}_ratio"] - ratio) <= 1e-9 * ratio


def test_policy_throughput_quick_with_padding():
    spec = importlib.util.spec_from_file_location("policy_throughput", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    gen_batch = module.pad_graph(module.random_graph_batch(2, 3, module.S, module.C, module.A, min_nodes=3), 3, 8)
    assert gen_batch.get(module.keys.NODE_MASK).shape == (2, 8) and gen_batch.get(module.keys.GOAL).shape == (2, 3)
    assert (gen_batch.get(module.keys.PARENT)[:, 3:] == -1).all()
    results = module.main(["--quick", "--real-nodes", "5"])
    assert all(r["train_step"] > 0 for r in results.values())


def _load(name):
    path = SCRIPT.parent / f"{name}.py"
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_train_throughput_quick_reports_every_part(capsys):
    results = _load("train_throughput").main(["--quick", "--update-threads", "1", "2"])
    out = capsys.readouterr().out
    assert "thread split: physics 2 threads, collection 1 torch thread(s), GAE + update 1 / 2" in out
    assert results["threads"] == {"physics": 2, "collect": 1, "update": [1, 2]}
    for method in ("plain", "equievo"):
        r = results[method]
        for key in ("collect_s", "gae_s@1", "update_s@1", "iteration_s@1", "gae_s@2", "update_s@2", "iteration_s"):
            assert r[key] > 0, key
        assert f"\n{method:10s}       1 " in out
    assert "equievo/plain, best thread count each:" in out


def test_paper_iteration_smoke(capsys):
    results = _load("paper_iteration").main(
        ["--frames", "32", "--envs", "4", "--epochs", "1", "--minibatch", "16", "--max-steps", "6"]
    )
    out = capsys.readouterr().out
    assert set(results) == {"equievo", "plain"}
    for r in results.values():
        assert r["frames"] == 32 and r["iteration_s"] >= r["collect_s"] + r["gae_s"] + r["update_s"] > 0
    assert "equievo / paper code (690 s):" in out and "equievo / plain:" in out
