"""PairTemplates (``equievo.envs.tasks.sumo.models``): one compiled two-agent scene per pair, evicting evolved pairs."""

import numpy as np
import pytest

from equievo.envs import SceneOptions, preset
from equievo.envs.tasks.sumo import models
from equievo.envs.tasks.sumo.models import AGENT1_RGBA, CONES, PairTemplates

N = 14
OPTIONS = SceneOptions(arena_radius=4.5, arena_height=0.5, goal_marker=False)


def _pair(name):
    return (preset(name), preset(name))


def test_a_hit_returns_the_same_template_without_the_bodies():
    templates = PairTemplates(OPTIONS, N, "pyramidal", pinned=[b"ant"])
    first = templates.get(b"ant", _pair("ant"))
    assert templates.get(b"ant", ()) is first  # a hit compiles nothing: no bodies needed
    assert len(templates) == 1 and b"ant" in templates and b"atomic" not in templates
    model, scene, merged = first
    assert len(scene) == 2 and model.nu == 2 * 8
    np.testing.assert_array_equal(merged.actuator_id, np.concatenate([scene[0].actuator_id, scene[1].actuator_id]))


@pytest.mark.parametrize("cone", sorted(CONES))
def test_friction_cone_set_and_agent_1_recoloured(cone):
    model, scene, _ = PairTemplates(OPTIONS, N, cone, pinned=()).get(b"pair", _pair("ant"))
    assert model.opt.cone == CONES[cone]
    expected = np.tile(np.float32(AGENT1_RGBA), (len(scene[1].geom_ids), 1))
    np.testing.assert_array_equal(model.geom_rgba[scene[1].geom_ids], expected)
    assert not np.allclose(
        model.geom_rgba[scene[0].geom_ids], AGENT1_RGBA
    )  # negative control: agent 0 keeps its colour


def test_the_oldest_evolved_pair_is_evicted_and_pinned_pairs_stay(monkeypatch):
    monkeypatch.setattr(models, "MODEL_CACHE_SIZE", 3)
    templates = PairTemplates(OPTIONS, N, "pyramidal", pinned=[b"pinned"])
    for key, name in ((b"pinned", "ant"), (b"old", "atomic"), (b"newer", "four_leg"), (b"newest", "atomic")):
        templates.get(key, _pair(name))
    assert len(templates) == 3
    assert [key in templates for key in (b"pinned", b"old", b"newer", b"newest")] == [True, False, True, True]
    # only pinned pairs: nothing to evict, the cache grows past its size
    pinned = PairTemplates(OPTIONS, N, "pyramidal", pinned=[b"a", b"b", b"c"])
    for key in (b"a", b"b", b"c", b"d"):
        pinned.get(key, _pair("atomic"))
    assert len(pinned) == 4
