"""``collector.kind=ray`` on a local Ray cluster that this module starts (and stops).

One 2-iteration training run with two Ray workers (``examples/train.py``, tiny preset)
is recorded: its batches must keep the local collector's result contract (batch size and
frames, keys, dtypes and shapes, the stage ids present, episodes restarting after each
done), each worker's env its own seed, the trained weights pushed to the workers after
every update, and the run must write its checkpoint. Ray's start-up and the workers'
imports dominate the time (~1 minute on the project's busy 2-core machine), so the
module starts one cluster and one run.
"""

from __future__ import annotations

import pytest
import torch
import train  # noqa: E402  (examples/, see conftest.py)
import utils_train  # noqa: E402
from tensordict import TensorDict

from equievo import keys
from equievo.collectors import TRAJ_IDS
from equievo.configs import make_config
from equievo.episode import Stage
from equievo.policy_loading import make_networks

ray = pytest.importorskip("ray")

# 4 envs over 2 workers (2 each), T = 40 >= 6 design + 20 control steps: every env ends an
# episode inside the batch and starts the next one.
RUN = [
    "preset=tiny",
    "collector.num_threads=1",
    "collector.num_envs=4",
    "collector.frames_per_batch=160",
    "ppo.minibatch_size=80",
    "collector.iterations=2",
]


@pytest.fixture(scope="module")
def ray_cluster(request):
    """A local Ray of 4 CPUs (2 workers of 1 CPU fit), shut down after the module."""
    ray.init(num_cpus=4, include_dashboard=False, log_to_driver=False, configure_logging=False)
    request.addfinalizer(ray.shutdown)
    return ray


class Recording:
    """Wraps the run's collector: keeps each batch as collected and, after the loop has
    updated the networks and pushed the weights, the workers' policy parameters."""

    def __init__(self, inner):
        self.inner = inner
        self.batches: list = []
        self.pushed: list = []

    def __iter__(self):
        for batch in self.inner:
            self.batches.append(batch.clone())
            yield batch
            # the loop body ran (update, update_policy_weights_); the workers still live
            self.pushed.append([TensorDict.from_module(p).data.clone() for p in self.inner.get_distant_attr("policy")])

    def __getattr__(self, name):
        return getattr(self.inner, name)


@pytest.fixture(scope="module")
def ray_run(ray_cluster, tmp_path_factory):
    """The recorded 2-iteration Ray run, and the trained actor's final weights."""
    out = tmp_path_factory.mktemp("ray_run")
    recorded, actors = [], []
    original = train.make_collector

    def recording_collector(cfg, env, actor, iterations):
        actors.append(actor)
        recorded.append(Recording(original(cfg, env, actor, iterations)))
        return recorded[-1]

    train.make_collector = recording_collector
    try:
        result = train.main(RUN + ["collector.kind=ray", "collector.workers=2", f"logging.output_dir={out}"])
    finally:
        train.make_collector = original
    return result, recorded[0], actors[0], out


def _local_batch():
    cfg = make_config(RUN)
    env = utils_train.make_env(cfg, cfg.collector.num_envs, cfg.seed)
    actor, _ = make_networks(cfg, env)
    collector = utils_train.make_collector(cfg, env, actor, 1)
    batch = next(iter(collector))
    collector.shutdown()
    return batch


def _layout(batch):
    return {k: (v.dtype, v.shape) for k, v in batch.items(True, True)}


def test_ray_run_finishes_and_writes_its_checkpoint(ray_run):
    result, recording, _, out = ray_run
    run_dir = out / make_config(RUN).run_name
    assert (run_dir / "checkpoints" / "last.pt").is_file()
    assert (run_dir / "checkpoints" / "iter_0002.pt").is_file()
    assert result["eval"]["frames"] == 2 * 160
    assert len(recording.batches) == 2


def test_ray_batch_keeps_the_local_contract(ray_run):
    _, recording, _, _ = ray_run
    local = _local_batch()
    for batch in recording.batches:
        assert batch.batch_size == local.batch_size == torch.Size([4, 40])
        assert batch.numel() == 160
        assert _layout(batch) == _layout(local)
        for b in (batch, local):
            stage = b.get(keys.STAGE)
            assert set(stage.unique().tolist()) == {int(s) for s in Stage}
            # every env starts its batch with the first design step (reset_at_each_iter) ...
            assert (stage[:, 0] == int(Stage.STRUCTURE)).all()
            done = b.get((keys.NEXT, keys.DONE)).squeeze(-1)
            assert done.any(dim=1).all()
            # ... and after each done the next episode starts with it again
            after = torch.zeros_like(done)
            after[:, 1:] = done[:, :-1]
            assert (stage[after] == int(Stage.STRUCTURE)).all()
        # trajectories are distinct across the merged workers, as across local envs
        traj = batch.get(TRAJ_IDS)
        assert set(traj[:2].unique().tolist()).isdisjoint(traj[2:].unique().tolist())


def test_each_worker_env_has_its_own_seed(ray_run):
    _, recording, _, _ = ray_run
    batch = recording.batches[0]  # rows 0-1: worker 0, rows 2-3: worker 1
    first_control = (batch.get(keys.STAGE) == int(Stage.CONTROL)).int().argmax(dim=1)
    goal = batch.get(keys.GOAL)[torch.arange(4), first_control]  # drawn at reset from the env's generator
    assert goal.abs().sum(-1).gt(0).all()
    assert not torch.allclose(goal[:2], goal[2:])


def test_weights_reach_the_workers_after_every_update(ray_run):
    _, recording, actor, _ = ray_run
    trained = TensorDict.from_module(actor).data
    assert len(recording.pushed) == 2
    for worker in recording.pushed[-1]:
        assert set(worker.keys(True, True)) == set(trained.keys(True, True))
        for key, value in trained.items(True, True):
            torch.testing.assert_close(worker[key], value, rtol=0, atol=0, msg=f"{key} not pushed")
    # negative control: the first push (after iteration 1) differs from the final weights
    first = recording.pushed[0][0]
    assert any(not torch.equal(first[k], v) for k, v in trained.items(True, True))
