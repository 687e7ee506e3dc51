"""Builds MuJoCo scenes from morphologies with ``mujoco.MjSpec``.

One scene holds a floor, a light, optionally a goal marker and a cylinder arena, and
one or several agents. Each agent is a morphology (``equievo.envs.morphology.tree``) under a
name prefix (``"agent0/"`` ...): a root body with a free joint and a torso sphere, one
body per node placed at the end of its parent's bone, a capsule limb from the body
origin to the bone, the node's hinges at the body origin and one motor per hinge
(gear from the morphology, ctrlrange [-1, 1]). Coordinates are local, angles radians,
inertia is computed from the geoms with ``SceneOptions.density``.

Contacts: every agent collides with the floor, the arena and the other agents. Within
one agent there is no self-collision by default (like the gym/Transform2Act ant, whose
legs all start inside the torso); ``SceneOptions.self_collision=True`` enables it except
between a body and its parent (MuJoCo's default filter) and between siblings (which
share their attachment point). Collision bits: floor and arena use bit 0, agent ``i``
uses bit ``i + 1`` as ``contype`` and all other bits as ``conaffinity``.

In the compiled model's ``qpos0`` every agent stands at its rest height with its
hinges at 0, agents spread along x by ``SceneOptions.agent_spacing``.
"""

from __future__ import annotations

import logging
import math
import re
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import Literal

import mujoco
import numpy as np

from equievo.envs.morphology.tree import MAX_HINGES, MAX_NODES, Morphology, MorphologyError

logger = logging.getLogger(__name__)

_INTEGRATORS = {
    "Euler": mujoco.mjtIntegrator.mjINT_EULER,
    "RK4": mujoco.mjtIntegrator.mjINT_RK4,
    "implicit": mujoco.mjtIntegrator.mjINT_IMPLICIT,
    "implicitfast": mujoco.mjtIntegrator.mjINT_IMPLICITFAST,
}
#: MuJoCo's friction cones by the name ``SceneOptions.friction_cone`` takes.
FRICTION_CONES = {"pyramidal": mujoco.mjtCone.mjCONE_PYRAMIDAL, "elliptic": mujoco.mjtCone.mjCONE_ELLIPTIC}
_MAX_AGENTS = 30
_FLOOR_BIT = 1
GOAL_BODY = "goal"
"""Name of the goal marker's mocap body."""
FLOOR_GEOM = "floor"
ARENA_GEOM = "arena"


@dataclass
class SceneOptions:
    """Scene and physics settings shared by every agent of a scene.

    Attributes:
        timestep: physics timestep in seconds (the paper's code: 0.003).
        integrator: MuJoCo integrator.
        friction_cone: MuJoCo's friction cone, ``"pyramidal"`` (its default, the paper's
            code) or ``"elliptic"`` (physics exactly invariant under rotations about the
            vertical and mirror images; docs/design.md §"Friction cone").
        gravity: gravity vector.
        floor_size: half side of the square floor plane (m).
        floor_texture: draw a checker texture on the floor (rendering only).
        goal_marker: add a non-colliding mocap body ``"goal"`` (sphere and site).
        goal_size: radius of the goal marker sphere.
        arena_radius: radius of a cylinder arena centred at the origin (Ants Sumo);
            ``None`` for none.
        arena_height: height of the arena cylinder (its top is at ``z = arena_height``).
        density: limb density in kg/m^3 (5.0: the gym/Transform2Act ant; a humanoid
            wants ~1000).
        friction: sliding, torsional, rolling friction of every geom.
        joint_damping: damping of every hinge.
        joint_armature: armature of every hinge.
        ctrl_range: ``None`` (no actuator limit: the env's ``[-1, 1]`` clamp is the
            limit) or ``c > 0``: every motor is ``ctrllimited`` to ``[-c, c]``, so MuJoCo
            clamps the control further (the paper's code's humanoid: 0.4, its
            ``dev_humanoid_body.xml``).
        self_collision: let the limbs of one agent collide (not with parent or siblings).
        agent_spacing: distance along x between agents in ``qpos0``.
        camera_distance: horizontal distance of each agent's tracking camera.
        camera_height: height of each agent's tracking camera above its root.
        offscreen_size: ``(width, height)`` of the offscreen framebuffer.
    """

    timestep: float = 0.003
    integrator: Literal["RK4", "Euler", "implicit", "implicitfast"] = "RK4"
    friction_cone: Literal["pyramidal", "elliptic"] = "pyramidal"
    gravity: tuple[float, float, float] = (0.0, 0.0, -9.81)
    floor_size: float = 50.0
    floor_texture: bool = True
    goal_marker: bool = True
    goal_size: float = 0.15
    arena_radius: float | None = None
    arena_height: float = 0.5
    density: float = 5.0
    friction: tuple[float, float, float] = (1.0, 0.5, 0.5)
    joint_damping: float = 1.0
    joint_armature: float = 1.0
    ctrl_range: float | None = None
    self_collision: bool = False
    agent_spacing: float = 2.0
    camera_distance: float = 4.0
    camera_height: float = 2.5
    offscreen_size: tuple[int, int] = (640, 480)

    def __post_init__(self) -> None:
        if self.integrator not in _INTEGRATORS:
            raise ValueError(
                f"SceneOptions field 'integrator': expected one of {sorted(_INTEGRATORS)}, got {self.integrator!r}"
            )
        if self.friction_cone not in FRICTION_CONES:
            raise ValueError(
                f"SceneOptions field 'friction_cone': expected one of {sorted(FRICTION_CONES)}, "
                f"got {self.friction_cone!r}"
            )
        for name in ("timestep", "floor_size", "density", "goal_size", "arena_height"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"SceneOptions field {name!r}: expected a finite positive value, got {value}")
        if self.ctrl_range is not None and not (math.isfinite(self.ctrl_range) and self.ctrl_range > 0):
            raise ValueError(
                f"SceneOptions field 'ctrl_range': expected None or a finite value > 0, got {self.ctrl_range}"
            )
        if self.arena_radius is not None and not (math.isfinite(self.arena_radius) and self.arena_radius > 0):
            raise ValueError(f"SceneOptions field 'arena_radius': expected None or > 0, got {self.arena_radius}")


@dataclass
class AgentIndex:
    """Where one agent lives in a compiled model; node arrays padded with -1 to ``max_nodes``.

    Attributes:
        name: the agent's name (element names start with ``name + "/"``).
        num_nodes: number of real nodes.
        body_id: ``[N]`` body id per node (node 0: the root body).
        qpos_adr: ``[N, 3]`` qpos address of hinge k of node i (-1 where absent; root row -1).
        dof_adr: ``[N, 3]`` dof address of hinge k of node i.
        actuator_id: ``[N, 3]`` actuator id of hinge k of node i.
        root_body_id: the root body id.
        root_qpos_adr: first of the 7 free-joint qpos entries (position, then wxyz quaternion).
        root_dof_adr: first of the 6 free-joint dofs (linear, then angular).
        geom_ids: ids of every geom of the agent.
        camera_id: id of the agent's tracking camera.
        rest_height: root height at which the lowest point of the rest pose (hinges at 0)
            touches ``z = 0`` (add ``arena_height`` to stand on an arena).
    """

    name: str
    num_nodes: int
    body_id: np.ndarray
    qpos_adr: np.ndarray
    dof_adr: np.ndarray
    actuator_id: np.ndarray
    root_body_id: int
    root_qpos_adr: int
    root_dof_adr: int
    geom_ids: np.ndarray
    camera_id: int
    rest_height: float


@dataclass
class SceneIndex(Sequence):
    """Index of a compiled scene. Behaves as the list of its ``AgentIndex`` entries.

    Attributes:
        agents: one ``AgentIndex`` per agent, in build order.
        goal_mocap_id: mocap index of the goal marker (``data.mocap_pos[goal_mocap_id]``),
            -1 without a goal marker.
        goal_body_id: body id of the goal marker, -1 without.
        camera_ids: tracking camera id per agent.
        floor_geom_id: the floor plane's geom id.
        arena_geom_id: the arena cylinder's geom id, -1 without.
    """

    agents: list[AgentIndex]
    goal_mocap_id: int = -1
    goal_body_id: int = -1
    camera_ids: list[int] = field(default_factory=list)
    floor_geom_id: int = -1
    arena_geom_id: int = -1

    def __getitem__(self, i):  # type: ignore[override]
        return self.agents[i]

    def __len__(self) -> int:
        return len(self.agents)

    def __iter__(self) -> Iterator[AgentIndex]:
        return iter(self.agents)


def _agent_names(agents: Sequence[Morphology], names: Sequence[str] | None) -> list[str]:
    if names is None:
        return [f"agent{i}" for i in range(len(agents))]
    names = list(names)
    if len(names) != len(agents):
        raise ValueError(f"build_scene argument 'names': expected {len(agents)} names, got {len(names)}")
    if len(set(names)) != len(names) or any(not n or "/" in n for n in names):
        raise ValueError(f"build_scene argument 'names': expected distinct non-empty names without '/', got {names}")
    return names


def _node_body_names(agent: str, morphology: Morphology) -> list[str]:
    names = [f"{agent}/{n.name}" if n.name else f"{agent}/node{i}" for i, n in enumerate(morphology.nodes)]
    if len(set(names)) != len(names):
        dup = next(i for i, n in enumerate(names) if names.index(n) != i)
        raise MorphologyError(f"agent '{agent}' node {dup} field 'name': duplicate name {morphology.nodes[dup].name!r}")
    return names


def _add_world(spec: mujoco.MjSpec, options: SceneOptions) -> None:
    spec.compiler.degree = False
    spec.compiler.inertiafromgeom = mujoco.mjtInertiaFromGeom.mjINERTIAFROMGEOM_TRUE
    spec.option.timestep = options.timestep
    spec.option.integrator = _INTEGRATORS[options.integrator]
    spec.option.cone = FRICTION_CONES[options.friction_cone]
    spec.option.gravity = list(options.gravity)
    spec.visual.global_.offwidth, spec.visual.global_.offheight = options.offscreen_size
    world = spec.worldbody
    floor = world.add_geom(
        name=FLOOR_GEOM,
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        size=[options.floor_size, options.floor_size, 0.1],
        contype=_FLOOR_BIT,
        conaffinity=_FLOOR_BIT,
        friction=list(options.friction),
        rgba=[0.8, 0.8, 0.8, 1.0],
    )
    if options.floor_texture:
        spec.add_texture(
            name="grid",
            type=mujoco.mjtTexture.mjTEXTURE_2D,
            builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
            width=32,
            height=32,
            rgb1=[0.2, 0.3, 0.4],
            rgb2=[0.1, 0.2, 0.3],
        )
        material = spec.add_material(name="grid", texrepeat=[1.0, 1.0], texuniform=True, reflectance=0.1)
        material.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "grid"
        floor.material = "grid"
        floor.rgba = [1.0, 1.0, 1.0, 1.0]
    world.add_light(
        name="sun",
        type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL,
        pos=[0.0, 0.0, 10.0],
        dir=[0.0, 0.0, -1.0],
        diffuse=[0.8, 0.8, 0.8],
        castshadow=False,
    )
    if options.arena_radius is not None:
        world.add_geom(
            name=ARENA_GEOM,
            type=mujoco.mjtGeom.mjGEOM_CYLINDER,
            size=[options.arena_radius, options.arena_height / 2, 0.0],
            pos=[0.0, 0.0, options.arena_height / 2],
            contype=_FLOOR_BIT,
            conaffinity=_FLOOR_BIT,
            friction=list(options.friction),
            rgba=[0.6, 0.5, 0.4, 1.0],
        )
    if options.goal_marker:
        goal = world.add_body(name=GOAL_BODY, mocap=True, pos=[0.0, 0.0, options.goal_size])
        goal.add_geom(
            name=f"{GOAL_BODY}/marker",
            type=mujoco.mjtGeom.mjGEOM_SPHERE,
            size=[options.goal_size, 0.0, 0.0],
            contype=0,
            conaffinity=0,
            rgba=[0.9, 0.1, 0.1, 0.6],
        )
        goal.add_site(name=f"{GOAL_BODY}/site", size=[0.02, 0.0, 0.0], rgba=[0.9, 0.1, 0.1, 1.0])


@dataclass
class _AgentElements:
    """Spec elements of one agent, read back for their ids after compiling."""

    bodies: list
    joints: list
    actuators: list
    free: object
    camera: object
    geoms: list


def _set_defaults(spec: mujoco.MjSpec, options: SceneOptions) -> None:
    """Settings shared by every agent element go on the main default class (fast to build)."""
    geom = spec.default.geom
    geom.density = options.density
    geom.friction = list(options.friction)
    geom.condim = 3
    geom.rgba = [0.8, 0.6, 0.4, 1.0]
    joint = spec.default.joint
    joint.type = mujoco.mjtJoint.mjJNT_HINGE
    joint.limited = mujoco.mjtLimited.mjLIMITED_TRUE
    joint.damping = [options.joint_damping, 0.0, 0.0]
    joint.armature = options.joint_armature
    actuator = spec.default.actuator
    actuator.trntype = mujoco.mjtTrn.mjTRN_JOINT
    actuator.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
    actuator.ctrlrange = [-1.0, 1.0]


def _add_agent(
    spec: mujoco.MjSpec,
    morphology: Morphology,
    agent: str,
    slot: int,
    position: tuple[float, float],
    options: SceneOptions,
) -> _AgentElements:
    body_names = _node_body_names(agent, morphology)
    contype = 1 << (slot + 1)
    all_bits = (1 << (_MAX_AGENTS + 1)) - 1
    conaffinity = all_bits if options.self_collision else all_bits & ~contype
    sphere, capsule = mujoco.mjtGeom.mjGEOM_SPHERE, mujoco.mjtGeom.mjGEOM_CAPSULE
    bodies: list = []
    joints: list = []
    geoms: list = []
    free = camera = None
    for i, node in enumerate(morphology.nodes):
        if i == 0:
            body = spec.worldbody.add_body()
            body.pos = [position[0], position[1], morphology.rest_height()]
            free = body.add_freejoint()
            free.name = f"{agent}/free"
            geom = body.add_geom()
            geom.name, geom.type, geom.size = f"{body_names[0]}/torso", sphere, [node.radius, 0.0, 0.0]
            geom.contype, geom.conaffinity = contype, conaffinity
            geoms.append(geom)
            camera = body.add_camera()
            camera.name, camera.mode = f"{agent}/track", mujoco.mjtCamLight.mjCAMLIGHT_TRACKCOM
            camera.pos = [0.0, -options.camera_distance, options.camera_height]
            camera.alt.type = mujoco.mjtOrientation.mjORIENTATION_XYAXES
            camera.alt.xyaxes = [1.0, 0.0, 0.0, 0.0, options.camera_height, options.camera_distance]
        else:
            body = bodies[node.parent].add_body()
            body.pos = [float(b) for b in morphology.nodes[node.parent].bone]
        body.name = body_names[i]
        node_joints = []
        for k, hinge in enumerate(node.hinges):
            joint = body.add_joint()
            joint.name = f"{body_names[i]}/hinge{k}"
            joint.axis = list(hinge.unit_axis())
            joint.range = [float(hinge.range[0]), float(hinge.range[1])]
            node_joints.append(joint)
        joints.append(node_joints)
        if any(float(b) != 0.0 for b in node.bone):
            geom = body.add_geom()
            geom.name, geom.type, geom.size = f"{body_names[i]}/limb", capsule, [node.radius, 0.0, 0.0]
            geom.fromto = [0.0, 0.0, 0.0, *(float(b) for b in node.bone)]
            geom.contype, geom.conaffinity = contype, conaffinity
            geoms.append(geom)
        bodies.append(body)
    actuators: list = []
    for i, node in enumerate(morphology.nodes):
        node_actuators = []
        for k, hinge in enumerate(node.hinges):
            actuator = spec.add_actuator()
            actuator.name = actuator.target = joints[i][k].name
            actuator.gear = [float(hinge.gear), 0.0, 0.0, 0.0, 0.0, 0.0]
            if options.ctrl_range is not None:
                actuator.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
                actuator.ctrlrange = [-float(options.ctrl_range), float(options.ctrl_range)]
            node_actuators.append(actuator)
        actuators.append(node_actuators)
    if options.self_collision:
        for i in range(len(morphology.nodes)):
            kids = morphology.children(i)
            for a in range(len(kids)):
                for b in range(a + 1, len(kids)):
                    spec.add_exclude(bodyname1=body_names[kids[a]], bodyname2=body_names[kids[b]])
    return _AgentElements(bodies, joints, actuators, free, camera, geoms)


def _build(
    agents: Sequence[Morphology], options: SceneOptions, names: Sequence[str] | None, max_nodes: int
) -> tuple[mujoco.MjSpec, list[str], list[_AgentElements]]:
    if len(agents) == 0:
        raise ValueError("build_scene argument 'agents': expected at least one morphology, got 0")
    if len(agents) > _MAX_AGENTS:
        raise ValueError(f"build_scene argument 'agents': at most {_MAX_AGENTS} agents, got {len(agents)}")
    agent_names = _agent_names(agents, names)
    spec = mujoco.MjSpec()
    spec.modelname = "equievo_scene"
    _add_world(spec, options)
    _set_defaults(spec, options)
    elements = []
    for slot, (morphology, name) in enumerate(zip(agents, agent_names, strict=True)):
        try:
            morphology.validate(max_nodes=max_nodes)
        except MorphologyError as error:
            raise MorphologyError(f"agent '{name}': {error}") from error
        x = (slot - (len(agents) - 1) / 2) * options.agent_spacing
        elements.append(_add_agent(spec, morphology, name, slot, (x, 0.0), options))
    return spec, agent_names, elements


def build_scene(
    agents: Sequence[Morphology],
    options: SceneOptions | None = None,
    names: Sequence[str] | None = None,
    max_nodes: int = MAX_NODES,
) -> tuple[mujoco.MjSpec, list[str]]:
    """Builds the ``MjSpec`` of a scene with one or several agents.

    Args:
        agents: the agents' morphologies (validated here, as the env validates them).
        options: scene settings; ``SceneOptions()`` when ``None``.
        names: agent names (element prefixes); default ``"agent0"``, ``"agent1"``, ...
        max_nodes: the most nodes an agent may have (the env's ``max_nodes``).

    Returns:
        The spec (not compiled) and the agent names.

    Raises:
        MorphologyError: an agent's morphology is invalid or has more than ``max_nodes``
            nodes (the message names the agent, then the node and field).
        ValueError: no agents, too many agents, or bad names.
    """
    options = options if options is not None else SceneOptions()
    spec, agent_names, _ = _build(agents, options, names, max_nodes)
    return spec, agent_names


def _compile(spec: mujoco.MjSpec, names: Sequence[str]) -> mujoco.MjModel:
    try:
        return spec.compile()
    except ValueError as error:
        message = str(error)
        culprit = next((n for n in names if re.search(rf"'{re.escape(n)}/", message)), None)
        where = f"agent '{culprit}'" if culprit is not None else f"scene with agents {list(names)}"
        raise MorphologyError(f"{where}: MuJoCo failed to compile the model: {message.strip()}") from error


def kinematic_rest_height(model: mujoco.MjModel, data: mujoco.MjData, agent: AgentIndex) -> float:
    """Root height above the agent's lowest geom point, from ``data``'s current kinematics.

    Run ``mujoco.mj_kinematics`` first. At ``qpos0`` this equals ``agent.rest_height``
    (which ``compile_scene`` computes from the morphology without creating an ``MjData``).
    Capsules count their two end caps, spheres their centre minus radius.

    Args:
        model: the compiled scene.
        data: data whose kinematics are current.
        agent: the agent's index.

    Returns:
        Root z minus the lowest z over the agent's geoms.
    """
    lowest = math.inf
    for g in agent.geom_ids:
        radius = float(model.geom_size[g, 0])
        centre_z = float(data.geom_xpos[g, 2])
        if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE:
            # End caps at centre +- half * (geom z axis); xmat[8] is that axis' world z.
            reach = abs(float(data.geom_xmat[g, 8])) * float(model.geom_size[g, 1])
            lowest = min(lowest, centre_z - reach - radius)
        else:
            lowest = min(lowest, centre_z - radius)
    return float(data.xpos[agent.root_body_id, 2]) - lowest


def _agent_index(
    model: mujoco.MjModel, morphology: Morphology, name: str, elements: _AgentElements, max_nodes: int
) -> AgentIndex:
    n = morphology.num_nodes
    body_id = np.full(max_nodes, -1, dtype=np.int64)
    qpos_adr = np.full((max_nodes, MAX_HINGES), -1, dtype=np.int64)
    dof_adr = np.full((max_nodes, MAX_HINGES), -1, dtype=np.int64)
    actuator_id = np.full((max_nodes, MAX_HINGES), -1, dtype=np.int64)
    body_id[:n] = [b.id for b in elements.bodies]
    for i in range(n):
        for k, (joint, actuator) in enumerate(zip(elements.joints[i], elements.actuators[i], strict=True)):
            qpos_adr[i, k] = model.jnt_qposadr[joint.id]
            dof_adr[i, k] = model.jnt_dofadr[joint.id]
            actuator_id[i, k] = actuator.id
    free = elements.free.id
    return AgentIndex(
        name=name,
        num_nodes=n,
        body_id=body_id,
        qpos_adr=qpos_adr,
        dof_adr=dof_adr,
        actuator_id=actuator_id,
        root_body_id=int(body_id[0]),
        root_qpos_adr=int(model.jnt_qposadr[free]),
        root_dof_adr=int(model.jnt_dofadr[free]),
        geom_ids=np.array([g.id for g in elements.geoms], dtype=np.int64),
        camera_id=int(elements.camera.id),
        rest_height=morphology.rest_height(),
    )


def compile_scene(
    agents: Sequence[Morphology],
    options: SceneOptions | None = None,
    names: Sequence[str] | None = None,
    max_nodes: int = MAX_NODES,
) -> tuple[mujoco.MjModel, SceneIndex]:
    """Builds and compiles a scene, and indexes every agent in the model.

    Args:
        agents: the agents' morphologies.
        options: scene settings; ``SceneOptions()`` when ``None``.
        names: agent names; default ``"agent0"``, ``"agent1"``, ...
        max_nodes: padded node count of the ``AgentIndex`` arrays.

    Returns:
        The model and a ``SceneIndex``, which also behaves as the list of the agents'
        ``AgentIndex`` (``model, index = compile_scene(...); index[0].body_id``).

    Raises:
        MorphologyError: an invalid morphology, more than ``max_nodes`` nodes, or a
            MuJoCo compile error (the message names the agent and quotes MuJoCo).
        ValueError: no agents or bad names.
    """
    options = options if options is not None else SceneOptions()
    spec, agent_names, elements = _build(agents, options, names, max_nodes)
    model = _compile(spec, agent_names)
    index = [_agent_index(model, m, n, e, max_nodes) for m, n, e in zip(agents, agent_names, elements, strict=True)]
    goal_body = model.body(GOAL_BODY).id if options.goal_marker else -1
    return model, SceneIndex(
        agents=index,
        goal_mocap_id=int(model.body_mocapid[goal_body]) if goal_body >= 0 else -1,
        goal_body_id=goal_body,
        camera_ids=[a.camera_id for a in index],
        floor_geom_id=model.geom(FLOOR_GEOM).id,
        arena_geom_id=model.geom(ARENA_GEOM).id if options.arena_radius is not None else -1,
    )


def to_mjcf(
    agents: Sequence[Morphology],
    options: SceneOptions | None = None,
    names: Sequence[str] | None = None,
    max_nodes: int = MAX_NODES,
) -> str:
    """MJCF XML text of a scene; it loads in plain MuJoCo (``MjModel.from_xml_string``).

    Args:
        agents: the agents' morphologies.
        options: scene settings; ``SceneOptions()`` when ``None``.
        names: agent names; default ``"agent0"``, ``"agent1"``, ...
        max_nodes: the most nodes an agent may have (the env's ``max_nodes``).

    Returns:
        The XML text.

    Raises:
        MorphologyError: as ``compile_scene``.
    """
    spec, agent_names = build_scene(agents, options, names, max_nodes)
    _compile(spec, agent_names)
    return spec.to_xml()


__all__ = [
    "AgentIndex",
    "SceneIndex",
    "SceneOptions",
    "build_scene",
    "compile_scene",
    "kinematic_rest_height",
    "to_mjcf",
]
