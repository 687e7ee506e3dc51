"""Exporting a (possibly evolved) body for use outside equievo.

``to_mjcf`` (``equievo.envs.scene.builder``) gives a whole task scene as MJCF text for plain
MuJoCo. ``to_dm_control`` gives the body alone as a ``dm_control.mjcf`` model, so that a
user can attach the best evolved body to an arena of their own and compose it with
other models (dm_control scopes every name under the model's name on attachment).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET

from dm_control import mjcf

from equievo.envs.morphology.tree import MAX_NODES, Morphology
from equievo.envs.scene.builder import SceneOptions, to_mjcf

_AGENT = "agent0"


def to_dm_control(
    morphology: Morphology,
    model_name: str = "agent",
    options: SceneOptions | None = None,
    max_nodes: int = MAX_NODES,
):
    """The body as a dm_control MJCF model (no floor, light, goal or task objects).

    Element names are those of the task scene without the agent prefix, with ``/``
    (reserved by dm_control for scoping) replaced by ``_``. The root's free joint is
    left out, as dm_control wants: give the attachment frame one
    (``site.attach(model).add("freejoint")``) for a free body, or none to weld it.
    Physics options and defaults (joint damping, armature, density) are those of
    ``options``.

    Args:
        morphology: the body; validated by the builder as the env validates it.
        model_name: the MJCF model name (the scope of its names once attached).
        options: scene options for timestep, integrator and defaults. Default
            ``SceneOptions()`` (the goal marker is always left out).
        max_nodes: the most nodes the body may have (the env's ``max_nodes``).

    Returns:
        A ``dm_control.mjcf.RootElement``; ``arena_site.attach(model)`` places it.

    Raises:
        MorphologyError: if the morphology is invalid, has more than ``max_nodes``
            nodes, or does not compile (the message names the node and field).
        ValueError: if ``model_name`` is empty or contains ``/``.
    """
    if not model_name or "/" in model_name:
        raise ValueError(f"to_dm_control: model_name must be non-empty without '/', got {model_name!r}")
    base = options if options is not None else SceneOptions()
    xml = to_mjcf([morphology], SceneOptions(**{**base.__dict__, "goal_marker": False}), max_nodes=max_nodes)
    root = ET.fromstring(xml)
    root.set("model", model_name)
    worldbody = root.find("worldbody")
    for child in list(worldbody):
        if child.tag != "body":
            worldbody.remove(child)  # floor and lights belong to the task scene
    asset = root.find("asset")
    if asset is not None:
        root.remove(asset)  # the floor's texture and material
    for body in worldbody.findall("body"):
        for joint in body.findall("joint"):
            if joint.get("type") == "free":
                body.remove(joint)
    prefix = _AGENT + "/"
    for element in root.iter():
        for attr, value in element.attrib.items():
            if "/" in value:
                element.set(attr, value.removeprefix(prefix).replace("/", "_"))
    return mjcf.from_xml_string(ET.tostring(root, encoding="unicode"))
