"""Smoke tests: examples/train_sumo.py and examples/tournament.py on the tiny preset."""

from __future__ import annotations

import json

import pytest
import torch
import tournament  # noqa: E402  (examples/, see conftest.py)
import train  # noqa: E402
import train_sumo  # noqa: E402

from equievo.envs import Morphology
from equievo.utils.checkpoint import load_checkpoint

TINY = ["preset=tiny", "collector.num_threads=1"]
RUN = "ants_sumo_equievo_seed0"
MIXED = "ants_sumo_equievo_vs_plain_seed0"


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    out = tmp_path_factory.mktemp("sumo_runs")
    same = train_sumo.main(
        TINY + [f"logging.output_dir={out}", "collector.iterations=4", "task.dense_anneal_iterations=2"]
    )
    mixed = train.main(TINY + ["task=ants_sumo", "opponent_method=plain", f"logging.output_dir={out}"])  # via train.py
    return out, same, mixed


def test_train_writes_logs_checkpoints_pool_and_eval(runs):
    out, same, _ = runs
    run = out / RUN
    assert sorted(p.name for p in (run / "checkpoints").glob("iter_*.pt")) == [f"iter_{i:04d}.pt" for i in range(1, 5)]
    ckpt = load_checkpoint(run / "checkpoints" / "last.pt")
    # selfplay.side_samples=full (the code): each side learns from its own 64 transitions per iteration
    assert ckpt["iteration"] == 4 and ckpt["frames"] == 4 * 2 * 64 and ckpt["methods"] == ["equievo", "equievo"]
    assert len(ckpt["actors"]) == len(ckpt["critics"]) == len(ckpt["optimizers"]) == 2
    assert ckpt["pool"]["iterations"] == [[0, 1, 2, 3, 4]] * 2 and ckpt["pool"]["delta"] == 0.5
    # the two sides are different networks that both learnt (different from their snapshot 0)
    for k in (0, 1):
        first, last = ckpt["pool"]["snapshots"][k][0], ckpt["pool"]["snapshots"][k][-1]
        assert any(not torch.equal(first[n], last[n]) for n in first)
        assert all(torch.equal(last[n], ckpt["actors"][k][n]) for n in last)
    assert any(not torch.equal(ckpt["actors"][0][n], ckpt["actors"][1][n]) for n in ckpt["actors"][0])
    scalars = run / "scalars"
    for metric in (
        "loss/side0_loss_objective",
        "loss/side1_loss_critic",
        "train/side0_win_rate",
        "train/side1_opponent_iteration",
        "train/dense_weight",
        "time/fps",
        "time/cpu_s",
    ):
        assert (scalars / f"{metric}.csv").exists(), metric
    dense = [float(line.split(",")[-1]) for line in (scalars / "train" / "dense_weight.csv").read_text().split()]
    assert dense == [1.0, 0.5, 0.0, 0.0]  # annealed over 2 iterations
    opponents = [
        float(line.split(",")[-1]) for line in (scalars / "train" / "side0_opponent_iteration.csv").read_text().split()
    ]
    assert opponents[0] == 0.0 and all(0 <= o < i for i, o in enumerate(opponents, 1))
    evaluation = json.loads((run / "eval.json").read_text())
    assert (
        evaluation["episodes"] == 1
        and evaluation["win_rate"] + evaluation["lose_rate"] + evaluation["draw_rate"] == 1.0
    )
    (pair,) = evaluation["bodies"]  # the two agents' bodies of the one episode
    assert [Morphology.from_dict(body).num_nodes for body in pair] == [13, 13]  # attributes only: the ant's tree


def test_mixed_methods_train_side_by_side(runs):
    out, _, mixed = runs
    ckpt = load_checkpoint(out / MIXED / "checkpoints" / "last.pt")
    assert ckpt["methods"] == ["equievo", "plain"] and mixed["eval"]["methods"] == ["equievo", "plain"]
    # equievo's actor has the learned frame (LRF) network, plain's has none
    assert any(n.startswith("frame.gnn") for n in ckpt["actors"][0])
    assert not any(n.startswith("frame.gnn") for n in ckpt["actors"][1])
    assert ckpt["config"]["selfplay"]["opponent_method"] == "plain"


def test_resume_reproduces_the_uninterrupted_run(runs, tmp_path):
    out, _, _ = runs
    straight = load_checkpoint(out / RUN / "checkpoints" / "iter_0004.pt")
    half = out / RUN / "checkpoints" / "iter_0002.pt"
    train_sumo.main([f"resume={half}", f"logging.output_dir={tmp_path}", "collector.iterations=4"])
    resumed = load_checkpoint(tmp_path / RUN / "checkpoints" / "last.pt")
    assert resumed["iteration"] == 4 and resumed["frames"] == straight["frames"]
    for name in ("actors", "critics"):
        for k in (0, 1):
            for key, value in straight[name][k].items():
                torch.testing.assert_close(resumed[name][k][key], value, rtol=0, atol=0, msg=f"{name}[{k}].{key}")
    assert resumed["pool"]["iterations"] == straight["pool"]["iterations"]
    assert torch.equal(resumed["pool"]["generator"], straight["pool"]["generator"])


def test_tournament_two_by_two_writes_json_markdown_png_and_video(runs, tmp_path):
    out, _, _ = runs
    a = out / RUN / "checkpoints" / "last.pt"
    b = out / MIXED / "checkpoints" / "last.pt"
    result = tournament.main([f"checkpoints={a},{b}:1", "episodes=2", f"out={tmp_path}", "video=true"])
    table = json.loads((tmp_path / "tournament.json").read_text())
    assert len(table["players"]) == 2 and table["players"][1].endswith(":1/plain") and table["episodes"] == 2
    for i in range(2):
        for j in range(2):
            assert sum(table[r][i][j] for r in ("win_rate", "lose_rate", "draw_rate")) == pytest.approx(1.0)
    assert (tmp_path / "tournament.png").read_bytes()[:4] == b"\x89PNG"
    assert "| row \\ column |" in (tmp_path / "tournament.md").read_text()
    try:  # a video where EGL (or another MuJoCo GL backend) renders
        import mujoco

        mujoco.Renderer(mujoco.MjModel.from_xml_string("<mujoco/>"), 8, 8).close()
    except Exception:
        pytest.skip("no MuJoCo rendering backend here")
    video = result["paths"]["video"]
    assert video.endswith((".mp4", ".gif")) and (tmp_path / video.rsplit("/", 1)[-1]).stat().st_size > 0


def test_each_side_learns_from_a_whole_batch_or_half_of_one():
    from equievo.configs import make_config
    from equievo.selfplay import side_batch

    cfg = make_config(TINY + ["task=ants_sumo"], config_name="train_sumo")
    full, half = (
        train_sumo.collection(cfg),
        train_sumo.collection(
            make_config(TINY + ["task=ants_sumo", "selfplay.side_samples=half"], config_name="train_sumo")
        ),
    )
    assert (full.collector.num_envs, full.collector.frames_per_batch) == (4, 128)
    assert (half.collector.num_envs, half.collector.frames_per_batch) == (2, 64)
    env = train_sumo.make_env(full, full.collector.num_envs, 0, evolve=True)
    batch = env.rollout(full.collector.frames_per_env, break_when_any_done=False)
    assert side_batch(batch, 0).numel() == side_batch(batch, 1).numel() == cfg.collector.frames_per_batch
    env.close()


def test_train_sumo_refuses_another_task(tmp_path):
    with pytest.raises(ValueError, match="task.name"):
        train_sumo.main(TINY + ["task=ant_navigation", f"logging.output_dir={tmp_path}"])


def test_evaluate_plays_a_sumo_checkpoints_two_sides(runs, tmp_path):
    import evaluate  # noqa: E402

    out, _, _ = runs
    result = evaluate.main(
        [f"checkpoint={out / MIXED / 'checkpoints' / 'last.pt'}", "episodes=2", "video=false", f"out={tmp_path}"]
    )
    names = result["result"]["players"]
    assert names[0].endswith(":0/equievo") and names[1].endswith(":1/plain")
    assert (tmp_path / "tournament.json").exists()
