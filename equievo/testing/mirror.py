"""The physical mirror of a body and of its MuJoCo state (docs/design.md, "Reflections").

A world mirror ``R`` is a reflection through a vertical plane (``det R = -1``,
``R g = g``). A MuJoCo body frame is a rotation, and ``R Q`` is not one, so the
mirrored body cannot simply carry the reflected frames: it is a *different* body, the
mirror image, whose frames are ``Q' = R Q S`` with the fixed body-frame mirror
``S = BODY_MIRROR = diag(1, -1, 1)`` (left and right swap, forward and up stay).

Construction of the mirrored body (``mirror_morphology``), node by node, same tree
and node order:

* bone ``b' = S b`` (parent frame), radius and gear unchanged;
* hinge axis ``a' = -S a`` (``det(S) S a``: the axis maps as a pseudovector, as
  ``z x d`` does, the rule of the four-leg and ant ankles);
* hinge range unchanged, so hinge angle, velocity and torque keep their values.

A state of the body maps to the state of the mirrored body (``mirror_state``) with
``x' = R x``, ``Q' = R Q S``, every hinge angle and velocity unchanged, linear
velocity ``R v`` and angular velocity ``-R w`` (body frame: ``-S w_body``). Then every
body of the mirror is at the mirror image of the original body, and the two scenes
obey mirrored dynamics under the same hinge controls. The alternative construction
``a' = S a`` gives the same physical body with every hinge angle, velocity, range and
control negated (``range' = [-high, -low]``); ``hinge_sign=-1`` builds it.

``scene_observation`` compiles one body, sets a state and returns the float64 graph
observation with everything the networks read; ``mirrored_observations`` does so for
a body and its mirror image. ``body_state_of`` reads the per-node ``BodyState`` of
one agent straight from an ``MjData`` in float64 (``mj_objectVelocity`` in world orientation, independent of
``BatchedPhysics``' batched gathers), for exact checks.
"""

from __future__ import annotations

import mujoco
import numpy as np
import torch
from tensordict import TensorDict

from equievo import keys
from equievo.envs.morphology.observation import BodyState, graph_observation
from equievo.envs.morphology.tree import Hinge, Morphology, Node
from equievo.envs.scene.builder import AgentIndex, SceneOptions, compile_scene
from equievo.episode import Stage

BODY_MIRROR = np.diag([1.0, -1.0, 1.0])
"""``S``: the body-frame mirror of the mirrored body's construction (y -> -y)."""


def vertical_mirror(angle: float) -> np.ndarray:
    """The reflection through the vertical plane whose normal has yaw ``angle``.

    Args:
        angle: yaw of the plane's (horizontal) normal ``n``, radians.

    Returns:
        ``[3, 3]`` float64 ``R = I - 2 n n^T`` (``det R = -1``, ``R e_z = e_z``).
    """
    n = np.array([np.cos(angle), np.sin(angle), 0.0])
    return np.eye(3) - 2.0 * np.outer(n, n)


def mirror_morphology(morphology: Morphology, hinge_sign: int = 1) -> Morphology:
    """The mirror-image body (module docstring): bones ``S b``, hinge axes ``-S a``.

    Args:
        morphology: the body.
        hinge_sign: ``1``: axes ``-S a`` (pseudovector rule, angles and controls kept);
            ``-1``: axes ``S a`` with ranges ``[-high, -low]`` (angles and controls negated).

    Returns:
        The mirrored morphology (same tree, node order and names).

    Raises:
        ValueError: ``hinge_sign`` is not 1 or -1.
    """
    if hinge_sign not in (1, -1):
        raise ValueError(f"mirror_morphology argument 'hinge_sign': expected 1 or -1, got {hinge_sign}")
    s = BODY_MIRROR

    def hinge(h: Hinge) -> Hinge:
        axis = tuple(float(a) for a in -hinge_sign * (s @ np.asarray(h.axis, dtype=float)))
        low, high = (float(r) for r in h.range)
        rng = (low, high) if hinge_sign == 1 else (-high, -low)
        return Hinge(axis=axis, range=rng, gear=h.gear)  # type: ignore[arg-type]

    nodes = [
        Node(
            parent=node.parent,
            bone=tuple(float(b) for b in s @ np.asarray(node.bone, dtype=float)),  # type: ignore[arg-type]
            radius=node.radius,
            hinges=[hinge(h) for h in node.hinges],
            name=node.name,
        )
        for node in morphology.nodes
    ]
    return Morphology(nodes)


def _quat_to_mat(quat: np.ndarray) -> np.ndarray:
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, quat)
    return mat.reshape(3, 3)


def _mat_to_quat(mat: np.ndarray) -> np.ndarray:
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, mat.reshape(-1))
    return quat


def mirror_state(
    qpos: np.ndarray,
    qvel: np.ndarray,
    source: AgentIndex,
    target: AgentIndex,
    mirror: np.ndarray,
    node_map: np.ndarray | None = None,
    hinge_sign: int = 1,
) -> tuple[np.ndarray, np.ndarray]:
    """The mirrored scene's ``qpos`` / ``qvel`` for one agent (module docstring).

    Args:
        qpos: ``[nq]`` state of the source model.
        qvel: ``[nv]``.
        source: the agent in the source model.
        target: the agent in the target model (its model holds the mirror body).
        mirror: ``[3, 3]`` world reflection ``R`` (``vertical_mirror``).
        node_map: ``[n]`` target node of each source node: identity for the body built
            by ``mirror_morphology``; a permutation when the target is the same
            symmetric body (the four-leg ant: legs swapped left-right).
        hinge_sign: the construction's ``hinge_sign`` (angles times it).

    Returns:
        ``(qpos', qvel')`` of the target model (entries of other joints zero).
    """
    n = source.num_nodes
    node_map = np.arange(n) if node_map is None else np.asarray(node_map)
    s = BODY_MIRROR
    nq = int(max(target.qpos_adr.max(), target.root_qpos_adr + 6)) + 1
    nv = int(max(target.dof_adr.max(), target.root_dof_adr + 5)) + 1
    out_q, out_v = np.zeros(nq), np.zeros(nv)
    q0, v0 = source.root_qpos_adr, source.root_dof_adr
    t0, u0 = target.root_qpos_adr, target.root_dof_adr
    out_q[t0 : t0 + 3] = mirror @ qpos[q0 : q0 + 3]
    rot = _quat_to_mat(qpos[q0 + 3 : q0 + 7])
    out_q[t0 + 3 : t0 + 7] = _mat_to_quat(mirror @ rot @ s)
    out_v[u0 : u0 + 3] = mirror @ qvel[v0 : v0 + 3]  # free joint: world linear velocity
    out_v[u0 + 3 : u0 + 6] = -(s @ qvel[v0 + 3 : v0 + 6])  # body-frame angular velocity
    for i in range(n):
        for k in range(source.qpos_adr.shape[1]):
            if source.qpos_adr[i, k] < 0:
                continue
            j = node_map[i]
            out_q[target.qpos_adr[j, k]] = hinge_sign * qpos[source.qpos_adr[i, k]]
            out_v[target.dof_adr[j, k]] = hinge_sign * qvel[source.dof_adr[i, k]]
    return out_q, out_v


def body_state_of(
    model: mujoco.MjModel, data: mujoco.MjData, agent: AgentIndex, max_nodes: int, dtype=torch.float64
) -> BodyState:
    """One agent's ``BodyState`` ``[1, max_nodes]`` read from ``data`` (run ``mj_forward`` first).

    Velocities are ``mj_objectVelocity`` of each body frame in world orientation
    (``mjOBJ_XBODY``: at the body origin, as the env's observation; ``mjOBJ_BODY`` would
    measure at the centre of mass); hinge entries are zero where a node has fewer hinges;
    padding zero.

    Args:
        model: the compiled scene.
        data: its data, kinematics and velocities current.
        agent: the agent's index.
        max_nodes: padded node count ``N``.
        dtype: output dtype.

    Returns:
        The state, batch size 1.
    """
    n, h = agent.num_nodes, agent.qpos_adr.shape[1]
    position = np.zeros((max_nodes, 3))
    rotation = np.zeros((max_nodes, 3, 3))
    linear = np.zeros((max_nodes, 3))
    angular = np.zeros((max_nodes, 3))
    angle = np.zeros((max_nodes, h))
    speed = np.zeros((max_nodes, h))
    velocity = np.zeros(6)
    for i in range(n):
        body = int(agent.body_id[i])
        position[i] = data.xpos[body]
        rotation[i] = data.xmat[body].reshape(3, 3)
        mujoco.mj_objectVelocity(model, data, mujoco.mjtObj.mjOBJ_XBODY, body, velocity, 0)  # at the origin
        angular[i], linear[i] = velocity[:3], velocity[3:]
        for k in range(h):
            if agent.qpos_adr[i, k] >= 0:
                angle[i, k] = data.qpos[agent.qpos_adr[i, k]]
                speed[i, k] = data.qvel[agent.dof_adr[i, k]]

    def t(x: np.ndarray) -> torch.Tensor:
        return torch.as_tensor(x, dtype=dtype).unsqueeze(0)

    return BodyState(t(position), t(rotation), t(linear), t(angular), t(angle), t(speed))


def scene_observation(
    morphology: Morphology,
    qpos: np.ndarray,
    qvel: np.ndarray,
    target: np.ndarray,
    max_nodes: int = 16,
    options: SceneOptions | None = None,
) -> TensorDict:
    """The float64 observation of one body in a given state (control stage).

    Args:
        morphology: the body (compiled here, alone in the scene).
        qpos: ``[nq]`` state of the compiled model.
        qvel: ``[nv]``.
        target: ``[3]`` world position of the goal.
        max_nodes: padded node count ``N``.
        options: scene settings (default ``SceneOptions()``).

    Returns:
        TensorDict ``[1]`` with the ``keys.OBSERVATION`` entries (graph observation,
        gravity ``(0, 0, -1)``, actuator mask), ``keys.MORPHOLOGY`` and ``keys.STAGE``
        (CONTROL), all floats float64.
    """
    model, index = compile_scene([morphology], options, max_nodes=max_nodes)
    data = mujoco.MjData(model)
    data.qpos[:] = qpos
    data.qvel[:] = qvel
    mujoco.mj_forward(model, data)
    state = body_state_of(model, data, index[0], max_nodes)
    shape = morphology.to_tensordict(max_nodes).unsqueeze(0)
    shape = shape.apply(lambda x: x.double() if x.is_floating_point() else x)
    goal = torch.as_tensor(np.asarray(target, dtype=float)).unsqueeze(0)
    obs = graph_observation(state, shape, goal, dtype=torch.float64)
    td = TensorDict({keys.MORPHOLOGY: shape}, batch_size=[1])
    for name, value in obs.items():
        td.set((keys.OBSERVATION, name), value)
    td.set(keys.GRAVITY, torch.tensor([[0.0, 0.0, -1.0]], dtype=torch.float64))
    td.set(keys.ACTUATOR_MASK, td.get(keys.JOINT_MASK).clone())
    td.set(keys.STAGE, torch.full((1,), int(Stage.CONTROL), dtype=torch.long))
    return td


def mirrored_observations(
    morphology: Morphology,
    qpos: np.ndarray,
    qvel: np.ndarray,
    target: np.ndarray,
    mirror: np.ndarray,
    max_nodes: int = 16,
    hinge_sign: int = 1,
) -> tuple[TensorDict, TensorDict]:
    """``scene_observation`` of a body in a state and of its mirror image in the mirrored state.

    Args:
        morphology: the body.
        qpos: ``[nq]`` its state. qvel: ``[nv]``.
        target: ``[3]`` goal (mirrored too).
        mirror: ``[3, 3]`` world reflection (``vertical_mirror``).
        max_nodes: padded node count.
        hinge_sign: construction of the mirror body (``mirror_morphology``).

    Returns:
        The two float64 observations (node ``i`` of the second is the mirror of node ``i``).
    """
    mirrored = mirror_morphology(morphology, hinge_sign)
    _, index = compile_scene([morphology], max_nodes=max_nodes)
    _, mirror_index = compile_scene([mirrored], max_nodes=max_nodes)
    qpos2, qvel2 = mirror_state(qpos, qvel, index[0], mirror_index[0], mirror, hinge_sign=hinge_sign)
    return (
        scene_observation(morphology, qpos, qvel, target, max_nodes),
        scene_observation(mirrored, qpos2, qvel2, mirror @ np.asarray(target, dtype=float), max_nodes),
    )


__all__ = [
    "BODY_MIRROR",
    "body_state_of",
    "mirror_morphology",
    "mirror_state",
    "mirrored_observations",
    "scene_observation",
    "vertical_mirror",
]
