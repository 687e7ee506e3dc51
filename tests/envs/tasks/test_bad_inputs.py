"""Bad inputs get named errors or a clean episode end (the table in docs/bad_inputs.md).

Step inputs: a missing or misshaped action key raises an error that names the key, the
expected and the actual shape, for the navigation envs and Ants Sumo, with the design
stages off and on. A NaN action inside a collector ends that element's episode with
``EndReason.NON_FINITE_ACTION``. Bodies: the env, ``compile_scene``, ``to_mjcf`` and
``to_dm_control`` refuse the same oversize or malformed morphologies with the same
``MorphologyError`` message.
"""

from __future__ import annotations

import itertools
import re

import mujoco
import pytest
import torch
from torchrl.collectors import Collector
from torchrl.envs import Compose, TransformedEnv

from equievo import keys
from equievo.envs import (
    AntNavigation,
    AntsSumo,
    AttributeStage,
    Hinge,
    HumanoidNavigation,
    Morphology,
    MorphologyError,
    Node,
    StructureStage,
    SumoAttributeStage,
    compile_scene,
    to_mjcf,
)
from equievo.envs.morphology.design_ops import attribute_dim
from equievo.envs.scene.export import to_dm_control
from equievo.episode import EndReason, Stage

N = 20
B = 2


def _ant():
    return AntNavigation(batch_size=[B], seed=0, max_nodes=N, num_threads=1)


def _ant_stages():
    base = AntNavigation(batch_size=[B], morphology="atomic", seed=0, max_nodes=N, num_threads=1)
    return TransformedEnv(base, Compose(StructureStage(5), AttributeStage(1)))


def _humanoid():
    return HumanoidNavigation(batch_size=[B], seed=0, max_nodes=N, num_threads=1)


def _humanoid_stages():
    return TransformedEnv(_humanoid(), AttributeStage(1, mode="competevo"))


def _sumo():
    return AntsSumo(batch_size=[B], seed=0, max_nodes=N, num_threads=1)


def _sumo_stages():
    return TransformedEnv(_sumo(), SumoAttributeStage(1))


# name -> (factory, control action key, its shape)
ENVS = {
    "ant": (_ant, keys.ACTION, [B, N, 3]),
    "ant+stages": (_ant_stages, keys.ACTION, [B, N, 3]),
    "humanoid": (_humanoid, keys.ACTION, [B, N, 3]),
    "humanoid+stages": (_humanoid_stages, keys.ACTION, [B, N, 3]),
    "sumo": (_sumo, keys.AGENT_ACTION, [B, 2, N, 3]),
    "sumo+stages": (_sumo_stages, keys.AGENT_ACTION, [B, 2, N, 3]),
}


def _named(key, expected, got=None) -> str:
    text = (
        f"{key}: missing from the step input (expected shape {expected})"
        if got is None
        else (f"{key}: expected shape {expected}, got {got}")
    )
    return re.escape(text)


@pytest.mark.parametrize("name", sorted(ENVS))
def test_missing_control_action_names_key_and_shape(name):
    factory, key, shape = ENVS[name]
    env = factory()
    td = env.rand_action(env.reset()).exclude(key)
    with pytest.raises(KeyError, match=_named(key, shape)):
        env.step(td)
    env.close()


@pytest.mark.parametrize("name", sorted(ENVS))
def test_misshaped_control_action_names_key_and_shapes(name):
    factory, key, shape = ENVS[name]
    env = factory()
    td = env.rand_action(env.reset())
    td.set(key, torch.zeros(*shape[:-1], 2))
    with pytest.raises(ValueError, match=_named(key, shape, [*shape[:-1], 2])):
        env.step(td)
    env.close()


@pytest.mark.parametrize("name", sorted(ENVS))
def test_well_formed_action_steps(name):
    # positive control: the same inputs with the action as specified step
    factory, key, shape = ENVS[name]
    env = factory()
    td = env.rand_action(env.reset())
    assert list(td.get(key).shape) == shape
    env.step(td)
    env.close()


def test_structure_action_missing_or_misshaped_is_named():
    env = _ant_stages()
    td = env.rand_action(env.reset())
    assert td[keys.STAGE].eq(int(Stage.STRUCTURE)).all()
    with pytest.raises(KeyError, match=_named(keys.STRUCTURE_ACTION, [B, N])):
        env.step(td.exclude(keys.STRUCTURE_ACTION))
    td.set(keys.STRUCTURE_ACTION, torch.zeros(B, N - 1, dtype=torch.int64))
    with pytest.raises(ValueError, match=_named(keys.STRUCTURE_ACTION, [B, N], [B, N - 1])):
        env.step(td)
    env.close()


def test_attribute_action_is_checked_whenever_present():
    env = _ant_stages()
    td = env.rand_action(env.reset())  # a structure step: the attribute action is unused
    a = attribute_dim()
    td.set(keys.ATTRIBUTE_ACTION, torch.zeros(B, N, 1))
    with pytest.raises(ValueError, match=_named(keys.ATTRIBUTE_ACTION, [B, N, a], [B, N, 1])):
        env.step(td)
    # missing while unused is fine; missing when needed is named
    env.step(td.exclude(keys.ATTRIBUTE_ACTION))
    env.close()
    env = _humanoid_stages()
    td = env.rand_action(env.reset())
    assert td[keys.STAGE].eq(int(Stage.ATTRIBUTE)).all()
    with pytest.raises(KeyError, match=_named(keys.ATTRIBUTE_ACTION, [B, N, 5])):
        env.step(td.exclude(keys.ATTRIBUTE_ACTION))
    env.close()


def test_sumo_attribute_action_missing_or_misshaped_is_named():
    env = _sumo_stages()
    td = env.rand_action(env.reset())
    with pytest.raises(KeyError, match=_named(keys.AGENT_ATTRIBUTE_ACTION, [B, 2, N, 5])):
        env.step(td.exclude(keys.AGENT_ATTRIBUTE_ACTION))
    td.set(keys.AGENT_ATTRIBUTE_ACTION, torch.zeros(B, 2, N, 1))
    with pytest.raises(ValueError, match=_named(keys.AGENT_ATTRIBUTE_ACTION, [B, 2, N, 5], [B, 2, N, 1])):
        env.step(td)
    env.close()


class _NaNPolicy:
    """Zero torques, but a NaN on a real hinge of element 0 in every step."""

    def __call__(self, td):
        action = torch.zeros(B, N, 3)
        action[0, 2, 0] = float("nan")  # node 2: an actuated hinge of both ants
        td.set(keys.ACTION, action)
        return td


def test_nan_action_in_a_collector_ends_the_episode_cleanly():
    env = _ant()
    collector = Collector(
        env, _NaNPolicy(), frames_per_batch=B * 4, total_frames=B * 8, auto_register_policy_transforms=False
    )
    batches = list(collector)
    collector.shutdown()
    assert len(batches) == 2
    for batch in batches:
        nxt = batch["next"]
        assert nxt[keys.TERMINATED][0, :, 0].all() and not nxt[keys.DONE][1, :, 0].any()
        assert nxt[keys.END_REASON][0, :, 0].eq(int(EndReason.NON_FINITE_ACTION)).all()
        assert nxt[keys.END_REASON][1, :, 0].eq(int(EndReason.RUNNING)).all()
        assert nxt[keys.REWARD][0].eq(0).all()
        assert all(torch.isfinite(v).all() for v in nxt.values(True, True) if v.is_floating_point())


# --- bodies: the env and the exports validate the same way --------------------------


def _chain(num_nodes: int) -> Morphology:
    nodes = [Node(-1, (0.0, 0.0, 0.0), 0.25)]
    for i in range(1, num_nodes):
        nodes.append(Node(i - 1, (0.1, 0.0, 0.0), 0.04, [Hinge((0.0, 0.0, 1.0), (-0.5, 0.5), 100.0)]))
    return Morphology(nodes)


def _dangling() -> Morphology:
    body = _chain(3)
    body.nodes[2].parent = 7
    return body


OVERSIZE = re.escape("morphology field 'nodes': 40 nodes exceed max_nodes=32 (node 32 is the first extra)")
DANGLING = re.escape("node 2 field 'parent': dangling parent 7")
BUILDERS = {
    "env": lambda body, **kw: AntNavigation(morphology=body, num_threads=1, **kw),
    "compile_scene": lambda body, **kw: compile_scene([body], **kw),
    "to_mjcf": lambda body, **kw: to_mjcf([body], **kw),
    "to_dm_control": lambda body, **kw: to_dm_control(body, **kw),
}


@pytest.mark.parametrize("target", sorted(BUILDERS))
def test_oversize_body_is_refused_the_same_way(target):
    with pytest.raises(MorphologyError, match=OVERSIZE):
        BUILDERS[target](_chain(40))


@pytest.mark.parametrize("target", sorted(BUILDERS))
def test_oversize_limit_is_max_nodes(target):
    # positive control: the same body passes where max_nodes allows 40 nodes
    out = BUILDERS[target](_chain(40), max_nodes=40)
    if target == "to_mjcf":
        assert mujoco.MjModel.from_xml_string(out).nu == 39  # one hinge per non-root node
    if target == "env":
        out.close()


@pytest.mark.parametrize("target", sorted(BUILDERS))
def test_malformed_body_is_refused_the_same_way(target):
    with pytest.raises(MorphologyError, match=DANGLING):
        BUILDERS[target](_dangling())


# --- docs/bad_inputs.md: every row names a test that exists --------------------------


def test_table_rows_name_existing_tests():
    from pathlib import Path

    root = Path(__file__).resolve().parents[3]
    lines = (root / "docs" / "bad_inputs.md").read_text().splitlines()
    headers = {line for line, below in itertools.pairwise(lines) if below.startswith("| ---")}  # any table's
    rows = [line for line in lines if line.startswith("| ") and line not in headers and not line.startswith("| ---")]
    assert len(rows) >= 20
    for row in rows:
        found = re.findall(r"`(tests/[\w/]+\.py)::(\w+)`", row.rsplit("|", 2)[-2])
        assert found, f"row names no test: {row}"
        for path, name in found:
            source = (root / path).read_text()
            assert re.search(rf"^def {name}\(", source, re.M), f"{path}::{name} does not exist (row: {row[:60]})"
