"""End-to-end: policies on real AntNavigation observations (rotating the whole scene)."""

from __future__ import annotations

import math

import pytest
import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from equievo import keys
from equievo.envs import AntNavigation
from equievo.modules import make_actor, make_critic
from equievo.testing import assert_invariant, default_atol, max_abs_difference, random_og3_element

from module_helpers import PARAM_KEYS
from test_actor import make_custom_policy


@pytest.fixture(scope="module")
def scene_pair():
    """Two elements: a start state and goal, and the same scene rotated about gravity."""
    env = AntNavigation(batch_size=[2], seed=0, max_nodes=16)
    env.reset()
    angle = 1.1
    c, s = math.cos(angle), math.sin(angle)
    root, yaw = torch.tensor([0.4, -0.3, 0.75]), 0.3
    goal = torch.tensor([2.5, 1.5, 0.0])
    joints = (torch.rand(16, 3, generator=torch.Generator().manual_seed(0)) - 0.5).numpy() * 0.6

    def rot(p):
        return [c * p[0] - s * p[1], s * p[0] + c * p[1], p[2]]

    env.set_state(0, root.tolist(), [math.cos(yaw / 2), 0, 0, math.sin(yaw / 2)], joints, goal.tolist())
    yaw2 = yaw + angle
    td = env.set_state(1, rot(root), [math.cos(yaw2 / 2), 0, 0, math.sin(yaw2 / 2)], joints, rot(goal))
    yield env, td
    env.close()


def _split(td):
    return td[0:1].clone(), td[1:2].clone()


def _params(actor, td):
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        out = actor(td.clone())
    return tuple(out.get(k) for k in PARAM_KEYS + (keys.ACTION,))


def test_scene_pair_is_rotated(scene_pair):
    _, td = scene_pair
    a, b = _split(td)
    torch.testing.assert_close(a.get(keys.NODE_SCALARS), b.get(keys.NODE_SCALARS), atol=1e-4, rtol=0)
    assert max_abs_difference(a.get(keys.NODE_VECTORS), b.get(keys.NODE_VECTORS)) > 1e-2


@pytest.mark.parametrize("method,frame", [("equievo", None), ("equi", None), ("evo", "goal")])
def test_first_actions_unchanged_by_scene_rotation(scene_pair, method, frame):
    env, td = scene_pair
    torch.manual_seed(0)
    actor = make_actor(env, method=method, frame=frame)
    critic = make_critic(env, method=method, frame=frame)
    a, b = _split(td)
    atol = default_atol(torch.float32)
    assert max_abs_difference(_params(actor, a), _params(actor, b)) <= atol
    with torch.no_grad():
        va, vb = critic(a).get(keys.STATE_VALUE), critic(b).get(keys.STATE_VALUE)
    assert max_abs_difference(va, vb) <= atol


def test_plain_policy_changes_with_scene_rotation(scene_pair):
    env, td = scene_pair
    torch.manual_seed(0)
    actor = make_actor(env, method="plain")
    a, b = _split(td)
    assert max_abs_difference(_params(actor, a), _params(actor, b)) > 1e-3


def test_og3_invariance_on_env_observation(scene_pair):
    env, td = scene_pair
    actor = make_actor(env, method="equievo")
    rot, t = random_og3_element(torch.Generator().manual_seed(0), torch.float32, reflect=True)
    assert_invariant(lambda x: _params(actor, x), td, rot, t)


def test_custom_policy_steps_env(scene_pair):
    env, _ = scene_pair
    policy = make_custom_policy(num_nodes=16, num_scalars=env.observation_spec[keys.NODE_SCALARS].shape[-1])
    with torch.no_grad():
        rollout = env.rollout(3, policy, auto_reset=True)
    assert rollout.get(keys.LOG_PROB).shape == (2, 3)
    assert torch.isfinite(rollout.get(("next", keys.REWARD))).all()


def test_coevolution_actor_steps_env(scene_pair):
    env, _ = scene_pair
    actor = make_actor(env, method="equievo")
    with torch.no_grad():
        rollout = env.rollout(3, actor, auto_reset=True)
    assert rollout.get(keys.LOG_PROB).shape == (2, 3)
    assert torch.isfinite(rollout.get(keys.LOG_PROB)).all()
