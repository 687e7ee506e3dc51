"""equievo.collectors without a Ray cluster: the merged layout, seeds, config checks and
the error of a missing ray (tests/examples/test_ray_collector.py runs Ray itself)."""

from __future__ import annotations

import pickle
import sys
import types

import pytest
import torch
from tensordict import TensorDict

from equievo.collectors import RAY_MISSING, TRAJ_IDS, TaskEnvFactory, make_ray_collector, merge_workers, worker_seeds
from equievo.configs import ConfigError, make_config

BASE = ["preset=tiny", "collector.num_threads=1", "collector.num_envs=4", "collector.frames_per_batch=64"]


def test_merge_workers_gives_the_local_layout():
    """[W, B_w, T] -> [W * B_w, T], worker-major; trajectory ids offset per worker."""
    traj = torch.tensor([[[0, 0, 1], [1, 1, 2]], [[0, 1, 1], [2, 2, 2]]])
    x = torch.arange(12.0).view(2, 2, 3)
    merged = merge_workers(TensorDict({TRAJ_IDS: traj, "x": x}, batch_size=[2, 2, 3]))
    assert merged.batch_size == torch.Size([4, 3])
    torch.testing.assert_close(merged.get("x"), x.reshape(4, 3))
    assert merged.get(TRAJ_IDS).tolist() == [[0, 0, 1], [1, 1, 2], [3, 4, 4], [5, 5, 5]]
    assert set(merged.get(TRAJ_IDS)[:2].flatten().tolist()).isdisjoint(merged.get(TRAJ_IDS)[2:].flatten().tolist())
    with pytest.raises(ValueError, match=r"\[workers, envs, T\]"):
        merge_workers(merged)


def test_worker_seeds_are_distinct_and_reproducible():
    seeds = worker_seeds(0, 4)
    assert len(set(seeds)) == 4 and all(0 <= s < 2**63 for s in seeds)
    assert seeds == worker_seeds(0, 4) and seeds[:2] == worker_seeds(0, 2)
    assert set(seeds).isdisjoint(worker_seeds(1, 4))


def test_env_factory_pickles_and_builds_the_task_env():
    cfg = make_config(BASE)
    factory = pickle.loads(pickle.dumps(TaskEnvFactory(cfg, 2, 7)))
    env = factory()
    assert env.batch_size == torch.Size([2]) and env.base_env.max_nodes == cfg.task.max_nodes
    env.close()


def test_workers_must_divide_the_envs():
    make_config(BASE + ["collector.kind=ray", "collector.workers=2"])
    make_config(BASE + ["collector.workers=3"])  # only checked for kind=ray
    with pytest.raises(ConfigError, match=r"collector.num_envs: .*collector.workers \(3\)"):
        make_config(BASE + ["collector.kind=ray", "collector.workers=3"])
    with pytest.raises(ConfigError, match="collector.kind"):
        make_config(BASE + ["collector.kind=slurm"])


def test_missing_ray_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    cfg = make_config(BASE + ["collector.kind=ray"])
    with pytest.raises(ImportError, match=r"pip install equievo\[ray\]"):
        make_ray_collector(cfg, torch.nn.Linear(1, 1), 1)
    assert "collector.kind='ray'" in RAY_MISSING


def test_each_worker_gets_its_share_and_its_seed(monkeypatch):
    """Worker w builds num_envs / workers scenes with worker_seeds(seed)[w] and seeds its
    process (the policy's sampling); the batch and the budget are the whole run's."""
    from equievo import collectors

    seen = {}
    monkeypatch.setattr(collectors, "RayTaskCollector", lambda *args, **kwargs: seen.update(args=args, kwargs=kwargs))
    monkeypatch.setitem(sys.modules, "ray", types.ModuleType("ray"))
    cfg = make_config(BASE + ["collector.kind=ray", "collector.workers=2", "seed=3"])
    make_ray_collector(cfg, torch.nn.Linear(1, 1), 5)
    factories = seen["args"][0]
    assert [f.seed for f in factories] == worker_seeds(3, 2)
    assert [f.num_envs for f in factories] == [2, 2] and all(f.seed_process for f in factories)
    assert seen["kwargs"]["frames_per_batch"] == 64 and seen["kwargs"]["total_frames"] == 5 * 64
    assert seen["kwargs"]["ray_init_config"]["address"] is None  # empty ray_address: local Ray


def test_weight_sync_timeout_is_raised_for_the_block_and_restored():
    from torchrl.weight_update import _ray as torchrl_ray_sync

    from equievo.collectors import WEIGHT_SYNC_TIMEOUT, _weight_sync_timeout

    before = torchrl_ray_sync._DIST_TIMEOUT
    assert before < WEIGHT_SYNC_TIMEOUT  # TorchRL's 60 s: the reason for the patch
    with _weight_sync_timeout(WEIGHT_SYNC_TIMEOUT):
        assert torchrl_ray_sync._DIST_TIMEOUT == WEIGHT_SYNC_TIMEOUT
    assert torchrl_ray_sync._DIST_TIMEOUT == before
