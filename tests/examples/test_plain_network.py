"""method=plain is the paper's code's fixed-body baseline: an MLP on the flattened state (GNN an option)."""

from __future__ import annotations

import pytest
import torch
import train  # noqa: E402  (examples/, see conftest.py)

from equievo import keys
from equievo.configs import make_config
from equievo.envs import AntNavigation
from equievo.modules.actor import StageHeads
from equievo.modules.critic import CoEvolutionCritic
from equievo.modules.factories import make_actor, make_critic
from equievo.modules.flat_mlp import FlatMLPActor, FlatMLPHeads
from equievo.modules.flat_mlp_critic import FlatMLPCritic


def _batch(b=3):
    env = AntNavigation(batch_size=[b], morphology="ant", seed=0, num_threads=1)
    td = env.reset()
    return env, td


def test_plain_defaults_to_the_flat_mlp_and_gnn_is_an_option():
    env, td = _batch()
    actor, critic = make_actor(env, method="plain"), make_critic(env, method="plain")
    assert isinstance(actor, FlatMLPActor) and isinstance(actor.networks, FlatMLPHeads)
    assert isinstance(critic, FlatMLPCritic)
    widths = [m.out_features for m in actor.networks.mlp if isinstance(m, torch.nn.Linear)]
    assert widths == [64, 128, 64, 32 * 3]  # the code's control_mlp, then one mean per hinge slot
    assert [m.out_features for m in critic.mlp if isinstance(m, torch.nn.Linear)] == [64, 64, 64, 1]
    gnn = make_actor(env, method="plain", plain_network="gnn")
    assert isinstance(gnn.networks, StageHeads)
    assert isinstance(make_critic(env, method="plain", plain_network="gnn"), CoEvolutionCritic)
    assert isinstance(make_actor(env, method="equi").networks, StageHeads)  # only plain changes
    with pytest.raises(ValueError, match="plain_network"):
        make_actor(env, method="plain", plain_network="transformer")
    env.close()


def test_flat_mlp_samples_actions_and_values_on_the_env_batch():
    env, td = _batch()
    actor, critic = make_actor(env, method="plain"), make_critic(env, method="plain")
    out = actor(td.clone())
    action, mask = out[keys.ACTION], td[keys.ACTUATOR_MASK]
    assert action.shape == (3, 32, 3) and bool(action[~mask].eq(0).all())
    assert torch.isfinite(out[keys.LOG_PROB]).all() and out[keys.LOG_PROB].shape == (3,)
    lp = actor.get_dist(out).log_prob(out)
    assert torch.isfinite(lp).all() if isinstance(lp, torch.Tensor) else True
    value = critic(td.clone())[keys.STATE_VALUE]
    assert value.shape == (3, 1)
    # the whole flattened state reaches the output: a change at one node moves every mean
    td2 = td.clone()
    td2[keys.NODE_SCALARS][:, 5] += 1.0
    moved = actor.networks(td2.clone())[keys.LOC] - actor.networks(td.clone())[keys.LOC]
    assert bool(moved[:, 1:][mask[:, 1:]].ne(0).all())
    env.close()


def test_state_dict_round_trip():
    env, td = _batch(1)
    a, b = make_actor(env, method="plain"), make_actor(env, method="plain")
    b.load_state_dict(a.state_dict())
    torch.testing.assert_close(a.networks(td.clone())[keys.LOC], b.networks(td.clone())[keys.LOC])
    assert all(not k.startswith("module.") for k in a.state_dict())
    env.close()


def test_config_reaches_the_networks():
    cfg = make_config(["preset=tiny", "method=plain", "collector.num_threads=1"])
    env = train.make_env(cfg, cfg.collector.num_envs, 0)
    actor, critic = train.make_networks(cfg, env)
    assert isinstance(actor, FlatMLPActor) and isinstance(critic, FlatMLPCritic)
    cfg = make_config(["preset=tiny", "method=plain", "collector.num_threads=1", "network.plain_network=gnn"])
    actor, critic = train.make_networks(cfg, train.make_env(cfg, cfg.collector.num_envs, 0))
    assert isinstance(actor.networks, StageHeads) and isinstance(critic, CoEvolutionCritic)
