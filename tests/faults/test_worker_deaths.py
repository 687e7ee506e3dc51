"""A collector worker that dies mid-collection: a ``ParallelEnv`` worker and a Ray worker
(``SIGKILL``). Neither is replaced: the collection stops with an error naming the worker,
and the run continues from its last checkpoint with ``resume=auto``."""

from __future__ import annotations

import contextlib
import os
import signal
import threading

import pytest
import torch
import train  # noqa: E402  (examples/, see conftest.py)
from torchrl.collectors import Collector
from torchrl.envs import ParallelEnv

from equievo.collectors import TaskEnvFactory
from equievo.configs import make_config
from equievo.utils.checkpoint import load_checkpoint

PLAIN = ["preset=tiny", "method=plain", "collector.num_threads=1"]


def test_a_dead_parallel_env_worker_is_named():
    cfg = make_config(PLAIN)
    env = ParallelEnv(2, TaskEnvFactory(cfg, 1, 0), mp_start_method="fork")
    collector = Collector(env, None, frames_per_batch=400, total_frames=4000, reset_at_each_iter=True)
    try:
        batches = iter(collector)
        first = next(batches)
        assert torch.isfinite(first.get(("next", "reward"))).all()
        victim = env._workers[1]  # TorchRL keeps its worker processes here (no public accessor)
        killer = threading.Timer(0.05, os.kill, (victim.pid, signal.SIGKILL))
        killer.start()
        with pytest.raises(RuntimeError, match=r"worker 1"):
            for _ in range(5):  # the kill lands inside one of these batches
                next(batches)
        killer.join()
        assert not victim.is_alive()
    finally:
        with contextlib.suppress(RuntimeError):  # TorchRL names the dead worker again on close
            collector.shutdown()
        with contextlib.suppress(RuntimeError):
            env.close(raise_if_closed=False)


# 4 envs over 2 Ray workers (as tests/examples/test_ray_collector.py), 3 iterations.
RAY_RUN = [
    *PLAIN,
    "collector.num_envs=4",
    "collector.frames_per_batch=160",
    "ppo.minibatch_size=80",
    "collector.iterations=3",
    "collector.kind=ray",
    "collector.workers=2",
]


@pytest.fixture(scope="module")
def ray_cluster(request):
    """A local Ray of 4 CPUs, as tests/examples/test_ray_collector.py's fixture."""
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=4, include_dashboard=False, log_to_driver=False, configure_logging=False)
    request.addfinalizer(ray.shutdown)
    return ray


class KillAfterFirstBatch:
    """The run's collector, whose worker ``victim`` is killed while the second batch is collected."""

    def __init__(self, inner, ray, victim: int = 1):
        self.inner, self.ray, self.victim = inner, ray, victim
        self.pid = None

    def __iter__(self):
        batches = iter(self.inner)
        yield next(batches)  # iteration 1: updated, weights pushed, checkpointed
        handle = self.inner.remote_collectors[self.victim]
        self.pid = self.ray.get(handle.__ray_call__.remote(lambda actor: os.getpid()))
        threading.Timer(0.2, os.kill, (self.pid, signal.SIGKILL)).start()
        yield from batches

    def __getattr__(self, name):
        return getattr(self.inner, name)


@pytest.mark.slow  # two Ray runs: the workers' start-up dominates (~2.5 min on the busy 2-core machine)
def test_a_dead_ray_worker_is_named_and_the_run_resumes_from_its_checkpoint(ray_cluster, tmp_path, monkeypatch):
    from equievo.collectors import CollectorWorkerError

    original, wrappers = train.make_collector, []

    def killing_collector(cfg, env, actor, iterations):
        wrappers.append(KillAfterFirstBatch(original(cfg, env, actor, iterations), ray_cluster))
        return wrappers[-1]

    argv = [*RAY_RUN, f"logging.output_dir={tmp_path}"]
    monkeypatch.setattr(train, "make_collector", killing_collector)
    with pytest.raises(CollectorWorkerError, match=r"worker 1 of 2 .*died.*resume=auto"):
        train.main(argv)
    run = tmp_path / make_config(argv).run_name
    assert load_checkpoint(run / "checkpoints" / "last.pt")["iteration"] == 1
    monkeypatch.setattr(train, "make_collector", original)
    result = train.main([*argv, "resume=auto"])
    assert result["eval"]["iteration"] == 3
    assert [r.split(",")[0] for r in (run / "scalars" / "loss" / "loss_objective.csv").read_text().splitlines()] == [
        "1",
        "2",
        "3",
    ]
