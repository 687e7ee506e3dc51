"""The ``gym_humanoid`` preset: the paper's code's Humanoid Navigation body in equievo's tree form.

The paper's code (SG-Transform2Act, ``turn-to-goal-sgdevhuman-v0``) trains the gym
humanoid of its ``dev_humanoid_body.xml``: 13 bodies, 17 motors, ``ctrlrange +-0.4``,
the torso as the free root starting at z 1.4, geoms of density 1000 (42.1 kg). This
module rebuilds that body from its facts (joint positions, axes, ranges, gears and the
volume of each body's geoms, measured with MuJoCo 4.0.1) within equievo's morphology
model (``equievo.envs.morphology``), whose rules are: one capsule per node from its
origin to its bone end, the node's hinges at its origin, every child at the end of its
parent's bone, the root a sphere. Hence:

* Every hinge sits where the code's joint sits (the abdomen and knee joints have a
  ``pos`` offset in the code: here the node starts at that point).
* Five offsets the code expresses by body positions are welded nodes (no hinge): the
  upper waist (torso centre to the abdomen joints), the two hip offsets and the two
  shoulders; each foot is a welded node with a 1 cm bone below its shin.
  18 nodes (13 in the code), 17 hinges (17).
* Each body's mass equals the code's: a node's capsule radius is solved so that its
  volume at density 1000 equals the code body's geom volume (``capsule_radius``); the
  root sphere carries the torso's capsule and head (the upper waist capsule is its own
  welded node), a welded offset a 1 cm radius.
  :data:`CODE_BODY_MASSES` lists the code's masses, the test measures both.
* The body frame faces +x (the code rotates its torso by 180 degrees about z; the task
  draws a random start yaw anyway).

What the model cannot express, and the task's scene options stand in for: the code's
per-joint damping (5 on the abdomen and hips, 1 elsewhere), armature (0.003-0.02) and
stiffness (0-20); equievo's scene has one damping and one armature for every hinge
(Humanoid Navigation uses :data:`GYM_HUMANOID_JOINT_DAMPING` and
:data:`GYM_HUMANOID_JOINT_ARMATURE`) and no stiffness. docs/design.md lists the
differences.
"""

from __future__ import annotations

import math

from equievo.envs.morphology.tree import Hinge, Morphology, Node

GYM_HUMANOID_DENSITY = 1000.0
"""Geom density of the code's humanoid (MuJoCo's default, kg/m^3)."""

GYM_HUMANOID_CTRL_RANGE = 0.4
"""The code's motor ``ctrlrange`` half-width (``dev_humanoid_body.xml``)."""

GYM_HUMANOID_START_HEIGHT = 1.4
"""The code's torso start height (``competevo/__init__.py``: ``init_pos (0, 0, 1.4)``)."""

GYM_HUMANOID_JOINT_DAMPING = 5.0
"""Hinge damping for this body: the code's value on the abdomen and hips (its heavy joints)."""

GYM_HUMANOID_JOINT_ARMATURE = 0.01
"""Hinge armature for this body: the code's hip value (its joints range 0.003 to 0.02)."""

CODE_BODY_MASSES = {
    "torso": 8.907,
    "lwaist": 2.262,
    "pelvis": 6.616,
    "thigh": 4.752,
    "shin": 2.756,
    "foot": 1.767,
    "upper_arm": 1.661,
    "lower_arm": 1.230,
}
"""Mass (kg) of each body of the code's humanoid, MuJoCo 4.0.1 (sides alike); 42.12 kg in all."""

_WELD_RADIUS = 0.01
_FOOT_BONE = 0.01


def capsule_radius(length: float, volume: float) -> float:
    """The radius ``r`` of a capsule of segment length ``length`` with volume ``volume``.

    Solves ``pi r^2 length + 4/3 pi r^3 = volume`` (increasing in ``r``) by bisection.

    Args:
        length: the capsule's segment length (> 0).
        volume: the wanted volume (> 0).

    Returns:
        The radius, to 1e-12.

    Raises:
        ValueError: a non-positive or non-finite argument.
    """
    for name, value in (("length", length), ("volume", volume)):
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"capsule_radius: argument {name!r}: expected a finite value > 0, got {value!r}")
    low, high = 0.0, (3.0 * volume / (4.0 * math.pi)) ** (1.0 / 3.0)
    while high - low > 1e-12:
        mid = 0.5 * (low + high)
        if math.pi * mid * mid * length + 4.0 / 3.0 * math.pi * mid**3 < volume:
            low = mid
        else:
            high = mid
    return 0.5 * (low + high)


def _radius(bone: tuple[float, float, float], part: str) -> float:
    return capsule_radius(math.dist((0.0, 0.0, 0.0), bone), CODE_BODY_MASSES[part] / GYM_HUMANOID_DENSITY)


def _deg(low: float, high: float) -> tuple[float, float]:
    return (math.radians(low), math.radians(high))


def gym_humanoid() -> Morphology:
    """The code's gym humanoid (module docstring), a fresh object.

    Returns:
        18 nodes, 17 hinges; node names give the code's body (``lwaist``, ``right_thigh``
        ...) or the welded offset (``uwaist``, ``right_hip``, ``right_shoulder``).
    """
    # The torso's geoms without the upper waist: capsule r 0.07 of length 0.14 and the head sphere r 0.09.
    torso_volume = math.pi * 0.07**2 * 0.14 + 4.0 / 3.0 * math.pi * (0.07**3 + 0.09**3)
    nodes = [Node(-1, (0.0, 0.0, 0.0), (3.0 * torso_volume / (4.0 * math.pi)) ** (1.0 / 3.0), [], "torso")]

    def add(parent: int, bone, radius: float, hinges, name: str) -> int:
        nodes.append(Node(parent, tuple(float(b) for b in bone), radius, hinges, name))
        return len(nodes) - 1

    # Upper waist capsule (r 0.06, length 0.12): from the torso centre to the abdomen joints.
    uwaist_bone = (-0.01, 0.0, -0.195)
    uwaist_volume = math.pi * 0.06**2 * 0.12 + 4.0 / 3.0 * math.pi * 0.06**3
    uwaist = add(0, uwaist_bone, capsule_radius(math.dist((0, 0, 0), uwaist_bone), uwaist_volume), [], "uwaist")
    lwaist_bone = (0.0, 0.0, -0.13)
    lwaist = add(
        uwaist,
        lwaist_bone,
        _radius(lwaist_bone, "lwaist"),
        [Hinge((0.0, 0.0, 1.0), _deg(-45, 45), 100.0), Hinge((0.0, 1.0, 0.0), _deg(-75, 30), 100.0)],
        "lwaist",
    )
    pelvis_bone = (0.0, 0.0, -0.14)
    pelvis = add(
        lwaist, pelvis_bone, _radius(pelvis_bone, "pelvis"), [Hinge((1.0, 0.0, 0.0), _deg(-35, 35), 100.0)], "pelvis"
    )
    for side, s in (("right", -1.0), ("left", 1.0)):
        hip = add(pelvis, (0.0, s * 0.1, 0.0), _WELD_RADIUS, [], f"{side}_hip")
        thigh_bone = (0.0, -s * 0.01, -0.383)
        thigh = add(
            hip,
            thigh_bone,
            _radius(thigh_bone, "thigh"),
            [
                Hinge((-s, 0.0, 0.0), _deg(-25, 5), 100.0),
                Hinge((0.0, 0.0, -s), _deg(-60, 35), 100.0),
                Hinge((0.0, 1.0, 0.0), _deg(-110, 20) if s < 0 else _deg(-120, 20), 300.0),
            ],
            f"{side}_thigh",
        )
        shin_bone = (0.0, 0.0, -0.36)
        shin = add(
            thigh,
            shin_bone,
            _radius(shin_bone, "shin"),
            [Hinge((0.0, -1.0, 0.0), _deg(-160, -2), 200.0)],
            f"{side}_shin",
        )
        foot_bone = (0.0, 0.0, -_FOOT_BONE)
        add(shin, foot_bone, _radius(foot_bone, "foot"), [], f"{side}_foot")
    for side, s in (("right", -1.0), ("left", 1.0)):
        shoulder = add(0, (0.0, s * 0.17, 0.06), _WELD_RADIUS, [], f"{side}_shoulder")
        upper_bone = (0.18, s * 0.18, -0.18)
        upper = add(
            shoulder,
            upper_bone,
            _radius(upper_bone, "upper_arm"),
            [
                Hinge((2.0, -s, 1.0), _deg(-85, 60) if s < 0 else _deg(-60, 85), 25.0),
                Hinge((0.0, s, 1.0), _deg(-85, 60) if s < 0 else _deg(-60, 85), 25.0),
            ],
            f"{side}_upper_arm",
        )
        lower_bone = (0.18, -s * 0.18, 0.18)
        add(
            upper,
            lower_bone,
            _radius(lower_bone, "lower_arm"),
            [Hinge((0.0, -1.0, -s), _deg(-90, 50), 25.0)],
            f"{side}_lower_arm",
        )
    return Morphology(nodes)


GYM_HUMANOID_ARMS = ("right_upper_arm", "right_lower_arm", "left_upper_arm", "left_lower_arm")
"""Node names the code's humanoid design leaves unscaled (its arm scales are commented out)."""


def node_indices(morphology: Morphology, names: tuple[str, ...]) -> tuple[int, ...]:
    """The indices of the nodes named ``names``, in that order.

    Raises:
        ValueError: a name that no node has (the message lists the names there are).
    """
    index = {node.name: i for i, node in enumerate(morphology.nodes)}
    missing = [n for n in names if n not in index]
    if missing:
        raise ValueError(f"node_indices: no node named {missing}, expected names from {sorted(k for k in index if k)}")
    return tuple(index[n] for n in names)


__all__ = [
    "CODE_BODY_MASSES",
    "GYM_HUMANOID_ARMS",
    "GYM_HUMANOID_CTRL_RANGE",
    "GYM_HUMANOID_DENSITY",
    "GYM_HUMANOID_JOINT_ARMATURE",
    "GYM_HUMANOID_JOINT_DAMPING",
    "GYM_HUMANOID_START_HEIGHT",
    "capsule_radius",
    "gym_humanoid",
    "node_indices",
]
