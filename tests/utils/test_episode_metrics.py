"""EpisodeStatistics on hand-built collector batches, compared with a per-step loop."""

from __future__ import annotations

import json

import pytest
import torch
from tensordict import TensorDict

from equievo import keys
from equievo.utils.loggers import log_metrics, make_logger
from equievo.utils.metrics import EpisodeStatistics, time_metrics

N = 5


def make_batch(stages, rewards, dones, goals, offset=0):
    stage = torch.tensor(stages)
    b, t = stage.shape
    reward = torch.tensor(rewards, dtype=torch.float32)[..., None]
    done = torch.tensor(dones, dtype=torch.bool)[..., None]
    # morphology that differs per (env, step): node count, bone length and gear encode them
    steps = torch.arange(t)[None].expand(b, t) + offset
    envs = torch.arange(b)[:, None].expand(b, t)
    count = (steps % 3 + 2 + envs).clamp(max=N)  # 2..5 nodes
    node_mask = torch.arange(N)[None, None] < count[..., None]
    parent = torch.where(node_mask, torch.arange(N) - 1, -1)
    bone = torch.zeros(b, t, N, 3)
    bone[..., 2] = (0.1 * (steps + 1)).float()[..., None] * node_mask
    joint_mask = torch.zeros(b, t, N, 3, dtype=torch.bool)
    joint_mask[..., 1:, 0] = node_mask[..., 1:]
    gear = (10.0 * (envs + 1) + steps).float()[..., None, None].expand(b, t, N, 3).clone()
    return TensorDict(
        {
            keys.STAGE: stage,
            keys.NODE_MASK: node_mask,
            keys.PARENT: parent,
            keys.BONE: bone,
            keys.JOINT_MASK: joint_mask,
            keys.GEAR: gear,
            "next": {
                keys.REWARD: reward,
                keys.DONE: done,
                (keys.REWARD_TERMS, "distance"): 0.5 * reward,
                (keys.REWARD_TERMS, "survive"): (stage == 2).float()[..., None],
                keys.GOALS_REACHED: torch.tensor(goals)[..., None],
            },
        },
        batch_size=[b, t],
    )


BATCH1 = make_batch(
    stages=[[0, 1, 2, 2, 0, 1], [2, 2, 2, 2, 2, 2]],
    rewards=[[0, 0, 1, 2, 0, 0], [0.5] * 6],
    dones=[[0, 0, 0, 1, 0, 0], [0, 1, 0, 0, 1, 0]],
    goals=[[0, 0, 0, 2, 0, 0], [0, 0, 0, 0, 1, 0]],
)
BATCH2 = make_batch(
    stages=[[2, 2, 2, 0, 1, 2], [2, 2, 2, 2, 2, 2]],
    rewards=[[1, 1, 1, 0, 0, 3], [0.25] * 6],
    dones=[[0, 0, 1, 0, 0, 0], [1, 0, 0, 0, 0, 0]],
    goals=[[0, 0, 1, 0, 0, 0], [3, 0, 0, 0, 0, 0]],
    offset=6,
)


def design_of(batch, cells):
    nodes, lengths, gears = [], [], []
    for b, t in cells:
        mask = batch[keys.NODE_MASK][b, t]
        nodes.append(int(mask.sum()))
        limb = mask & (batch[keys.PARENT][b, t] >= 0)
        lengths.append(float(batch[keys.BONE][b, t][limb].norm(dim=-1).mean()))
        jm = batch[keys.JOINT_MASK][b, t]
        gears.append(float(batch[keys.GEAR][b, t][jm].mean()))
    mean = lambda xs: sum(xs) / len(xs)  # noqa: E731
    return mean(nodes), mean(lengths), mean(gears)


def test_first_batch():
    stats = EpisodeStatistics(2)
    m = stats.update(BATCH1)
    # episodes ended: row 0 -> 3.0 (2 control steps, 2 goals); row 1 -> 1.0 (2), 1.5 (3, 1 goal)
    assert m["train/episodes"] == 3
    assert m["train/episode_return"] == pytest.approx((3.0 + 1.0 + 1.5) / 3)
    assert m["train/episode_return_std"] == pytest.approx(torch.tensor([3.0, 1.0, 1.5]).std().item())
    assert m["train/episode_length"] == pytest.approx((2 + 2 + 3) / 3)
    assert m["train/goals_reached"] == pytest.approx(1.0)
    assert m["train/reward_distance"] == pytest.approx(0.5 * (3.0 + 1.0 + 1.5) / 3)
    assert m["train/reward_survive"] == pytest.approx((2 + 2 + 3) / 3)
    assert m["train/reward_per_step"] == pytest.approx((3 + 3) / 12)
    # bodies entering control: row 0 at t=2; row 1 at t=0 (first batch), t=2, t=5
    entered = [(0, 2), (1, 0), (1, 2), (1, 5)]
    assert m["design/bodies"] == 4
    nodes, length, gear = design_of(BATCH1, entered)
    assert m["design/node_count"] == pytest.approx(nodes)
    assert m["design/limb_length"] == pytest.approx(length)
    assert m["design/gear"] == pytest.approx(gear)


def test_episodes_spanning_batches_and_state_dict():
    stats = EpisodeStatistics(2)
    stats.update(BATCH1)
    saved = {k: (v.clone() if torch.is_tensor(v) else dict(v)) for k, v in stats.state_dict().items()}
    m = stats.update(BATCH2)
    # row 0: episode started in batch 1 at t=4 (design, reward 0) ends at t=2: 3.0
    # row 1: carry 0.5 from batch 1 plus 0.25 -> 0.75, length 1 + 1 = 2, 3 goals
    assert m["train/episodes"] == 2
    assert m["train/episode_return"] == pytest.approx((3.0 + 0.75) / 2)
    assert m["train/episode_length"] == pytest.approx((3 + 2) / 2)
    assert m["train/goals_reached"] == pytest.approx(2.0)
    # entering: row 0 at t=0 (attribute before) and t=5; row 1 at t=1 (after the done); not row 1 t=0
    assert m["design/bodies"] == 3
    assert m["design/node_count"] == pytest.approx(design_of(BATCH2, [(0, 0), (0, 5), (1, 1)])[0])

    resumed = EpisodeStatistics(2)
    resumed.load_state_dict(saved)
    assert resumed.update(BATCH2) == m


def test_no_episode_end_keeps_fixed_keys():
    batch = make_batch([[2, 2]], [[1.0, 1.0]], [[0, 0]], [[0, 0]])
    m = EpisodeStatistics(1).update(batch)
    assert m["train/episodes"] == 0 and "train/episode_return" not in m
    assert m["design/bodies"] == 1
    with pytest.raises(ValueError, match=r"shape \[3, T\]"):
        EpisodeStatistics(3).update(batch)


def test_time_metrics():
    t = time_metrics(1000, 2.0, 0.5)
    assert t["time/fps_collect"] == 500 and t["time/fps"] == 400


def test_csv_logger(tmp_path):
    sink = make_logger("csv", "run1", tmp_path, config={"ppo": {"epochs": 3}, "seed": 1})
    log_metrics(sink, {"train/episode_return": 2.5, "time/fps": torch.tensor(10.0)}, step=7)
    log_metrics(sink, {"train/episode_return": 3.5}, step=8)
    lines = (tmp_path / "run1" / "scalars" / "train" / "episode_return.csv").read_text().split()
    assert [line.split(",") for line in lines] == [["7", "2.5"], ["8", "3.5"]]
    assert json.loads((tmp_path / "run1" / "config.json").read_text()) == {"ppo": {"epochs": 3}, "seed": 1}
    assert "ppo.epochs: 3" in (tmp_path / "run1" / "texts" / "hparams0.txt").read_text()
    with pytest.raises(ValueError, match="backend"):
        make_logger("mlflow", "x", tmp_path)


@pytest.mark.slow
def test_wandb_logger_offline(tmp_path, monkeypatch):
    pytest.importorskip("wandb")
    monkeypatch.setenv("WANDB_MODE", "offline")  # restored after the test
    monkeypatch.setenv("WANDB_SILENT", "true")
    sink = make_logger("wandb", "run2", tmp_path, config={"ppo": {"epochs": 3}})
    log_metrics(sink, {"train/episode_return": 1.0}, step=1)
    sink.shutdown()
    runs = list((tmp_path / "run2" / "wandb").glob("offline-run-*"))
    assert len(runs) == 1
