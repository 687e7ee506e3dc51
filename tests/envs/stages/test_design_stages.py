"""Tests of StructureStage and AttributeStage (equievo.envs.stages.structure, .attribute, .design_stage).

``equievo.testing.StageContractEnv`` is a physics-free task env that follows
docs/design.md §3 to the letter (no physics for design elements, model compiled at the
step into control, next stage from the counters), so the transforms are tested
independently of the real task envs; tests against the real ``AntNavigation`` are at
the end.
"""

from __future__ import annotations

import mujoco
import pytest
import torch
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.envs import Compose, TransformedEnv
from torchrl.envs.utils import check_env_specs, step_mdp

from equievo import keys
from equievo.envs.morphology import design_ops as D
from equievo.envs.morphology.presets import preset
from equievo.envs.morphology.tree import Morphology, stack_morphologies
from equievo.envs.scene.builder import to_mjcf
from equievo.envs.stages.attribute import AttributeStage
from equievo.envs.stages.structure import StructureStage
from equievo.episode import Stage
from equievo.testing import StageContractEnv

N = 12


def _stages(variant: str):
    if variant == "both":
        return Compose(StructureStage(5), AttributeStage(1))
    if variant == "attribute":
        return Compose(AttributeStage(1, mode="competevo"))
    return Compose()


@pytest.mark.parametrize("variant", ["both", "attribute", "none"])
def test_check_env_specs(variant):
    env = TransformedEnv(
        StageContractEnv(morphology="ant_no_aux" if variant == "attribute" else "atomic"), _stages(variant)
    )
    check_env_specs(env, seed=0)


def test_specs_added():
    env = TransformedEnv(StageContractEnv(batch_size=3), Compose(StructureStage(5), AttributeStage(1)))
    assert env.full_action_spec[keys.STRUCTURE_ACTION].shape == (3, N)
    assert env.full_action_spec[keys.ATTRIBUTE_ACTION].shape == (3, N, D.attribute_dim())
    assert env.full_observation_spec[keys.STRUCTURE_MASK].shape == (3, N, 3)
    assert env.full_observation_spec[keys.INVALID_ACTIONS].dtype == torch.int64
    competevo = TransformedEnv(
        StageContractEnv(batch_size=3, morphology="ant_no_aux"), AttributeStage(1, mode="competevo")
    )
    assert competevo.full_action_spec[keys.ATTRIBUTE_ACTION].shape == (3, N, 5)
    assert keys.STRUCTURE_ACTION not in competevo.full_action_spec.keys(True)


@pytest.mark.parametrize(
    ("variant", "expected"),
    [("both", [0] * 5 + [1] + [2] * 3), ("attribute", [1] + [2] * 3), ("none", [2] * 3)],
)
def test_episode_timing(variant, expected):
    base = StageContractEnv(batch_size=2, morphology="ant_no_aux" if variant == "attribute" else "atomic")
    env = TransformedEnv(base, _stages(variant))
    torch.manual_seed(0)
    rollout = env.rollout(len(expected) + 2, break_when_any_done=False)
    stages = rollout[keys.STAGE][0].tolist()
    assert stages[: len(expected)] == expected
    assert stages[len(expected)] == expected[0]  # the next episode starts again
    reward = rollout[("next", keys.REWARD)][0, :, 0]
    design = torch.tensor(stages) != int(Stage.CONTROL)
    assert reward[design].eq(0).all() and reward[~design].eq(1).all()
    # one model per element and episode is compiled, at the step into control
    into_control = rollout[keys.STAGE].ne(int(Stage.CONTROL)) & rollout["next", keys.STAGE].eq(int(Stage.CONTROL))
    assert len(base.compiled) == int(into_control.sum())
    assert (len(base.compiled) > 0) == (variant != "none")


def test_structure_changes_morphology_and_caller_keeps_pre_action_state():
    env = TransformedEnv(StageContractEnv(batch_size=8), Compose(StructureStage(5), AttributeStage(1)))
    td = env.reset()
    before = td.clone()
    td.set(keys.STRUCTURE_ACTION, torch.ones(8, N, dtype=torch.int64))  # add everywhere
    out = env.step(td)
    # the caller's root entries are unchanged (transitions keep the pre-action state)
    for key in (keys.MORPHOLOGY, keys.STRUCTURE_STEPS_LEFT, keys.INVALID_ACTIONS):
        assert (out.get(key) == before.get(key)).all()
    nxt = out["next"]
    assert nxt[keys.MORPHOLOGY][D.NODE_MASK_KEY].sum(-1).eq(2).all()
    assert nxt[keys.STRUCTURE_STEPS_LEFT].eq(4).all() and nxt[keys.STAGE].eq(int(Stage.STRUCTURE)).all()
    # N - 1 padding rows chose "add": all invalid
    assert nxt[keys.INVALID_ACTIONS].eq(N - 1).all()
    assert nxt[keys.STRUCTURE_MASK][:, 1].tolist() == [[True, True, True]] * 8  # new leaf hip
    # the mask in the observation matches the next morphology: every choice on real nodes (the code's
    # unmasked sampling; StructureStage(masked=True) publishes structure_mask instead)
    torch.testing.assert_close(nxt[keys.STRUCTURE_MASK], D.every_choice(nxt[keys.MORPHOLOGY]))


def test_only_elements_in_the_stage_are_edited():
    env = TransformedEnv(StageContractEnv(batch_size=2), Compose(StructureStage(5), AttributeStage(1)))
    td = env.reset()
    td.set(keys.STAGE, torch.tensor([int(Stage.STRUCTURE), int(Stage.ATTRIBUTE)]))
    td.set(keys.STRUCTURE_ACTION, torch.ones(2, N, dtype=torch.int64))
    td.set(keys.ATTRIBUTE_ACTION, torch.ones(2, N, D.attribute_dim()))
    edited = env.transform.inv(td)
    assert edited[keys.MORPHOLOGY][D.NODE_MASK_KEY].sum(-1).tolist() == [2, 1]
    assert edited[keys.STRUCTURE_STEPS_LEFT].tolist() == [4, 5]
    assert edited[keys.ATTRIBUTE_STEPS_LEFT].tolist() == [1, 0]
    # element 1 is a torso alone: the default bounds keep the torso (design pressure: ``AttributeBounds.root_radius``)
    radius = edited[keys.MORPHOLOGY][D.RADIUS_KEY]
    assert radius[0, 0] == pytest.approx(0.25) and radius[1, 0] == pytest.approx(0.25)
    assert edited[keys.INVALID_ACTIONS].tolist() == [N - 1, 0]


def test_design_result_converts_to_mjcf():
    env = TransformedEnv(StageContractEnv(batch_size=6), Compose(StructureStage(5), AttributeStage(1)))
    torch.manual_seed(3)
    td = env.reset()
    for _ in range(6):
        td = env.rand_step(td)
        for i in range(6):
            body = Morphology.from_tensordict(td["next", keys.MORPHOLOGY][i])
            model = mujoco.MjModel.from_xml_string(to_mjcf([body]))
            assert model.nu == body.num_hinges
        td = step_mdp(td)
    assert td[keys.STAGE].eq(int(Stage.CONTROL)).all()


def test_collector_runs_through_stage_transitions():
    env = TransformedEnv(StageContractEnv(batch_size=4, episode_len=4), Compose(StructureStage(5), AttributeStage(1)))
    collector = Collector(
        env, None, frames_per_batch=4 * 25, total_frames=4 * 50, auto_register_policy_transforms=False
    )
    seen = set()
    for batch in collector:
        seen.update(batch[keys.STAGE].flatten().tolist())
        assert batch[keys.MORPHOLOGY][D.NODE_MASK_KEY].sum(-1).le(N).all()
        done = batch["next", keys.DONE][..., 0]
        # every episode ends with a control step, and the step after a done is a fresh structure step
        assert batch[keys.STAGE][done].eq(int(Stage.CONTROL)).all()
        after = done[:, :-1]
        assert batch[keys.STAGE][:, 1:][after].eq(int(Stage.STRUCTURE)).all()
        assert batch[keys.STRUCTURE_STEPS_LEFT][:, 1:][after].eq(5).all()
    collector.shutdown()
    assert seen == {0, 1, 2}


def test_arguments_are_checked():
    with pytest.raises(ValueError, match="StructureStage.n_steps"):
        StructureStage(0)
    with pytest.raises(ValueError, match="max_depth"):
        StructureStage(5, max_depth=0)
    with pytest.raises(ValueError, match="AttributeStage.mode"):
        AttributeStage(1, mode="random")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="AttributeStage.n_steps"):
        AttributeStage(2, mode="competevo")
    with pytest.raises(ValueError, match="edit_range"):
        AttributeStage(1, mode="competevo", edit_range=True)


def test_inverse_pass_needs_stage():
    env = TransformedEnv(StageContractEnv(batch_size=2), StructureStage(5))
    td = env.reset().exclude(keys.STAGE)
    with pytest.raises(KeyError, match="STAGE"):
        env.transform.inv(td)


def test_contract_env_docstring_example_runs():
    import doctest

    import equievo.testing.stage_contract as module

    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS)
    assert result.attempted > 0 and result.failed == 0


def test_contract_env_is_public_and_checked():
    import equievo.testing

    assert "StageContractEnv" in equievo.testing.__all__ and "StageContractEnv" in dir(equievo.testing)
    with pytest.raises(ValueError, match="episode_len"):
        StageContractEnv(episode_len=0)
    with pytest.raises(AttributeError, match="NoSuchHelper"):
        equievo.testing.NoSuchHelper  # noqa: B018


# --- the real task env ---------------------------------------------------------------


def _ant_env(variant: str, batch: int = 3, **kwargs):
    from equievo.envs.tasks.navigation.ant import AntNavigation

    morphology = "ant_no_aux" if variant == "attribute" else "atomic"
    base = AntNavigation(batch_size=[batch], morphology=morphology, max_nodes=N, seed=0, num_threads=1, **kwargs)
    return base, TransformedEnv(base, _stages(variant))


@pytest.mark.parametrize("variant", ["both", "attribute", "none"])
def test_ant_navigation_specs_and_timing(variant):
    base, env = _ant_env(variant, max_control_steps=4, healthy_z=(-10.0, 10.0))
    check_env_specs(env, seed=0)
    expected = {"both": [0] * 5 + [1] + [2] * 4, "attribute": [1] + [2] * 4, "none": [2] * 4}[variant]
    torch.manual_seed(1)
    rollout = env.rollout(len(expected) + 1, break_when_any_done=False)
    stages = rollout[keys.STAGE]
    assert stages[0].tolist()[: len(expected)] == expected and stages[0, len(expected)] == expected[0]
    design = stages != int(Stage.CONTROL)
    assert rollout["next", keys.REWARD][..., 0][design].eq(0).all()
    assert rollout["next", keys.DONE][..., 0][design].logical_not().all()
    first = len(expected) - 4  # the first control step of the episode
    steps = rollout["next", keys.CONTROL_STEPS][:, first : len(expected), 0]
    assert steps.tolist() == [[1, 2, 3, 4]] * 3
    for key in (keys.NODE_SCALARS, keys.NODE_VECTORS, keys.GOAL):
        assert torch.isfinite(rollout["next", key]).all()
    # the control episode runs the evolved body: actuators and the MuJoCo model follow it
    control_morph = rollout[keys.MORPHOLOGY][:, first]
    torch.testing.assert_close(rollout[keys.ACTUATOR_MASK][:, first], control_morph[D.JOINT_MASK_KEY])
    env.set_seed(0)
    torch.manual_seed(1)
    partial = env.rollout(len(expected) - 1, break_when_any_done=False)  # ends inside the control episode
    for i in range(3):
        body = Morphology.from_tensordict(partial["next", keys.MORPHOLOGY][i, -1])
        assert base.morphology(i) == body
        assert base._physics.models[i].nu == body.num_hinges
        assert mujoco.MjModel.from_xml_string(to_mjcf([body])).nu == body.num_hinges
    if variant != "none":
        assert not (partial["next", keys.MORPHOLOGY][:, -1] == partial[keys.MORPHOLOGY][:, 0]).all()


def test_ant_navigation_reset_restores_initial_morphology():
    base, env = _ant_env("both")
    td = env.reset()
    initial = td[keys.MORPHOLOGY].clone()
    for _ in range(3):
        td = env.rand_action(td).set(keys.STRUCTURE_ACTION, torch.ones(3, N, dtype=torch.int64))
        td = step_mdp(env.step(td))
    assert td[keys.MORPHOLOGY][D.NODE_MASK_KEY].sum(-1).gt(1).all()
    again = env.reset()
    assert (again[keys.MORPHOLOGY] == initial).all()
    assert again[keys.STRUCTURE_STEPS_LEFT].eq(5).all() and again[keys.STAGE].eq(int(Stage.STRUCTURE)).all()


def test_ant_navigation_collector_through_stages():
    _, env = _ant_env("both", batch=4, max_control_steps=6)
    collector = Collector(
        env, None, frames_per_batch=4 * 15, total_frames=4 * 30, auto_register_policy_transforms=False
    )
    stages = set()
    for batch in collector:
        stages.update(batch[keys.STAGE].flatten().tolist())
        assert torch.isfinite(batch["next", keys.NODE_SCALARS]).all()
        assert batch["next", keys.MORPHOLOGY][D.NODE_MASK_KEY].sum(-1).le(N).all()
        mask = batch["next", keys.STRUCTURE_MASK]
        torch.testing.assert_close(mask, D.every_choice(batch["next", keys.MORPHOLOGY].reshape(-1)).reshape(mask.shape))
    collector.shutdown()
    assert stages == {0, 1, 2}


def test_ant_navigation_compile_failure_ends_episode(monkeypatch):
    from equievo.envs.morphology.tree import MorphologyError

    base, env = _ant_env("attribute")
    real = base._compile_cached
    calls = []

    def failing_first(morph, key):
        calls.append(key)
        if len(calls) == 1:
            raise MorphologyError("forced compile failure")
        return real(morph, key)

    monkeypatch.setattr(base, "_compile_cached", failing_first)
    td = env.rand_step(env.reset())
    nxt = td["next"]
    assert nxt[keys.DONE][:, 0].tolist() == [True, False, False]
    assert nxt[keys.END_REASON][:, 0].tolist() == [4, 0, 0]
    assert nxt[keys.STAGE].eq(int(Stage.CONTROL)).all()
    # the rest of the batch goes on with its control episode
    td = env.rand_step(step_mdp(td))
    assert td["next", keys.CONTROL_STEPS][1:, 0].eq(1).all()


@pytest.mark.parametrize("variant", ["both", "attribute"])
def test_first_design_observation_is_the_rest_pose(variant):
    from equievo.channels import SCALAR_LAYOUT, VECTOR_LAYOUT

    base, env = _ant_env(variant, batch=3)
    for td in (env.reset(), env.reset(TensorDict({"_reset": torch.tensor([True, False, True])}, [3]))):
        rows = td[keys.STAGE] != int(Stage.CONTROL)
        assert rows.any()
        scalars, vectors = td[keys.NODE_SCALARS][rows], td[keys.NODE_VECTORS][rows]
        # the task env's control start draws joint noise and a goal; design steps must not see them
        assert scalars[..., SCALAR_LAYOUT["joint_velocity"]].eq(0).all()
        assert vectors[..., VECTOR_LAYOUT["linear_velocity"]].eq(0).all()
        assert td[keys.GOAL][rows].eq(0).all()


def test_actions_that_require_grad_step_through_the_stages():
    # a policy called outside torch.no_grad hands over actions that carry autograd history
    base, env = _ant_env("attribute", batch=2)
    td = env.reset()
    weight = torch.ones((), requires_grad=True)
    td = env.rand_action(td)
    td.set(keys.ATTRIBUTE_ACTION, td[keys.ATTRIBUTE_ACTION] * weight)
    td.set(keys.ACTION, td[keys.ACTION] * weight)
    out = env.step(td)["next"]
    assert out[keys.STAGE].eq(int(Stage.CONTROL)).all()
    assert not out[keys.MORPHOLOGY][D.BONE_KEY].requires_grad


def test_attribute_mask_is_published_and_follows_the_morphology():
    stages = Compose(StructureStage(5), AttributeStage(1))
    env = TransformedEnv(StageContractEnv(batch_size=2, morphology="four_leg"), stages)
    assert env.full_observation_spec[keys.ATTRIBUTE_MASK].shape == (2, N, D.attribute_dim())
    assert env.full_observation_spec[keys.ATTRIBUTE_MASK].dtype == torch.bool
    td = env.reset()
    torch.testing.assert_close(td[keys.ATTRIBUTE_MASK], D.attribute_mask(td[keys.MORPHOLOGY]))
    # root and padding: nothing; a leg: bone x, y, radius and its one gear
    assert not td[keys.ATTRIBUTE_MASK][:, 0].any() and not td[keys.ATTRIBUTE_MASK][:, 5:].any()
    assert td[keys.ATTRIBUTE_MASK][0, 1].tolist() == [True, True, False, True, True, False, False]
    action = torch.zeros(2, N, dtype=torch.int64)
    action[:, 1] = D.ADD
    td.set(keys.STRUCTURE_ACTION, action)
    td.set(keys.ATTRIBUTE_ACTION, torch.zeros(2, N, D.attribute_dim()))
    td = step_mdp(env.step(td.set(keys.ACTION, torch.zeros(2, N, 3))))
    assert td[keys.MORPHOLOGY][D.NODE_MASK_KEY].sum(-1).tolist() == [6, 6]
    torch.testing.assert_close(td[keys.ATTRIBUTE_MASK], D.attribute_mask(td[keys.MORPHOLOGY]))
    assert td[keys.ATTRIBUTE_MASK][:, 5].any(-1).all()
    xyz = TransformedEnv(
        StageContractEnv(batch_size=2, morphology="four_leg"),
        AttributeStage(1, bounds=D.AttributeBounds(bone=(-0.5, 0.5), bone_plane="xyz")),
    )
    assert xyz.reset()[keys.ATTRIBUTE_MASK][0, 1, 2]


@pytest.mark.parametrize(
    ("field", "value", "body"),
    [
        ("max_depth", 2, "ant_no_aux"),
        ("max_children", 0, "ant_no_aux"),
        ("root_max_children", 0, "atomic"),
        ("min_remove_depth", 2, "four_leg"),
    ],
)
def test_every_structure_rule_changes_the_mask(field, value, body):
    td = TensorDict({keys.MORPHOLOGY: stack_morphologies([preset(body)], max_nodes=N)}, batch_size=[1])
    default = StructureStage(5, masked=True)
    changed = StructureStage(5, masked=True, **{field: value})
    assert getattr(changed.limits, field) == value and getattr(default.limits, field) != value
    assert not torch.equal(default._mask(td), changed._mask(td))
