"""Smoke test: the policy benchmark runs end to end on tiny sizes."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import torch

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
        ["--frames", "64", "--envs", "4", "--epochs", "1", "--minibatch", "16", "--max-steps", "6"]
    )
    out = capsys.readouterr().out
    assert set(results) == {"equievo", "plain"}
    for r in results.values():
        assert r["frames"] == 64 and r["iteration_s"] >= r["collect_s"] + r["gae_s"] + r["update_s"] > 0
        assert r["episodes"] >= 1  # 16 steps per env; at most 6 design + 6 control steps an episode
        assert 1 <= r["mean_length"] <= 6
    # equievo designs every new episode's body (6 design steps from the four-legged base); plain has none
    assert results["plain"]["design_share"] == 0.0 < results["equievo"]["design_share"]
    assert "design frames" in out
    assert "equievo / paper code (690 s):" in out and "equievo / plain:" in out


def test_pipelines_are_seeded_so_their_batches_repeat():
    """Two benchmark pipelines of one method collect the same batch: the same networks and
    samples, so the same episodes and design stages (an unseeded pipeline drew other
    networks each run, and equievo's collection did other work from run to run)."""
    pipeline = _load("train_throughput").Pipeline
    batches = []
    for _ in range(2):
        torch.manual_seed(len(batches) + 123)  # whatever the global state was before
        pipe = pipeline("equievo", 2, 12, 16, 6, 1)
        try:
            batches.append(pipe.collect(1)[0])
        finally:
            pipe.close()
    first, second = batches
    names = sorted(first.keys(True, True), key=str)
    assert bool(first["next", "done"].any()) and names == sorted(second.keys(True, True), key=str)
    for key in names:
        assert torch.equal(first[key], second[key]), key
