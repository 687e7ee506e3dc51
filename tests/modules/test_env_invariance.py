"""End-to-end: policies on real AntNavigation observations (rotating the whole scene)."""

from __future__ import annotations

import math

import pytest
import torch
from module_helpers import PARAM_KEYS
from test_actor import make_custom_policy
from torchrl.envs.utils import ExplorationType, set_exploration_type

from equievo import keys
from equievo.envs import AntNavigation
from equievo.modules import make_actor, make_critic
from equievo.testing import assert_invariant, default_atol, max_abs_difference, random_og3_element

#: Elements of the scene batch: the same physical scene moved by an element of O_g(3)
#: x horizontal translations, and one moved vertically (a negative control).
ORIGINAL, ROTATED, TRANSLATED, ROTATED_TRANSLATED, LIFTED = range(5)


@pytest.fixture(scope="module")
def scene_batch():
    """One start state and goal, set five times: as is, rotated about gravity, translated
    horizontally, rotated and translated, and lifted by 5 cm (not a symmetry)."""
    env = AntNavigation(batch_size=[5], seed=0, max_nodes=16)
    env.reset()
    angle, shift = 1.1, torch.tensor([3.7, -2.2, 0.0])
    c, s = math.cos(angle), math.sin(angle)
    root, yaw = torch.tensor([0.4, -0.3, 0.75]), 0.3
    goal = torch.tensor([2.5, 1.5, 0.0])
    joints = (torch.rand(16, 3, generator=torch.Generator().manual_seed(0)) - 0.5).numpy() * 0.6

    def rot(p):
        return torch.tensor([c * p[0] - s * p[1], s * p[0] + c * p[1], p[2]])

    def quat(z):
        return [math.cos(z / 2), 0, 0, math.sin(z / 2)]

    scenes = {
        ORIGINAL: (root, yaw, goal),
        ROTATED: (rot(root), yaw + angle, rot(goal)),
        TRANSLATED: (root + shift, yaw, goal + shift),
        ROTATED_TRANSLATED: (rot(root) + shift, yaw + angle, rot(goal) + shift),
        LIFTED: (root + torch.tensor([0.0, 0.0, 0.05]), yaw, goal),
    }
    for i, (r, z, g) in scenes.items():
        td = env.set_state(i, r.tolist(), quat(z), joints, g.tolist())
    yield env, td
    env.close()


def _pick(td, i):
    return td[i : i + 1].clone()


def _split(td):
    return _pick(td, ORIGINAL), _pick(td, ROTATED)


def _params(actor, td):
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        out = actor(td.clone())
    return tuple(out.get(k) for k in PARAM_KEYS + (keys.ACTION,))


def test_scene_batch_is_rotated(scene_batch):
    _, td = scene_batch
    a, b = _split(td)
    torch.testing.assert_close(a.get(keys.NODE_SCALARS), b.get(keys.NODE_SCALARS), atol=1e-4, rtol=0)
    assert max_abs_difference(a.get(keys.NODE_VECTORS), b.get(keys.NODE_VECTORS)) > 1e-2


def test_horizontal_translation_leaves_observation_unchanged(scene_batch):
    """Every observed vector is a difference: moving the scene sideways changes nothing."""
    _, td = scene_batch
    a, b = _pick(td, ORIGINAL), _pick(td, TRANSLATED)
    for key in (keys.NODE_SCALARS, keys.NODE_VECTORS, keys.NODE_POSITIONS, keys.GOAL):
        torch.testing.assert_close(a.get(key), b.get(key), atol=1e-4, rtol=0)
    lifted = _pick(td, LIFTED)  # negative control: height is observed, a vertical move shows
    assert max_abs_difference(a.get(keys.NODE_SCALARS), lifted.get(keys.NODE_SCALARS)) > 1e-2


@pytest.mark.parametrize("method,frame", [("equievo", None), ("equi", None), ("evo", "goal")])
@pytest.mark.parametrize("moved", [ROTATED_TRANSLATED, TRANSLATED])
def test_actions_and_value_unchanged_by_rotation_and_translation(scene_batch, method, frame, moved):
    env, td = scene_batch
    torch.manual_seed(1)  # seed 0's physical-parity actor barely sees the lift (1.2e-4)
    actor = make_actor(env, method=method, frame=frame)
    critic = make_critic(env, method=method, frame=frame)
    a, b, lifted = _pick(td, ORIGINAL), _pick(td, moved), _pick(td, LIFTED)
    atol = default_atol(torch.float32)
    assert max_abs_difference(_params(actor, a), _params(actor, b)) <= atol
    with torch.no_grad():
        va, vb = (critic(x).get(keys.STATE_VALUE) for x in (a, b))
    assert max_abs_difference(va, vb) <= atol
    # The check can fail: a body lifted by 5 cm is a new state, and the policy sees it.
    assert max_abs_difference(_params(actor, a), _params(actor, lifted)) > 10 * atol


@pytest.mark.parametrize("method,frame", [("equievo", None), ("equi", None), ("evo", "goal")])
def test_first_actions_unchanged_by_scene_rotation(scene_batch, method, frame):
    env, td = scene_batch
    torch.manual_seed(0)
    actor = make_actor(env, method=method, frame=frame)
    critic = make_critic(env, method=method, frame=frame)
    a, b = _split(td)
    atol = default_atol(torch.float32)
    assert max_abs_difference(_params(actor, a), _params(actor, b)) <= atol
    with torch.no_grad():
        va, vb = critic(a).get(keys.STATE_VALUE), critic(b).get(keys.STATE_VALUE)
    assert max_abs_difference(va, vb) <= atol


def test_plain_policy_changes_with_scene_rotation(scene_batch):
    env, td = scene_batch
    torch.manual_seed(0)
    actor = make_actor(env, method="plain")
    a, b = _split(td)
    assert max_abs_difference(_params(actor, a), _params(actor, b)) > 1e-3


def test_og3_invariance_on_env_observation(scene_batch):
    env, td = scene_batch
    # The formal reflection (every channel by R) is a symmetry of the paper's treatment; the
    # physical mirror is tested in tests/modules/test_physical_reflection.py.
    actor = make_actor(env, method="equievo", parity="paper")
    rot, _ = random_og3_element(torch.Generator().manual_seed(0), torch.float32, reflect=True)
    assert_invariant(lambda x: _params(actor, x), td, rot)


def test_custom_policy_steps_env(scene_batch):
    env, _ = scene_batch
    policy = make_custom_policy(num_nodes=16, num_scalars=env.observation_spec[keys.NODE_SCALARS].shape[-1])
    with torch.no_grad():
        rollout = env.rollout(3, policy, auto_reset=True)
    assert rollout.get(keys.LOG_PROB).shape == (5, 3)
    assert torch.isfinite(rollout.get(("next", keys.REWARD))).all()


def test_coevolution_actor_steps_env(scene_batch):
    env, _ = scene_batch
    actor = make_actor(env, method="equievo")
    with torch.no_grad():
        rollout = env.rollout(3, actor, auto_reset=True)
    assert rollout.get(keys.LOG_PROB).shape == (5, 3)
    assert torch.isfinite(rollout.get(keys.LOG_PROB)).all()
