"""Preset morphologies: ``four_leg``, ``atomic`` (torso alone), ``ant``, ``humanoid`` and ``gym_humanoid``.

``four_leg`` is the initial body of the paper's code for Ant Navigation co-evolution
(SG-Transform2Act, ``turn-to-goal-evoant-sgt2a``; docs/design.md §1): a torso sphere of radius
0.25 and four one-hinge legs with bones (+-0.4, +-0.4, 0), capsule radius 0.08, the
hinge axis horizontal and perpendicular to the bone (``z x d``, along which a positive
angle lowers the leg), range +-30 deg, gear 150. It is the default initial body of
co-evolution; ``atomic`` (the paper's text, "atomic morphology") is the alternative,
from which the root must grow its legs. ``START_STRUCTURE_RULES`` gives the structure
rules that go with each start.

``ant`` follows the gym ant of the paper's code (its ``dev_ant_body.xml`` and
``ant_body.xml``, the bodies of its fixed-morphology Ant Navigation and Ants Sumo runs): a
torso sphere of radius 0.25 and four legs at 45, 135, 225 and 315 degrees, each a welded
auxiliary segment (horizontal bone of length 0.2*sqrt(2) from the torso centre, no hinge:
the code's bodies ``"1"`` .. ``"4"``), a hip node (horizontal bone of length 0.2*sqrt(2),
hinge about z, +-30 deg; the hips sit at (+-0.2, +-0.2)) and an ankle node (bone of length 0.4*sqrt(2), hinge about the
horizontal axis perpendicular to the leg, the axis ``z x d`` along which a positive angle
lowers the leg). Gym's ankle is horizontal at angle 0 and limited to 30..70 deg down,
so its rest pose violates its limits; here the ankle bone already slopes down by
``ANT_ANKLE_SLOPE`` (50 deg) and the range is shifted by the same amount (-20..20 deg),
which is the same 30..70 deg band about a valid rest pose. Limb radius 0.08, gear 150;
8 hinges, like gym's 8 actuators; 13 nodes. At rest the torso stands at about 0.51 m.
Before issue 18 the preset lacked the auxiliary segment (hips at the torso centre, legs
0.28 m shorter); ``ant_no_aux`` keeps that body.

``humanoid`` is a humanoid-like body with a pelvis root (sphere), abdomen and chest
upward (2 + 2 hinges), a head, shoulder and hip offset nodes (1 small-range hinge each),
upper arms (2 hinges), forearms (elbow, 1), thighs (3), shins (knee, 1) and feet (ankle,
2): 18 nodes, 27 hinges; the pelvis (the root, whose height the task bounds) stands at
1.13 m, the head top at about 1.8 m. Sizes and gears follow the gym humanoid loosely;
use it with ``SceneOptions(density=1000.0)`` (about 70 kg). It was Humanoid Navigation's
body before ``gym_humanoid``.

``gym_humanoid`` is the paper's code's Humanoid Navigation body (the gym humanoid, 18
nodes, 17 hinges; ``equievo.envs.morphology.gym_humanoid``), Humanoid Navigation's default.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from types import MappingProxyType

from equievo.envs.morphology.gym_humanoid import gym_humanoid
from equievo.envs.morphology.tree import Hinge, Morphology, Node

PRESETS = ("four_leg", "atomic", "ant", "humanoid", "gym_humanoid", "ant_no_aux")
"""Names accepted by ``preset``."""

START_STRUCTURE_RULES: Mapping[str, Mapping[str, int]] = MappingProxyType(
    {
        "four_leg": MappingProxyType({"root_max_children": 0, "min_remove_depth": 2, "freeze_first_child": True}),
        "atomic": MappingProxyType({"root_max_children": 4, "min_remove_depth": 1, "freeze_first_child": False}),
    }
)
"""Structure rules that go with an initial body (``StructureLimits`` fields); read-only.

The paper's code: the four-leg start's root adds no children, its depth-1 legs
cannot be removed, and the first child of each leg grows nothing and is never edited
(its ``UNCHANGED`` rule, ``StructureLimits.freeze_first_child``). The atomic start's root must
grow (up to four legs), and every leaf
but the root is removable. Any other preset uses the ``StructureLimits`` defaults.
"""

FOUR_LEG_BONE = 0.4
"""The x and y size of a four-leg start's leg bone (m)."""

ANT_ANKLE_SLOPE = math.radians(50.0)
"""Downward slope of the ant's ankle bone at rest (radians)."""


def _atomic() -> Morphology:
    return Morphology([Node(parent=-1, bone=(0.0, 0.0, 0.0), radius=0.25, hinges=[], name="torso")])


def _four_leg() -> Morphology:
    nodes = [Node(parent=-1, bone=(0.0, 0.0, 0.0), radius=0.25, hinges=[], name="torso")]
    half = 1.0 / math.sqrt(2.0)
    for leg, (sx, sy) in zip(("fl", "bl", "br", "fr"), ((1, 1), (-1, 1), (-1, -1), (1, -1)), strict=True):
        c, s = sx * half, sy * half
        nodes.append(
            Node(
                parent=0,
                bone=(sx * FOUR_LEG_BONE, sy * FOUR_LEG_BONE, 0.0),
                radius=0.08,
                hinges=[Hinge(axis=(-s, c, 0.0), range=(-math.radians(30), math.radians(30)), gear=150.0)],
                name=f"leg_{leg}",
            )
        )
    return Morphology(nodes)


def _ant(aux: bool = True) -> Morphology:
    nodes = [Node(parent=-1, bone=(0.0, 0.0, 0.0), radius=0.25, hinges=[], name="torso")]
    hip_len, ankle_len = 0.2 * math.sqrt(2.0), 0.4 * math.sqrt(2.0)
    slope = ANT_ANKLE_SLOPE
    for leg, deg in zip(("fl", "bl", "br", "fr"), (45.0, 135.0, 225.0, 315.0), strict=True):
        c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
        base = 0
        if aux:
            base = len(nodes)
            nodes.append(
                Node(parent=0, bone=(hip_len * c, hip_len * s, 0.0), radius=0.08, hinges=[], name=f"aux_{leg}")
            )
        hip = len(nodes)
        nodes.append(
            Node(
                parent=base,
                bone=(hip_len * c, hip_len * s, 0.0),
                radius=0.08,
                hinges=[Hinge(axis=(0.0, 0.0, 1.0), range=(-math.radians(30), math.radians(30)), gear=150.0)],
                name=f"hip_{leg}",
            )
        )
        low, high = math.radians(30.0) - slope, math.radians(70.0) - slope
        nodes.append(
            Node(
                parent=hip,
                bone=(ankle_len * math.cos(slope) * c, ankle_len * math.cos(slope) * s, -ankle_len * math.sin(slope)),
                radius=0.08,
                hinges=[Hinge(axis=(-s, c, 0.0), range=(low, high), gear=150.0)],
                name=f"ankle_{leg}",
            )
        )
    return Morphology(nodes)


def _deg(low: float, high: float) -> tuple[float, float]:
    return (math.radians(low), math.radians(high))


_X, _Y, _Z = (1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)


def _humanoid() -> Morphology:
    nodes = [Node(parent=-1, bone=(0.0, 0.0, 0.0), radius=0.11, hinges=[], name="pelvis")]

    def add(parent: int, bone, radius: float, hinges, name: str) -> int:
        nodes.append(Node(parent=parent, bone=bone, radius=radius, hinges=hinges, name=name))
        return len(nodes) - 1

    abdomen = add(
        0, (0.0, 0.0, 0.2), 0.08, [Hinge(_X, _deg(-35, 35), 100.0), Hinge(_Y, _deg(-45, 30), 100.0)], "abdomen"
    )
    chest = add(
        abdomen, (0.0, 0.0, 0.22), 0.09, [Hinge(_Z, _deg(-45, 45), 100.0), Hinge(_Y, _deg(-30, 30), 100.0)], "chest"
    )
    add(chest, (0.0, 0.0, 0.16), 0.09, [Hinge(_Y, _deg(-20, 20), 20.0)], "head")
    for side, sign in (("l", 1.0), ("r", -1.0)):
        shoulder = add(chest, (0.0, sign * 0.17, 0.0), 0.05, [Hinge(_X, _deg(-10, 10), 25.0)], f"shoulder_{side}")
        upper = add(
            shoulder,
            (0.0, 0.0, -0.28),
            0.045,
            [Hinge(_X, _deg(-85, 60) if sign > 0 else _deg(-60, 85), 25.0), Hinge(_Y, _deg(-85, 85), 25.0)],
            f"upper_arm_{side}",
        )
        add(upper, (0.0, 0.0, -0.26), 0.035, [Hinge(_Y, _deg(-90, 50), 25.0)], f"forearm_{side}")
    for side, sign in (("l", 1.0), ("r", -1.0)):
        hip = add(0, (0.0, sign * 0.1, -0.08), 0.07, [Hinge(_X, _deg(-10, 10), 100.0)], f"hip_{side}")
        thigh = add(
            hip,
            (0.0, 0.0, -0.5),
            0.065,
            [
                Hinge(_X, _deg(-25, 5) if sign > 0 else _deg(-5, 25), 100.0),
                Hinge(_Z, _deg(-60, 35), 100.0),
                Hinge(_Y, _deg(-110, 20), 300.0),
            ],
            f"thigh_{side}",
        )
        shin = add(thigh, (0.0, 0.0, -0.5), 0.045, [Hinge(_Y, _deg(-2, 160), 200.0)], f"shin_{side}")
        ankle = [Hinge(_Y, _deg(-50, 50), 50.0), Hinge(_X, _deg(-30, 30), 30.0)]
        add(shin, (0.14, 0.0, 0.0), 0.05, ankle, f"foot_{side}")
    return Morphology(nodes)


_BUILDERS = {
    "four_leg": _four_leg,
    "atomic": _atomic,
    "ant": _ant,
    "humanoid": _humanoid,
    "gym_humanoid": gym_humanoid,
    "ant_no_aux": lambda: _ant(aux=False),
}


def preset(name: str) -> Morphology:
    """A fresh copy of a preset morphology.

    Args:
        name: one of ``PRESETS``.

    Returns:
        The morphology (a new object each call, safe to edit).

    Raises:
        ValueError: unknown name (the message lists the valid ones).
    """
    if name not in _BUILDERS:
        raise ValueError(f"preset: unknown morphology name {name!r}, expected one of {list(PRESETS)}")
    return _BUILDERS[name]()
