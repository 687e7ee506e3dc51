"""equievo.load_policy: a checkpoint of the real training scripts rebuilt, weights and sizes its own."""

from __future__ import annotations

import pytest
import torch
import train  # noqa: E402  (examples/, see conftest.py)
import train_sumo  # noqa: E402
from torchrl.envs.utils import ExplorationType, set_exploration_type
from utils_train import make_env  # noqa: E402

import equievo
from equievo.configs import config_from_dict
from equievo.policy_loading import (
    CheckpointKindError,
    make_networks,  # noqa: E402
)
from equievo.utils.checkpoint import load_checkpoint, save_checkpoint

TINY = ["preset=tiny", "collector.num_threads=1"]


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """A tiny run of ``train.main``, and the actor and critic it trained (caught as built)."""
    out = tmp_path_factory.mktemp("runs")
    built = []

    def catch(*args, **kwargs):
        built.append(make_networks(*args, **kwargs))
        return built[-1]

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(train, "make_networks", catch)
        train.main(TINY + [f"logging.output_dir={out}", "collector.iterations=2"])
    return out / "ant_navigation_equievo_seed0" / "checkpoints" / "last.pt", built[0]


def _actions(actor, td):
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        return actor(td.clone())


def test_tiny_checkpoint_loads_with_its_own_sizes_and_acts_as_trained(tiny_run):
    path, (trained, trained_critic) = tiny_run
    ckpt = load_checkpoint(path)
    cfg = config_from_dict(ckpt["config"])
    env = make_env(cfg, 3, 7)
    trained.eval()

    policy = equievo.load_policy(path)  # no sizes, no env: the checkpoint's config
    assert not policy.actor.training and not policy.critic.training
    assert policy.iteration == 2 and policy.config.network == cfg.network
    # the tiny sizes differ from the defaults, so the default networks cannot take these weights
    default, _ = make_networks(config_from_dict({k: v for k, v in ckpt["config"].items() if k != "network"}), env)
    with pytest.raises(RuntimeError):
        default.load_state_dict(ckpt["actor"])

    td = env.reset()
    for _ in range(8):  # design steps, then control
        ours, theirs = _actions(policy.actor, td), _actions(trained, td)
        for key in theirs.keys(True, True):
            assert torch.equal(ours.get(key), theirs.get(key)), key
        torch.testing.assert_close(
            policy.critic(td.clone())["state_value"], trained_critic(td.clone())["state_value"], rtol=0, atol=0
        )
        td = env.rand_step(theirs)["next"]
    env.close()


def test_load_policy_on_a_chosen_device_and_from_a_dict(tiny_run):
    policy = equievo.load_policy(load_checkpoint(tiny_run[0]), device="cpu")
    assert all(p.device.type == "cpu" for p in policy.actor.parameters())


def test_a_checkpoint_of_another_kind_is_named(tmp_path):
    path = tmp_path / "optim.pt"
    save_checkpoint(path, {"optimizers": [], "iteration": 3})
    expected = r"expected the keys 'config' and 'actor'.*got keys \['iteration', 'optimizers'\]"
    with pytest.raises(CheckpointKindError, match=expected):
        equievo.load_policy(path)


def test_a_sumo_checkpoint_loads_both_sides(tmp_path):
    train_sumo.main(TINY + [f"logging.output_dir={tmp_path}", "collector.iterations=1", "opponent_method=plain"])
    path = tmp_path / "ants_sumo_equievo_vs_plain_seed0" / "checkpoints" / "last.pt"
    ckpt = load_checkpoint(path)
    policy = equievo.load_policy(path)
    assert [m.name for m in policy.methods] == ["equievo", "plain"]
    assert len(policy.actors) == len(policy.critics) == 2
    for k in range(2):
        for name, modules in (("actors", policy.actors), ("critics", policy.critics)):
            state = modules[k].state_dict()
            for key, value in ckpt[name][k].items():
                assert torch.equal(state[key], value), (name, k, key)
