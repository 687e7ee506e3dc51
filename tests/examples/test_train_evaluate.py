"""Smoke tests: the real example scripts on the tiny preset (a few hundred frames)."""

from __future__ import annotations

import json

import evaluate  # noqa: E402  (examples/, see conftest.py)
import pytest
import torch
import train  # noqa: E402

from equievo.configs import ConfigError
from equievo.envs import Morphology
from equievo.utils.checkpoint import load_checkpoint

TINY = ["preset=tiny", "collector.num_threads=1"]


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs")
    result = train.main(TINY + [f"logging.output_dir={out}", "collector.iterations=4"])
    return out, result


def test_train_writes_logs_checkpoints_and_eval(tiny_run):
    out, result = tiny_run
    run = out / "ant_navigation_equievo_seed0"
    assert (run / "checkpoints" / "last.pt").exists()
    assert sorted(p.name for p in (run / "checkpoints").glob("iter_*.pt")) == [f"iter_{i:04d}.pt" for i in range(1, 5)]
    scalars = run / "scalars"
    for metric in ("loss/loss_objective", "loss/loss_critic", "time/fps", "time/cpu_s", "train/reward_per_step"):
        assert (scalars / f"{metric}.csv").exists(), metric
    lines = (scalars / "loss" / "loss_objective.csv").read_text().strip().splitlines()
    assert len(lines) == 4
    evaluation = json.loads((run / "eval.json").read_text())
    assert evaluation["episodes"] == 1 and evaluation["iteration"] == 4
    (body,) = evaluation["bodies"]  # the controlled body, for the pictures of evolved bodies
    assert Morphology.from_dict(body).num_nodes == evaluation["nodes"][0]
    ckpt = load_checkpoint(run / "checkpoints" / "last.pt")
    assert ckpt["iteration"] == 4 and ckpt["frames"] == 4 * 64


def test_resume_reproduces_the_uninterrupted_run(tiny_run, tmp_path):
    out, _ = tiny_run
    straight = load_checkpoint(out / "ant_navigation_equievo_seed0" / "checkpoints" / "iter_0004.pt")
    half = out / "ant_navigation_equievo_seed0" / "checkpoints" / "iter_0002.pt"
    train.main([f"resume={half}", f"logging.output_dir={tmp_path}", "collector.iterations=4"])
    resumed = load_checkpoint(tmp_path / "ant_navigation_equievo_seed0" / "checkpoints" / "last.pt")
    assert resumed["iteration"] == 4 and resumed["frames"] == straight["frames"]
    for name in ("actor", "critic"):
        for key, value in straight[name].items():
            torch.testing.assert_close(resumed[name][key], value, rtol=0, atol=0, msg=f"{name}.{key}")


def test_evaluate_writes_json_video_pictures_and_mjcf(tiny_run, tmp_path):
    import mujoco

    out, _ = tiny_run
    ckpt = out / "ant_navigation_equievo_seed0" / "checkpoints" / "last.pt"
    result = evaluate.main([f"checkpoint={ckpt}", "episodes=2", f"out={tmp_path}"])
    assert result["episodes"] == 2 and set(result) >= {"return_mean", "return_std", "goals_mean", "goals_std"}
    assert (tmp_path / "eval.json").exists() and (tmp_path / "morphology.png").exists()
    assert len(list(tmp_path.glob("design_step_*.png"))) == 6  # 5 structure + 1 attribute steps
    video = tmp_path / "episode.mp4"
    assert video.exists() and video.stat().st_size > 1000
    model = mujoco.MjModel.from_xml_string((tmp_path / "morphology.xml").read_text())
    assert model.nu == result["morphology_hinges"]  # the evolved body, loaded in plain MuJoCo


@pytest.mark.parametrize(
    "argv, expected",
    [
        (["task=cartpole"], "(?s)Available options in 'task'.*ant_navigation"),
        (["method=equivariant"], "(?s)Available options in 'method'.*equievo"),
        (["ppo.learning_rate=1e-3"], "ppo.learning_rate"),
        (["task.goal_radius=nan"], "task.goal_radius: expected a finite number"),
    ],
)
def test_bad_config_names_the_valid_choices(argv, expected):
    with pytest.raises(ConfigError, match=expected):
        train.main(TINY + argv)


@pytest.mark.parametrize(
    "argv, expected",
    [
        (["method=plain"], "method: a resumed run keeps its task, method, preset"),
        (["ppo.learning_rate=1e-3"], "unknown config key 'ppo.learning_rate'"),
        (["collector.iterations=-1"], "collector.iterations: expected a number >= 1"),
        (["seed=0,1"], "plain key=value overrides only"),
    ],
)
def test_resume_takes_field_overrides_only(tiny_run, argv, expected):
    out, _ = tiny_run
    half = out / "ant_navigation_equievo_seed0" / "checkpoints" / "iter_0002.pt"
    with pytest.raises(ConfigError, match=expected):
        train.main([f"resume={half}", *argv])


def test_plot_draws_the_curves(tiny_run, tmp_path):
    import plot

    out, _ = tiny_run
    png, pdf = plot.main([f"root={out}", "metric=train/reward_per_step", f"out={tmp_path / 'curves.png'}"])
    assert png.exists() and png.stat().st_size > 5000 and pdf.read_bytes()[:4] == b"%PDF"
    wall = plot.main([f"root={out}", "metric=train/reward_per_step", "x=wall", "smooth=2", f"out={tmp_path / 'w'}"])
    assert wall[0] == tmp_path / "w.png" and wall[0].exists()
    with pytest.raises(SystemExit, match="x: expected one of"):
        plot.main([f"root={out}", "x=seconds"])


def test_summarize_tables_the_runs(tiny_run):
    import summarize

    out, result = tiny_run
    text = summarize.main([f"root={out}", "every=2", "metrics=train/reward_per_step,design/node_count"])
    lines = text.splitlines()
    assert lines[2] == "### Ant Navigation: EquiEvo (1 seed: [0])"
    assert lines[4] == "| iteration | frames | train/reward_per_step | design/node_count |"
    assert [line.split(" | ")[0] for line in lines[6:9]] == ["| 1", "| 2", "| 4"]
    logged = plot_series(out, "train/reward_per_step")
    assert lines[8].startswith(f"| 4 | 256 | {logged[4]:.1f} |")  # one seed: the mean, no spread
    assert f"return per seed [{round(result['eval']['return_mean'], 1)}]" in text
    with pytest.raises(SystemExit, match="every"):
        summarize.main([f"root={out}", "every=0"])


def plot_series(out, metric):
    from equievo.analysis import read_series

    return read_series(out / "ant_navigation_equievo_seed0" / "scalars" / f"{metric}.csv")


@pytest.mark.parametrize("method", ["plain", "equievo"])
def test_train_humanoid_navigation(method, tmp_path):
    """Humanoid Navigation trains through the same script: attributes only, contact term logged."""
    result = train.main(TINY + ["task=humanoid_navigation", f"method={method}", f"logging.output_dir={tmp_path}"])
    run = tmp_path / f"humanoid_navigation_{method}_seed0"
    assert (run / "checkpoints" / "last.pt").exists() and (run / "eval.json").exists()
    assert (run / "scalars" / "train" / "reward_contact.csv").exists()
    assert result["eval"]["episodes"] == 1


def test_summarize_reads_sumo_match_series(tmp_path):
    import json

    import summarize

    for seed, (win, lose, draw) in enumerate([(0.5, 0.25, 0.25), (0.0, 1.0, 0.0)]):
        run = tmp_path / f"sumo_seed{seed}"
        (run / "scalars" / "train").mkdir(parents=True)
        (run / "scalars" / "time").mkdir(parents=True)
        (run / "config.json").write_text(
            json.dumps(
                {
                    "seed": seed,
                    "task": {"name": "ants_sumo"},
                    "method": {"name": "equievo", "frame": "learned"},
                    "selfplay": {"opponent_method": "plain"},
                }
            )
        )
        (run / "scalars" / "train" / "side0_return.csv").write_text("1,10.0\n2,20.0\n")
        (run / "scalars" / "time" / "frames.csv").write_text("1,64\n2,128\n")
        (run / "eval.json").write_text(
            json.dumps(
                {"episodes": 4, "win_rate": win, "lose_rate": lose, "draw_rate": draw, "methods": ["equievo", "plain"]}
            )
        )
    text = summarize.main([f"root={tmp_path}", "every=1", "metrics=train/side0_return"])
    assert "### Ants Sumo: EquiEvo vs Plain (2 seeds: [0, 1])" in text
    assert "final match series (2 seeds, 4 matches each, side 0 equievo vs side 1 plain)" in text
    assert "win rate per seed [0.5, 0.0], mean 0.25 ± 0.35" in text and "lose rate per seed [0.25, 1.0]" in text
