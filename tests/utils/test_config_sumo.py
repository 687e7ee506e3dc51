"""The ``ants_sumo`` task group, the ``selfplay`` section and the presets for sumo."""

from __future__ import annotations

import pytest

from equievo.configs import ConfigError, config_from_dict, make_config


def test_ants_sumo_defaults_follow_the_spec():
    cfg = make_config(["task=ants_sumo", "preset=paper"])
    t = cfg.task
    assert t.max_control_steps == 500 and t.structure_steps == 0 and t.attribute_steps == 1
    assert t.attribute_mode == "competevo" and (t.size_scale, t.gear_scale) == (0.5, 0.4)
    assert (t.win_reward, t.lose_penalty, t.draw_penalty) == (2000.0, 2000.0, 1000.0)
    assert (t.ctrl_cost_weight, t.push_weight, t.move_weight, t.survive_reward) == (0.1, 10.0, 10.0, 2.0)
    assert tuple(t.arena_radius) == (2.5, 4.5) and t.dense_anneal_iterations == 1000
    assert cfg.selfplay.delta == 0.5 and cfg.selfplay.opponent_method == ""


@pytest.mark.parametrize("preset", ["tiny", "quick", "standard", "paper"])
def test_every_preset_builds_for_sumo(preset):
    cfg = make_config(["task=ants_sumo", f"preset={preset}"])
    assert cfg.collector.num_envs % 2 == 0
    if preset in ("tiny", "quick"):  # whole episodes in one batch: T >= 1 design + control steps
        assert cfg.collector.frames_per_env >= cfg.task.max_control_steps + 1


def test_opponent_method_alias_sets_side_one():
    cfg = make_config(["task=ants_sumo", "preset=tiny", "method=equievo", "opponent_method=plain"])
    side0, side1 = cfg.selfplay.side_methods(cfg.method)
    assert (side0.name, side0.evolve) == ("equievo", True)
    assert (side1.name, side1.evolve, side1.frame) == ("plain", False, "none")
    assert cfg.run_name == "ants_sumo_equievo_vs_plain_seed0"
    same = make_config(["task=ants_sumo", "preset=tiny", "method=evo"])
    assert [m.name for m in same.selfplay.side_methods(same.method)] == ["evo", "evo"]
    assert same.run_name == "ants_sumo_evo_seed0"
    assert config_from_dict(cfg.to_dict()).selfplay.opponent_method == "plain"


@pytest.mark.parametrize(
    "args, pattern",
    [
        (
            ["collector.num_envs=3", "collector.frames_per_batch=60", "ppo.minibatch_size=30"],
            r"collector.num_envs.*even",
        ),
        (["selfplay.delta=1.0"], r"selfplay.delta"),
        (["task.arena_radius=[3,2]"], r"task.arena_radius"),
        (["task.win_reward=-1"], r"task.win_reward"),
        (["task.dense_anneal_iterations=-1"], r"task.dense_anneal_iterations"),
        (["task.structure_steps=2"], r"task.structure_steps"),
        (["opponent_method=fancy"], r"opponent_method"),
        (["selfplay.opponent_method=fancy"], r"selfplay.opponent_method: expected one of"),
    ],
)
def test_sumo_errors_name_the_field(args, pattern):
    with pytest.raises(ConfigError, match=pattern):
        make_config(["task=ants_sumo", "preset=tiny", *args])


def test_old_checkpoint_configs_without_selfplay_still_load():
    data = make_config(["preset=tiny"]).to_dict()
    del data["selfplay"], data["resume"]
    assert config_from_dict(data).selfplay.delta == 0.5


def test_paper_and_standard_presets_keep_the_sumo_episode_length():
    assert make_config(["task=ants_sumo", "preset=standard"]).task.max_control_steps == 500
    assert make_config(["preset=standard"]).task.max_control_steps == 1000  # navigation unchanged
    assert make_config(["task=ants_sumo", "preset=paper", "task.max_control_steps=300"]).task.max_control_steps == 300


def test_the_train_sumo_primary_config_implies_the_task():
    assert make_config(["preset=tiny"], config_name="train_sumo").task.name == "ants_sumo"
    via_train = make_config(["task=ants_sumo", "preset=tiny", "opponent_method=evo"])
    assert via_train == make_config(["preset=tiny", "opponent_method=evo"], config_name="train_sumo")
