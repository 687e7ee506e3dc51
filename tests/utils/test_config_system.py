"""make_config (Hydra's compose API over equievo's groups): groups, presets, typed overrides,
range checks, errors and the dict round trip."""

from __future__ import annotations

import json
import math

import pytest

from equievo.configs import METHODS, PRESETS, TASKS, ConfigError, config_from_dict, make_config
from equievo.utils.checkpoint import check_weights_only_safe


def test_defaults_are_quick_equievo_ant():
    cfg = make_config()
    assert (cfg.preset, cfg.task.name, cfg.method.name) == ("quick", "ant_navigation", "equievo")
    assert cfg.method.evolve and cfg.method.frame == "learned"
    assert cfg.collector.frames_per_batch == 4096 and cfg.task.max_control_steps == 200
    assert cfg.collector.frames_per_env >= 200 + 6 and cfg.resume == ""


def test_paper_preset_matches_table_2():
    cfg = make_config(["preset=paper"])
    c, p = cfg.collector, cfg.ppo
    assert (c.frames_per_batch, p.minibatch_size, p.epochs, c.iterations) == (50_000, 2048, 10, 500)
    assert (p.gamma, p.lmbda, p.lr_policy, p.lr_value) == (0.995, 0.95, 5e-5, 3e-4)
    assert (p.clip_epsilon, p.max_grad_norm) == (0.2, 40.0)
    assert cfg.task.max_control_steps == 1000
    assert cfg.collector.frames_per_env == 1250 and c.total_frames == 25_000_000


def test_tiny_preset_is_small():
    cfg = make_config(["preset=tiny"])
    assert cfg.collector.total_frames <= 500 and cfg.collector.iterations == 2
    assert cfg.network.control_hidden == (8, 8)


@pytest.mark.parametrize(
    "method, evolve, frame",
    [("plain", False, "none"), ("equi", False, "learned"), ("evo", True, "none"), ("equievo", True, "learned")],
)
def test_methods(method, evolve, frame):
    cfg = make_config([f"method={method}"])
    assert (cfg.method.name, cfg.method.evolve, cfg.method.frame) == (method, evolve, frame)


def test_typed_overrides():
    cfg = make_config(
        [
            "ppo.lr_policy=1e-4",
            "ppo.epochs=3",
            "seed=7",
            "method=evo",
            "method.frame=goal",
            "method.jsmlp=true",
            "ppo.clip_value=null",
            "network.value_mlp=[128,64]",
            "task.forward_reward_weight=5",
            "collector.frames_per_batch=8000",
            "logging.backend=wandb",
            "ppo.loss_critic_type=smooth_l1",
            "task.goal_distance=[2.5,3]",
        ]
    )
    assert cfg.ppo.lr_policy == 1e-4 and isinstance(cfg.ppo.epochs, int) and cfg.ppo.epochs == 3
    assert cfg.seed == 7 and cfg.method.name == "evo" and cfg.method.frame == "goal"
    assert cfg.method.jsmlp is True and cfg.ppo.clip_value is None
    assert cfg.network.value_mlp == (128, 64) and cfg.task.forward_reward_weight == 5.0
    assert isinstance(cfg.task.forward_reward_weight, float)
    assert cfg.collector.frames_per_batch == 8000 and cfg.logging.backend == ("csv", "wandb")
    assert cfg.task.goal_distance == (2.5, 3.0)
    assert make_config(["ppo.clip_value=0.3"]).ppo.clip_value == 0.3
    assert make_config(["method.jsmlp=yes"]).method.jsmlp is True  # OmegaConf's bool words


def test_a_typical_command_line():
    cfg = make_config(
        [
            "task=humanoid_navigation",
            "method=plain",
            "preset=quick",
            "ppo.lr_policy=1e-4",
            "collector.num_envs=8",
            "seed=2",
        ]
    )
    assert (cfg.task.name, cfg.method.name, cfg.collector.num_envs, cfg.seed) == ("humanoid_navigation", "plain", 8, 2)
    assert cfg.run_name == "humanoid_navigation_plain_seed2"


def test_user_override_beats_preset_and_method():
    cfg = make_config(["task.max_control_steps=50", "preset=paper", "method.frame=heading", "method=equi"])
    assert cfg.task.max_control_steps == 50 and cfg.method.frame == "heading"


def test_ablation_frames():
    cfg = make_config(["method.equi_actor_only=true"])
    assert (cfg.method.actor_frame, cfg.method.critic_frame) == ("learned", "none")
    cfg = make_config(["method.equi_critic_only=true"])
    assert (cfg.method.actor_frame, cfg.method.critic_frame) == ("none", "learned")
    with pytest.raises(ConfigError, match="at most one"):
        make_config(["method.equi_actor_only=true", "method.equi_critic_only=true"])
    with pytest.raises(ConfigError, match="need a frame"):
        make_config(["method=plain", "method.equi_actor_only=true"])


@pytest.mark.parametrize(
    "args, pattern",
    [
        # Hydra's own messages list the group's options
        (
            ["task=humanoid_walk"],
            r"(?s)task/humanoid_walk.*Available options in 'task'.*ant_navigation.*ants_sumo.*humanoid_navigation",
        ),
        (["method=equievo2"], r"(?s)Available options in 'method'.*equi.*equievo.*evo.*plain"),
        (["preset=huge"], r"(?s)Available options in 'preset'.*paper.*quick.*standard.*tiny"),
        (["opponent_method=fancy"], r"(?s)Available options in 'opponent_method'.*plain"),
        # unknown keys are named
        (["ppo.learning_rate=1"], r"(?s)'ppo.learning_rate'.*Key 'learning_rate' not in 'PPOConfig'"),
        (["sed=1"], r"(?s)'sed'.*Key 'sed' not in 'Config'"),
        (["ppo.epochs=ten"], r"(?s)ppo.epochs=ten.*could not be converted to Integer"),
        (["ppo.epochs=2.5"], r"(?s)ppo.epochs.*Integer"),
        (["method.frame=lrf"], r"method.frame: expected one of \['learned', 'goal', 'heading', 'none'\], got 'lrf'"),
        (["method.jsmlp=maybe"], r"(?s)method.jsmlp.*not a valid bool"),
        (["ppo=3"], r"(?s)ppo=3.*PPOConfig"),
        (["epochs"], r"Error parsing override 'epochs'"),
        (["task.goal_distance=2.5,3"], r"(?s)Ambiguous value.*key=\[value1,value2\]"),
        (["task.name=humanoid_navigation"], r"task.name: set by the task group, use task=<name>"),
        (["method.name=plain"], r"method.name: set by the method group"),
        (["collector.frames_per_batch=100", "collector.num_envs=16"], r"multiple of collector.num_envs"),
        (["ppo.minibatch_size=100000"], r"ppo.minibatch_size"),
    ],
)
def test_errors_name_key_and_choices(args, pattern):
    with pytest.raises(ConfigError, match=pattern):
        make_config(args)


@pytest.mark.parametrize(
    "arg, pattern",
    [
        ("task.goal_radius=nan", r"task.goal_radius: expected a finite number > 0, got nan"),
        ("task.goal_radius=0", r"task.goal_radius: expected a number > 0, got 0"),
        ("task.success_reward=inf", r"task.success_reward: expected a finite number, got inf"),
        ("task.healthy_z=[0.2,nan]", r"task.healthy_z: expected a finite number"),
        ("task.healthy_z=[0.9,0.2]", r"task.healthy_z: expected \(low, high\) with low < high"),
        ("task.goal_distance=[1,2,3]", r"task.goal_distance: expected 2 values, got 3"),
        ("task.radius_bounds=[-0.1,0.2]", r"task.radius_bounds: expected a number > 0"),
        ("ppo.gamma=1.5", r"ppo.gamma: expected a number >= 0 and <= 1, got 1.5"),
        ("ppo.lmbda=-0.1", r"ppo.lmbda: expected a number >= 0 and <= 1"),
        ("ppo.lr_policy=-1e-4", r"ppo.lr_policy: expected a number > 0"),
        ("ppo.clip_value=-1", r"ppo.clip_value: expected a number > 0"),
        ("ppo.epochs=0", r"ppo.epochs: expected a number >= 1, got 0"),
        ("collector.num_envs=-2", r"collector.num_envs: expected a number >= 1, got -2"),
        ("collector.iterations=0", r"collector.iterations"),
        ("task.structure_steps=-1", r"task.structure_steps: expected a number >= 0"),
        ("task.max_nodes=0", r"task.max_nodes"),
        ("task.size_scale=1", r"task.size_scale: expected a number >= 0 and < 1, got 1"),
        ("task.init_noise=-0.1", r"task.init_noise: expected a number >= 0"),
        (
            "task.start=sideways",
            r"task.start: expected one of \['paper_code', 'transform2act', 'rest_pose', "
            r"'paper_code_humanoid', 'paper_code_sumo'\]",
        ),
        ("selfplay.delta=1.0", r"selfplay.delta: expected a number >= 0 and < 1"),
        ("network.value_hidden=[64,0]", r"network.value_hidden: expected a number >= 1, got 0"),
        ("logging.checkpoint_every=0", r"logging.checkpoint_every"),
        ("logging.backend=mlflow", r"logging.backend: expected one of \['csv', 'wandb', 'tensorboard'\]"),
        ("logging.backend=[csv,mlflow]", r"logging.backend: expected one of .* got \['csv', 'mlflow'\]"),
        ("seed=-1", r"seed: expected a number >= 0"),
    ],
)
def test_out_of_range_values_are_refused_when_the_config_is_built(arg, pattern):
    with pytest.raises(ConfigError, match=pattern):
        make_config([arg])


def test_critic_thread_needs_two_update_threads():
    assert make_config(["ppo.critic_thread=true"]).ppo.critic_thread is True
    with pytest.raises(ConfigError, match=r"ppo.critic_thread: .* expected ppo.update_threads >= 2, got 1"):
        make_config(["ppo.critic_thread=true", "ppo.update_threads=1"])


def test_logging_backends_are_a_list_with_csv_implied():
    assert make_config([]).logging.backend == ("csv",)
    assert make_config(["logging.backend=[wandb,tensorboard,wandb]"]).logging.backend == ("csv", "wandb", "tensorboard")
    cfg = make_config(["logging.wandb_group=fig4", "logging.wandb_tags=[quick,ant]", "logging.wandb_entity=lab"])
    assert (cfg.logging.wandb_group, cfg.logging.wandb_tags, cfg.logging.wandb_entity) == (
        "fig4",
        ("quick", "ant"),
        "lab",
    )
    old = make_config([]).to_dict()
    old["logging"]["backend"] = "wandb"  # a config.json / checkpoint written before the list
    assert config_from_dict(old).logging.backend == ("csv", "wandb")


def test_dict_round_trip_and_safety():
    cfg = make_config(["method=evo", "preset=tiny", "ppo.clip_value=0.1", "seed=4"])
    data = cfg.to_dict()
    check_weights_only_safe(data)
    assert json.loads(json.dumps(data)) == data
    back = config_from_dict(json.loads(json.dumps(data)))
    assert back == cfg
    assert back.network.value_mlp == (16,)
    data["ppo"]["epochs"] = "three"
    with pytest.raises(ConfigError, match=r"(?s)Integer.*full_key: ppo.epochs"):
        config_from_dict(data)
    data["ppo"]["epochs"] = 3
    data["ppo"]["epoch"] = 3
    with pytest.raises(ConfigError, match=r"(?s)Key 'epoch' not in 'PPOConfig'"):
        config_from_dict(data)
    data["ppo"].pop("epoch")
    data["task"]["goal_radius"] = math.nan
    with pytest.raises(ConfigError, match="task.goal_radius"):
        config_from_dict(data)


def test_run_name_and_registries():
    assert make_config(["seed=2", "method=plain"]).run_name == "ant_navigation_plain_seed2"
    assert make_config(["logging.exp_name=abc"]).run_name == "abc"
    assert set(METHODS) == {"plain", "equi", "evo", "equievo"}
    assert set(PRESETS) >= {"paper", "quick", "tiny"} and "ant_navigation" in TASKS


def test_presets_that_reproduce_the_paper_run_1000_step_episodes():
    for name in ("paper", "standard"):
        cfg = make_config([f"preset={name}"])
        assert cfg.task.max_control_steps == 1000, name
        # one whole episode (design steps included) fits in every env's share of a batch
        assert cfg.collector.frames_per_env >= 1000 + cfg.task.structure_steps + cfg.task.attribute_steps, name
    frames = [make_config([f"preset={n}"]).collector.total_frames for n in ("quick", "standard", "paper")]
    quick, standard, paper = frames
    assert quick < standard < paper


def test_new_defaults_follow_the_papers_code():
    t, n = make_config().task, make_config().network
    assert t.initial_morphology == "four_leg" and t.structure_rules() == {
        "max_depth": 4,
        "max_children": 2,
        "root_max_children": 0,
        "min_remove_depth": 2,
        "freeze_first_child": True,
    }
    assert t.start_state() == {"start_height": 0.75, "start_height_noise": 0.0, "init_noise": 0.0}
    bounds = (t.bone_plane, t.bone_bound, t.radius_bounds, t.gear_bounds)
    assert bounds == ("xy", (-0.4, 0.4), (0.03, 0.10), (20.0, 400.0))
    assert t.hip_hinges == "pitch" and n.attribute_log_std is None and make_config().attribute_log_std() == -2.3
    atomic = make_config(["task.initial_morphology=atomic"]).task
    assert atomic.structure_rules()["root_max_children"] == 4 and atomic.structure_rules()["min_remove_depth"] == 1
    assert atomic.structure_rules()["freeze_first_child"] is False
    t2a = make_config(["task.start=transform2act", "task.init_noise=0.05"]).task.start_state()
    assert t2a == {"start_height": 0.4, "start_height_noise": 0.1, "init_noise": 0.05}
    with pytest.raises(ConfigError, match="task.root_max_children"):
        make_config(["task.initial_morphology=atomic", "task.root_max_children=0"])
