"""AntsSumo observations, policies and rewards under O_g(3) about the arena's centre axis.

One physical scene (two ants with random hinge angles and velocities) is set twice:
as is, and rotated as a whole about the arena's vertical axis. Rotation is tested on
the physical scene; reflections through vertical planes are tested on the real
observation (``apply_og3``), because a mirrored hinged body is a different body (hinge
axes and angular velocities are pseudovectors, and a mirror flips hinge angles).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from equievo import keys
from equievo.envs.tasks.sumo.env import AntsSumo
from equievo.matches import AgentPolicies
from equievo.modules import make_actor, make_critic
from equievo.testing import apply_og3, default_atol, max_abs_difference, random_og3_element, rotation_z

N = 16
ANGLE = 1.3
#: Vector entries of one agent's observation (relative to ``td[keys.AGENTS]``) and their xyz axis.
AGENT_VECTORS = {keys.NODE_VECTORS: -2, keys.NODE_POSITIONS: -1, keys.GOAL: -1, keys.OPPONENT_VELOCITY[1:]: -1}


def _quat_mul(a, b):
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ]
    )


def _yaw(theta):
    return np.array([math.cos(theta / 2), 0.0, 0.0, math.sin(theta / 2)])


@pytest.fixture(scope="module")
def scene_pair():
    """Scene 0 as constructed, scene 1 the same scene rotated by ANGLE about the arena axis."""
    env = AntsSumo(batch_size=[2], seed=0, max_nodes=N, num_threads=2, friction_cone="elliptic")
    env.reset()
    rng = np.random.default_rng(1)
    rot = rotation_z(ANGLE, torch.float64).numpy()
    roots = [np.array([-1.1, 0.5, 1.05]), np.array([0.9, -0.7, 1.0])]
    tilt = rng.normal(size=(2, 4)) * np.array([1.0, 0.1, 0.1, 1.0])
    quats = [q / np.linalg.norm(q) for q in tilt]
    joints = [rng.uniform(-0.3, 0.3, size=(N, 3)) for _ in range(2)]
    _, data0, scene = env.scene(0)
    qvel = rng.normal(size=data0.qvel.shape)
    for i, (r, qs) in enumerate([(np.eye(3), quats), (rot, [_quat_mul(_yaw(ANGLE), q) for q in quats])]):
        env.set_state(i, [r @ p for p in roots], qs, joints, radius=3.3)
        _, data, _ = env.scene(i)
        data.qvel[:] = qvel
        for agent in scene:
            dof = agent.root_dof_adr
            data.qvel[dof : dof + 3] = r @ qvel[dof : dof + 3]  # world-frame linear velocity rotates
            # qvel[dof + 3 : dof + 6] is body-frame angular velocity: unchanged by a world rotation
        env._physics.forward([i])
    yield env, env.observe(), torch.tensor(rot, dtype=torch.float32)
    env.close()


def _agents(td, i):
    return td[keys.AGENTS][i : i + 1].clone()


def test_observation_scalars_invariant_and_vectors_rotate(scene_pair):
    _, td, rot = scene_pair
    a, b = _agents(td, 0), _agents(td, 1)
    torch.testing.assert_close(b.get(keys.NODE_SCALARS), a.get(keys.NODE_SCALARS), atol=1e-4, rtol=0)
    moved = apply_og3(a, rot, vector_keys=AGENT_VECTORS)
    for key in AGENT_VECTORS:
        torch.testing.assert_close(b.get(key), moved.get(key), atol=1e-4, rtol=0)
    # negative control: the vectors do change, so the check can fail
    assert max_abs_difference(a.get(keys.NODE_VECTORS), b.get(keys.NODE_VECTORS)) > 1e-1
    assert float(a.get(keys.OPPONENT_VELOCITY[1:]).norm(dim=-1).min()) > 0.1


def _act_and_value(actor, critic, td):
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        out = critic(actor(td.clone()))
    return out.get(keys.LOC), out.get(keys.ACTION), out.get(keys.STATE_VALUE)


def _networks(env, method, parity="physical"):
    torch.manual_seed(0)
    dims = env.graph_dims()
    actor = make_actor(method=method, parity=parity, plain_network="gnn", **dims)  # the graph networks' invariance
    critic = make_critic(
        method=method,
        num_scalars=dims["num_scalars"],
        num_vectors=dims["num_vectors"],
        parity=parity,
        plain_network="gnn",
    )
    return actor, critic


def test_equievo_action_and_value_unchanged_by_scene_rotation(scene_pair):
    env, td, _ = scene_pair
    actor, critic = _networks(env, "equievo")
    a, b = _agents(td, 0), _agents(td, 1)  # [1, 2] agents, flattened by the networks
    atol = default_atol(torch.float32)
    assert max_abs_difference(_act_and_value(actor, critic, a), _act_and_value(actor, critic, b)) <= atol
    # negative control: the plain (non-equivariant) networks see the rotation
    plain_actor, plain_critic = _networks(env, "plain")
    plain = [_act_and_value(plain_actor, plain_critic, x) for x in (a, b)]
    assert max_abs_difference(plain[0][0], plain[1][0]) > 1e-3
    assert max_abs_difference(plain[0][2], plain[1][2]) > 1e-4


@pytest.mark.parametrize("reflect", [True, False])
def test_equievo_invariant_under_og3_on_the_real_observation(scene_pair, reflect):
    env, td, _ = scene_pair
    # apply_og3 reflects every channel formally: the paper's symmetry (the physical mirror,
    # which maps pseudovectors to -R z, is tested in tests/modules/test_physical_reflection.py)
    actor, critic = _networks(env, "equievo", "paper" if reflect else "physical")
    g, _ = random_og3_element(torch.Generator().manual_seed(4), torch.float32, reflect=reflect)
    a = _agents(td, 0)
    moved = apply_og3(a, g, vector_keys=AGENT_VECTORS)
    atol = default_atol(torch.float32)
    assert max_abs_difference(_act_and_value(actor, critic, a), _act_and_value(actor, critic, moved)) <= atol
    plain_actor, plain_critic = _networks(env, "plain")
    plain = [_act_and_value(plain_actor, plain_critic, x) for x in (a, moved)]
    assert max_abs_difference(plain[0][0], plain[1][0]) > 1e-3


def test_agent_policies_on_the_whole_group_equal_per_agent_calls(scene_pair):
    env, td, _ = scene_pair
    actor, _ = _networks(env, "equievo")
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        shared = AgentPolicies(actor)(td.clone())
        split = AgentPolicies([actor, actor])(td.clone())
    torch.testing.assert_close(shared[(keys.AGENTS, keys.LOC)], split[(keys.AGENTS, keys.LOC)])
    torch.testing.assert_close(shared[keys.AGENT_ACTION], split[keys.AGENT_ACTION])


def test_rewards_unchanged_by_scene_rotation(scene_pair):
    """With elliptic friction cones the physics is itself rotation invariant (MuJoCo's default
    pyramidal cone has facets fixed in world-aligned contact frames and is not)."""
    env, td, _ = scene_pair
    action = (torch.rand(1, 2, N, 3, generator=torch.Generator().manual_seed(2)) * 2 - 1).expand(2, 2, N, 3)
    step = td.clone(False)
    step.set(keys.AGENT_ACTION, action.clone())
    nxt = env.step(step)["next"]
    terms = nxt[keys.AGENT_REWARD_TERMS]
    for name in env.reward_terms:
        torch.testing.assert_close(terms[name][1], terms[name][0], atol=1e-4, rtol=1e-5)
    assert float(terms["move"].abs().max()) + float(terms["push"].abs().max()) > 0.1
    torch.testing.assert_close(nxt[keys.AGENT_NODE_SCALARS][1], nxt[keys.AGENT_NODE_SCALARS][0], atol=1e-4, rtol=0)
    assert env.scene(0)[1].ncon > 0  # feet touch the arena: the contacts are part of the check
