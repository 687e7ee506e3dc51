"""The dm_control export: the body attaches to a user's own arena and simulates there."""

import numpy as np
import pytest
from dm_control import mjcf

from equievo.envs import preset
from equievo.envs.morphology.tree import Hinge, Node
from equievo.envs.scene.export import to_dm_control


def _arena_with(model, pos):
    arena = mjcf.RootElement(model="arena")
    arena.worldbody.add("geom", name="ground", type="plane", size=[5, 5, 0.1])
    arena.worldbody.add("site", name="spawn", pos=pos).attach(model).add("freejoint")
    return mjcf.Physics.from_mjcf_model(arena)


def test_evolved_body_attaches_to_a_dm_control_arena():
    body = preset("ant")
    body.nodes.append(
        Node(parent=2, bone=(0.0, 0.0, -0.2), radius=0.05, hinges=[Hinge((1.0, 0.0, 0.0), (-0.5, 0.5), 80.0)])
    )
    physics = _arena_with(to_dm_control(body, "ant"), pos=[1.0, 2.0, 0.8])
    assert physics.model.nu == body.num_hinges == 9
    names = [physics.model.id2name(i, "actuator") for i in range(physics.model.nu)]
    assert all(name.startswith("ant/") for name in names)
    start = physics.named.data.xpos[
        [n for n in physics.named.data.xpos.axes.row.names if n.startswith("ant/")][0]
    ].copy()
    assert np.allclose(start[:2], [1.0, 2.0], atol=1e-6)
    physics.data.ctrl[:] = 0.3
    for _ in range(100):
        physics.step()
    assert np.isfinite(physics.data.qpos).all()
    assert physics.data.qpos[2] < 0.8  # free on the attachment frame: the body falls onto the ground


def test_model_name_is_checked():
    with pytest.raises(ValueError, match="model_name"):
        to_dm_control(preset("ant"), "a/b")
