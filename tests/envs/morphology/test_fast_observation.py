"""The fast observation paths against the plain computations they replace.

``_plain_graph_observation`` and ``_plain_body_state`` are the straightforward
versions (the observation as one masked stack of all channels from the morphology;
the state read element by element from each ``MjData``); the library's batched paths
(morphology statics computed once, channels written in place, one flat gather of the
per-body buffer) must give the same float32 values bit for bit.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tensordict import TensorDictBase

from equievo import keys
from equievo.envs import AntNavigation, preset
from equievo.envs.morphology.observation import (
    BodyState,
    graph_observation,
    graph_observation_from_statics,
    morphology_statics,
    rest_pose_state,
)
from equievo.envs.morphology.tree import (
    BONE_KEY,
    DEPTH_KEY,
    GEAR_KEY,
    JOINT_AXIS_KEY,
    JOINT_MASK_KEY,
    JOINT_RANGE_KEY,
    NODE_MASK_KEY,
    RADIUS_KEY,
    stack_morphologies,
)
from equievo.envs.scene.builder import SceneOptions, compile_scene
from equievo.envs.scene.physics import BatchedPhysics

N = 32
NAMES = ["ant", "humanoid", "atomic", "ant"]


def _plain_graph_observation(state, morphology: TensorDictBase, target, target_valid=None):
    """The observation as one masked stack of every channel (the reference)."""
    mask = morphology[NODE_MASK_KEY]
    joint_mask = morphology[JOINT_MASK_KEY]
    bone = morphology[BONE_KEY].float()
    axis = morphology[JOINT_AXIS_KEY].float()
    node_f = mask.unsqueeze(-1).float()
    hinge_f = joint_mask.float()
    rot = state.rotation
    root = state.position[:, 0]
    rel = (state.position - root.unsqueeze(1)) * node_f
    goal = target - root
    to_target = target.unsqueeze(1) - state.position
    if target_valid is not None:
        valid = target_valid.view(-1, 1).float()
        goal = goal * valid
        to_target = to_target * valid.unsqueeze(-1)
    bone_world = torch.matmul(rot, bone.unsqueeze(-1)).squeeze(-1)
    axes_world = torch.matmul(rot, axis.transpose(-1, -2)) * hinge_f.unsqueeze(2)
    vectors = torch.cat(
        [
            torch.stack([rel, state.linear_velocity, state.angular_velocity, bone_world, to_target], dim=-1),
            axes_world,
            rot[..., :, 0:1],
        ],
        dim=-1,
    ) * node_f.unsqueeze(-1)
    n = mask.shape[1]
    is_root = (torch.arange(n) == 0).unsqueeze(0) & mask
    scalars = (
        torch.cat(
            [
                state.joint_position * hinge_f,
                state.joint_velocity * hinge_f,
                hinge_f,
                state.position[..., 2:3],
                bone,
                bone.norm(dim=-1, keepdim=True),
                morphology[RADIUS_KEY].float().unsqueeze(-1),
                morphology[GEAR_KEY].float(),
                morphology[JOINT_RANGE_KEY].float().flatten(-2),
                morphology[DEPTH_KEY].float().unsqueeze(-1),
                is_root.float().unsqueeze(-1),
            ],
            dim=-1,
        )
        * node_f
    )
    return {"node_scalars": scalars, "node_vectors": vectors, "node_positions": rel, "goal": goal}


def _plain_body_state(phys: BatchedPhysics) -> BodyState:
    """The per-node state read element by element from each ``MjData`` (float64, then float32)."""
    b = phys.batch_size
    out = {name: np.zeros((b, N, 3)) for name in ("position", "linear", "angular", "qpos", "qvel")}
    rotation = np.zeros((b, N, 3, 3))
    rotation[:] = np.eye(3)  # padding reads the world body, whose frame is the identity
    for i, (d, index) in enumerate(zip(phys.datas, phys.indices, strict=True)):
        com = d.subtree_com[index.root_body_id]
        for node in range(N):
            body = max(int(index.body_id[node]), 0)
            position = d.xpos[body]
            angular, linear = d.cvel[body, :3], d.cvel[body, 3:]
            out["position"][i, node] = position
            rotation[i, node] = d.xmat[body].reshape(3, 3)
            out["angular"][i, node] = angular
            tl = torch.from_numpy(linear.copy()) + torch.cross(
                torch.from_numpy(angular.copy()), torch.from_numpy(position - com), dim=-1
            )
            out["linear"][i, node] = tl.numpy()
            for k in range(3):
                out["qpos"][i, node, k] = d.qpos[max(int(index.qpos_adr[node, k]), 0)]
                out["qvel"][i, node, k] = d.qvel[max(int(index.dof_adr[node, k]), 0)]
    f32 = {name: torch.from_numpy(a).float() for name, a in out.items()}
    return BodyState(
        f32["position"], torch.from_numpy(rotation).float(), f32["linear"], f32["angular"], f32["qpos"], f32["qvel"]
    )


def _stepped_physics(seed: int = 0, steps: int = 12) -> BatchedPhysics:
    phys = BatchedPhysics(len(NAMES), N, frame_skip=3, num_threads=2)
    for i, name in enumerate(NAMES):
        model, scene = compile_scene([preset(name)], SceneOptions(density=1000.0), max_nodes=N)
        data = phys.set_element(i, model, scene[0])
        data.qpos[2] = 0.6 + 0.3 * i
    phys.forward(range(len(NAMES)))
    rng = np.random.default_rng(seed)
    for _ in range(steps):
        phys.set_control(rng.uniform(-1, 1, (len(NAMES), N * 3)))
        phys.step(np.ones(len(NAMES), dtype=bool))
    return phys


def _assert_bitwise(fast: dict, plain: dict) -> None:
    for name in plain:
        assert fast[name].shape == plain[name].shape and fast[name].dtype == plain[name].dtype, name
        assert torch.equal(fast[name], plain[name]), f"{name}: max |diff| {(fast[name] - plain[name]).abs().max()}"


def test_body_state_gather_equals_per_element_reads():
    phys = _stepped_physics()
    fast, plain = phys.body_state(), _plain_body_state(phys)
    for name in ("position", "rotation", "angular_velocity", "joint_position", "joint_velocity"):
        assert torch.equal(getattr(fast, name), getattr(plain, name)), name
    torch.testing.assert_close(fast.linear_velocity, plain.linear_velocity, rtol=1e-6, atol=1e-6)
    assert fast.position.abs().sum() > 0 and fast.linear_velocity.abs().sum() > 0  # a real state
    phys.close()


@pytest.mark.parametrize("valid", [None, [True, False, True, False]])
def test_observation_from_statics_equals_plain_stack(valid):
    phys = _stepped_physics(seed=1)
    state = phys.body_state()
    morphology = stack_morphologies([preset(name) for name in NAMES], N)
    target = torch.randn(len(NAMES), 3, generator=torch.Generator().manual_seed(0))
    target_valid = None if valid is None else torch.tensor(valid)
    plain = _plain_graph_observation(state, morphology, target, target_valid)
    _assert_bitwise(graph_observation_from_statics(state, morphology_statics(morphology), target, target_valid), plain)
    _assert_bitwise(graph_observation(state, morphology, target, target_valid), plain)
    phys.close()


def test_observation_from_statics_equals_plain_stack_at_rest_pose():
    morphology = stack_morphologies([preset(name) for name in NAMES], N)
    state = rest_pose_state(morphology)
    target = torch.zeros(len(NAMES), 3)
    valid = torch.zeros(len(NAMES), dtype=torch.bool)
    plain = _plain_graph_observation(state, morphology, target, valid)
    _assert_bitwise(graph_observation_from_statics(state, morphology_statics(morphology), target, valid), plain)


def test_negative_control_stale_statics_differ():
    # Statics of another morphology give another observation: the comparison can fail.
    phys = _stepped_physics(seed=2)
    state = phys.body_state()
    morphology = stack_morphologies([preset(name) for name in NAMES], N)
    other = stack_morphologies([preset(name) for name in ["humanoid", "ant", "ant", "atomic"]], N)
    target = torch.zeros(len(NAMES), 3)
    fast = graph_observation_from_statics(state, morphology_statics(other), target)
    plain = _plain_graph_observation(state, morphology, target)
    assert not torch.equal(fast["node_scalars"], plain["node_scalars"])
    phys.close()


def _env_observation_is_plain(env: AntNavigation, td) -> None:
    state, _ = env._state()
    plain = _plain_graph_observation(state, env._morph, env._target)
    assert torch.equal(td[keys.NODE_SCALARS], plain["node_scalars"])
    assert torch.equal(td[keys.NODE_VECTORS], plain["node_vectors"])
    assert torch.equal(td[keys.NODE_POSITIONS], plain["node_positions"])
    assert torch.equal(td[keys.GOAL], plain["goal"])


def test_env_statics_follow_morphology_edits():
    # The env hands its morphology out in the observation: a caller replacing a leaf or
    # editing one in place must not leave the cached statics stale.
    env = AntNavigation(batch_size=[2], seed=0, num_threads=1)
    td = env.reset()
    _env_observation_is_plain(env, td)
    td[keys.RADIUS] = td[keys.RADIUS] * 1.5  # replaces the leaf of env._morph
    _env_observation_is_plain(env, env.observe())
    env._morph[BONE_KEY].mul_(0.5)  # in place
    _env_observation_is_plain(env, env.observe())
    td.set(keys.ACTION, torch.zeros(2, N, 3))
    _, td = env.step_and_maybe_reset(td)
    _env_observation_is_plain(env, td)
    env.close()


def test_env_observation_equals_plain_along_a_rollout():
    env = AntNavigation(batch_size=[4], morphology=["ant", "humanoid", "ant", "atomic"], seed=3, num_threads=2)
    g = torch.Generator().manual_seed(0)
    td = env.reset()
    resets = 0
    for _ in range(40):
        td.set(keys.ACTION, torch.rand(4, N, 3, generator=g) * 2 - 1)
        out, td = env.step_and_maybe_reset(td)
        resets += int(out["next", keys.DONE].sum())
        _env_observation_is_plain(env, td)
    assert resets > 0  # partial resets were exercised
    env.close()
