"""The experiment suite (``examples/experiments.py``, ``equievo/configs/experiments.py``):
definitions, ``resume=auto`` and ``chunk=``, the Hydra sweep (basic and submitit_local
launchers), status, tables and verdicts on synthetic runs, and the morphology pictures.

The sweeps run the real training script (``--multirun``, in a subprocess, as
``experiments.py run`` does) on the tiny preset with 5-step episodes.
"""

from __future__ import annotations

import importlib.util
import json
import shutil
from pathlib import Path

import experiments
import matplotlib.pyplot as plt
import pytest
import torch
import train

from equievo.configs import ConfigError, make_config, run_state
from equievo.configs.build import auto_resume, check_same_run
from equievo.configs.experiments import EXPERIMENTS, VARIANTS, Experiment, Summary, get_experiment, verdict
from equievo.utils.checkpoint import load_checkpoint, save_checkpoint

TINY = ["collector.num_threads=1", "collector.iterations=3", "task.max_control_steps=5"]
FIG4 = EXPERIMENTS["fig4_ant_navigation"]


# ---- definitions -------------------------------------------------------------------------


@pytest.mark.parametrize("name", list(EXPERIMENTS))
def test_every_variant_builds_the_config_its_overrides_say(name, tmp_path):
    exp = EXPERIMENTS[name]
    for variant in exp.variants:
        explicit = make_config([*exp.overrides(variant, 1, "tiny", tmp_path)], exp.script)
        swept = make_config(
            [
                f"variant={variant}",
                f"task={exp.task}",
                "preset=tiny",
                "seed=1",
                f"logging.output_dir={tmp_path / 'tiny'}",
            ],
            exp.script,
        )
        assert swept.to_dict() == explicit.to_dict()
        assert swept.run_name == exp.run_name(variant, 1) == f"{exp.task}_{variant}_seed1"
        assert exp.run_dir(variant, 1, "tiny", tmp_path) == tmp_path / "tiny" / swept.run_name


def test_fig4_runs_are_train_py_default_runs():
    for method in FIG4.variants:  # the lead's `train.py method=M seed=S` runs are fig4's
        assert make_config([f"method={method}", "seed=2"]).run_name == FIG4.run_name(method, 2)
    assert VARIANTS["evo_dn"] == ("method=evo", "method.frame=goal")


def test_unknown_experiment_names_the_valid_ones():
    with pytest.raises(ConfigError, match="unknown 'fig99'.*fig4_ant_navigation.*fig10_morphology"):
        get_experiment("fig99")


def test_a_bad_definition_is_refused():
    with pytest.raises(ConfigError, match=r"x\.ordering: \['evo'\] are not variants"):
        Experiment("x", "Fig. 0", "train", "ant_navigation", ("plain",), "", ("plain", "evo"), "eval_return")
    with pytest.raises(ConfigError, match=r"x\.variants: unknown \['nope'\]"):
        Experiment("x", "Fig. 0", "train", "ant_navigation", ("nope",), "", (), "eval_return")


# ---- the verdict rule, on synthetic numbers -------------------------------------------------


def _summaries(**values):
    return {name: Summary.of(v) for name, v in values.items()}


def test_verdict_reproduced_contradicted_and_inside_the_noise():
    clear = _summaries(a=[10.0, 11.0, 12.0], b=[5.0, 6.0, 7.0], c=[0.0, 1.0, 2.0])  # stderr 0.577
    assert verdict(clear, ("a", "b", "c"), 3)[0] == "reproduced"
    assert verdict(clear, ("c", "b", "a"), 3)[0] == "contradicted"  # the same numbers against the reverse claim
    assert verdict(clear, ("a", "c", "b"), 3)[0] == "contradicted"  # one pair reversed beyond the noise
    noisy = _summaries(a=[10.0, 11.0, 12.0], b=[9.8, 10.8, 11.8])
    outcome, reason = verdict(noisy, ("a", "b"), 3)
    assert outcome == "not at this budget" and "inside the noise" in reason
    assert verdict(noisy, ("b", "a"), 3)[0] == "not at this budget"  # reversed, but within the noise


def test_verdict_threshold_is_the_larger_standard_error():
    a, b = Summary(mean=1.0, std=0.0, n=4), Summary(mean=0.0, std=2.0, n=4)  # stderrs 0 and 1.0
    assert verdict({"a": a, "b": b}, ("a", "b"), 4)[0] == "not at this budget"  # d = 1.0, not > 1.0
    b = Summary(mean=-0.01, std=2.0, n=4)
    assert verdict({"a": a, "b": b}, ("a", "b"), 4)[0] == "reproduced"
    assert verdict({"a": a, "b": Summary(mean=2.01, std=2.0, n=4)}, ("a", "b"), 4)[0] == "contradicted"


def test_verdict_with_runs_missing_is_not_at_this_budget():
    clear = _summaries(a=[10.0, 11.0, 12.0], b=[0.0, 1.0])  # b has 2 of 3 seeds
    outcome, reason = verdict(clear, ("a", "b"), 3)
    assert outcome == "not at this budget" and "b (2/3)" in reason
    assert verdict(_summaries(a=[1.0, 2.0, 3.0]), ("a", "b"), 3)[1].startswith("runs missing: b (0/3)")
    assert verdict(_summaries(a=[2.0], b=[1.0]), ("a", "b"), 1) == (
        "not at this budget",
        "fewer than 2 seeds per variant: no error bar",
    )


# ---- status and table on synthetic run directories ------------------------------------------


def _fake_run(directory: Path, result: dict | None = None, iteration: int = 0) -> None:
    directory.mkdir(parents=True)
    if iteration:
        save_checkpoint(directory / "checkpoints" / "last.pt", {"iteration": iteration, "frames": 64 * iteration})
    if result is not None:
        (directory / "eval.json").write_text(json.dumps({"iteration": 2, "frames": 128, **result}))


def test_status_reports_done_partial_and_missing(tmp_path):
    _fake_run(FIG4.run_dir("plain", 0, "tiny", tmp_path), {"return_mean": 1.0, "goals_mean": 0.0})
    _fake_run(FIG4.run_dir("plain", 1, "tiny", tmp_path), iteration=1)
    args = {**experiments.DEFAULTS, "root": str(tmp_path), "preset": "tiny", "seeds": "0,1,2", "variants": "plain"}
    rows = {r["seed"]: r for r in experiments.status(FIG4, args)}
    assert [rows[s]["state"] for s in (0, 1, 2)] == ["done", "partial", "missing"]
    assert (rows[0]["frames"], rows[1]["iteration"], rows[1]["frames"], rows[2]["frames"]) == (128, 1, 64, 0)
    assert rows[2]["budget_frames"] == 128  # tiny: 2 iterations of 64 frames
    text = experiments.status_lines(FIG4, list(rows.values()))
    assert "1/3 runs done" in text and "| ant_navigation_plain_seed1 | partial | 1/2 | 64/128 |" in text


def test_table_gives_mean_std_frames_claim_and_verdict(tmp_path):
    means = {"equievo": 400.0, "evo": 300.0, "equi": 200.0, "plain": 100.0}
    for variant, mean in means.items():
        for seed in (0, 1, 2):
            _fake_run(FIG4.run_dir(variant, seed, "tiny", tmp_path), {"return_mean": mean + seed, "goals_mean": 0.5})
    out = tmp_path / "reports"
    args = {**experiments.DEFAULTS, "root": str(tmp_path), "preset": "tiny", "out": str(out)}
    text, result = experiments.write_table(FIG4, args)
    assert result["verdict"] == "reproduced" and result["claim"] == FIG4.claim
    row = {r["variant"]: r for r in result["rows"]}["evo"]
    assert row["return"]["mean"] == pytest.approx(301.0) and row["return"]["std"] == pytest.approx(1.0)
    assert row["seeds_done"] == [0, 1, 2] and row["frames"] == [128]
    assert "| evo | evo | 3/3 | 128 | 301 ± 1 | 0.5 ± 0 |" in text and "Verdict: **reproduced**" in text
    assert "± : mean ± sample standard deviation over seeds (ddof=1)." in text
    assert json.loads((out / "fig4_ant_navigation.json").read_text())["verdict"] == "reproduced"
    (FIG4.run_dir("plain", 2, "tiny", tmp_path) / "eval.json").unlink()
    assert experiments.table(FIG4, args)["verdict"] == "not at this budget"


@pytest.mark.parametrize(("side_samples", "sides"), [("full", 2), ("half", 1)])
def test_sumo_status_budget_counts_the_frames_train_sumo_counts(tmp_path, side_samples, sides):
    # train_sumo's frames are the arena's transitions: with side_samples=full each side's learner
    # collects frames_per_batch of its own, so a finished run holds twice the per-side budget
    exp = EXPERIMENTS["fig5_ants_sumo"]
    args = {**experiments.DEFAULTS, "root": str(tmp_path), "preset": "tiny"}
    overrides = [f"selfplay.side_samples={side_samples}"]
    row = experiments.run_status(exp, "plain", 0, args, overrides)
    collector = make_config([*exp.overrides("plain", 0, "tiny", tmp_path), *overrides], exp.script).collector
    assert row["budget_frames"] == sides * collector.iterations * collector.frames_per_batch > 0


def test_sumo_table_reads_the_tournament_win_rates(tmp_path):
    exp = EXPERIMENTS["fig5_ants_sumo"]
    names = list(exp.variants)  # plain, equi, evo, equievo; a strength per player
    strength = {"plain": 0, "equi": 2, "evo": 1, "equievo": 3}
    for seed in (0, 1, 2):
        for variant in names:
            _fake_run(exp.run_dir(variant, seed, "tiny", tmp_path), {"win_rate": 0.5})
        win = [[float(strength[a] > strength[b]) for b in names] for a in names]
        lose = [[float(strength[a] < strength[b]) for b in names] for a in names]
        out = experiments.tournament_dir(exp, {**experiments.DEFAULTS, "root": str(tmp_path), "preset": "tiny"}, seed)
        out.mkdir(parents=True)
        (out / "tournament.json").write_text(json.dumps({"players": names, "win_rate": win, "lose_rate": lose}))
        (out / "variants.json").write_text(json.dumps(names))
    args = {**experiments.DEFAULTS, "root": str(tmp_path), "preset": "tiny"}
    result = experiments.table(exp, args)
    rates = {r["variant"]: r["win_rate"]["mean"] for r in result["rows"]}
    assert rates == {"plain": 0.0, "equi": pytest.approx(2 / 3), "evo": pytest.approx(1 / 3), "equievo": 1.0}
    assert result["verdict"] == "reproduced"  # equievo > equi > evo, the same in every seed


# ---- resume=auto ------------------------------------------------------------------------------


def test_auto_resume_refuses_a_checkpoint_of_another_run():
    a, b = make_config(["method=plain", "preset=tiny"]), make_config(["method=evo", "preset=tiny"])
    with pytest.raises(ConfigError, match="method.evolve: .* holds another run, expected True"):
        check_same_run(a, b, "x/last.pt")
    check_same_run(a, make_config(["method=plain", "preset=tiny", "chunk=3", "logging.exp_name=y"]), "x")


# ---- the real sweep: chunked == straight, skipping, fig10 pictures ----------------------------


@pytest.fixture(scope="module")
def sweeps(tmp_path_factory):
    """One EquiEvo run of 3 iterations, each through the real sweep (``train.py --multirun``
    in a subprocess): straight (chunk=0, beside a finished ``plain`` run that its job must
    skip) and in chunks of 2 (two invocations)."""
    straight, chunked = tmp_path_factory.mktemp("straight"), tmp_path_factory.mktemp("chunked")
    finished = FIG4.run_dir("plain", 0, "tiny", straight)
    _fake_run(finished, {"return_mean": -1.0, "goals_mean": 0.0})
    grid = ["fig4_ant_navigation", "variants=plain,equievo", "seeds=0", "preset=tiny", *TINY]
    experiments.main(["run", *grid, f"root={straight}"])
    chunk = ["run", *grid, f"root={chunked}", "chunk=2", "variants=equievo"]
    first = experiments.main(chunk)
    run_dir = FIG4.run_dir("equievo", 0, "tiny", chunked)
    after_first = (run_state(run_dir), load_checkpoint(run_dir / "checkpoints" / "last.pt")["iteration"])
    experiments.main(chunk)
    return {
        "straight": straight,
        "chunked": chunked,
        "chunk": chunk,
        "after_first": after_first,
        "first_status": first,
        "finished": finished,
    }


def test_chunked_run_equals_the_straight_run(sweeps):
    assert sweeps["after_first"] == ("partial", 2)  # stopped after 2 iterations, no evaluation yet
    assert "| ant_navigation_equievo_seed0 | partial | 2/3 | 128/192 |" in sweeps["first_status"]
    a = FIG4.run_dir("equievo", 0, "tiny", sweeps["straight"])
    b = FIG4.run_dir("equievo", 0, "tiny", sweeps["chunked"])
    ca, cb = load_checkpoint(a / "checkpoints" / "last.pt"), load_checkpoint(b / "checkpoints" / "last.pt")
    assert ca["iteration"] == cb["iteration"] == 3 and ca["frames"] == cb["frames"]
    for name in ("actor", "critic"):
        for key, value in ca[name].items():
            torch.testing.assert_close(cb[name][key], value, rtol=0, atol=0, msg=f"{name}.{key}")
    assert json.loads((a / "eval.json").read_text()) == json.loads((b / "eval.json").read_text())
    assert (sweeps["chunked"] / "tiny" / "multirun.yaml").exists()  # it went through Hydra's sweep


def test_a_restarted_grid_skips_finished_runs(sweeps):
    # inside the sweep: the finished run's job skipped it (its fake result stands, no training)
    assert json.loads((sweeps["finished"] / "eval.json").read_text())["return_mean"] == -1.0
    assert not (sweeps["finished"] / "checkpoints").exists()
    run_dir = FIG4.run_dir("equievo", 0, "tiny", sweeps["chunked"])
    files = [run_dir / "eval.json", run_dir / "checkpoints" / "last.pt", run_dir / "scalars" / "time" / "frames.csv"]
    before = [p.stat().st_mtime_ns for p in files]
    assert "1/1 runs done" in experiments.main([*sweeps["chunk"], "rounds=3"])  # nothing left to launch
    out = train.main([*FIG4.overrides("equievo", 0, "tiny", sweeps["chunked"]), *TINY, "resume=auto"])
    assert out.get("skipped") and out["eval"]["iteration"] == 3
    assert [p.stat().st_mtime_ns for p in files] == before


def test_auto_resume_continues_a_run_started_by_hand(tmp_path, sweeps):
    # as the lead's runs: `train.py method=M logging.output_dir=<root>/<preset>`, no exp_name
    out = tmp_path / "tiny"
    first = train.main(["method=equievo", "preset=tiny", f"logging.output_dir={out}", *TINY, "chunk=1"])
    assert first["eval"] is None and run_state(first["run_dir"]) == "partial"
    cfg, checkpoint = auto_resume(make_config([*FIG4.overrides("equievo", 0, "tiny", tmp_path), *TINY, "resume=auto"]))
    assert checkpoint["iteration"] == 1 and cfg.resume.endswith("last.pt") and cfg.chunk == 0
    result = train.main(cfg=cfg, checkpoint=checkpoint)
    straight = FIG4.run_dir("equievo", 0, "tiny", sweeps["straight"])
    assert result["eval"] == json.loads((straight / "eval.json").read_text())


def test_fig10_pictures_of_the_evolved_bodies(sweeps, tmp_path):
    exp = EXPERIMENTS["fig10_morphology"]
    args = {
        **experiments.DEFAULTS,
        "root": str(sweeps["straight"]),
        "preset": "tiny",
        "seeds": "0",
        "variants": "equievo",
        "out": str(tmp_path),
    }
    path = experiments.plot_morphologies(exp, args, fractions=(0.5, 1.0))
    assert path == tmp_path / "fig10_morphology.png" and path.stat().st_size > 5000
    curve = experiments.plot_curves(FIG4, {**args, "variants": "equievo"})
    assert curve.exists()


def test_final_bodies_are_drawn_from_the_logs_alone(sweeps, tmp_path):
    # the committed logs carry no checkpoints: eval.json's body record is enough
    store = tmp_path / "store"
    source = FIG4.run_dir("equievo", 0, "tiny", sweeps["straight"])
    copy = store / source.name
    shutil.copytree(source, copy, ignore=shutil.ignore_patterns("checkpoints"))
    args = {**experiments.DEFAULTS, "store": str(store), "seeds": "0", "variants": "plain,evo,equievo", "out": ""}
    path = experiments.plot_final_bodies(FIG4, args)
    assert path == store / "reports" / "figures" / "fig4_ant_navigation_bodies.png" and path.stat().st_size > 5000
    # one row: evo evolves too but has no finished run, so no empty row is drawn for it (2.4 in at 150 dpi)
    assert plt.imread(path).shape[:2] == (360, 450)
    body = json.loads((copy / "eval.json").read_text())["bodies"][0]
    picture, nodes = experiments.final_body(copy)
    assert picture.shape == (240, 320, 3) and picture.std() > 0 and nodes == len(body["nodes"])
    assert experiments.final_body(tmp_path) is None  # no eval.json: nothing to draw
    sumo = EXPERIMENTS["fig5_ants_sumo"]
    match = store / sumo.run_name("evo", 0)  # train_sumo's eval.json: both agents' bodies per match
    match.mkdir()
    (match / "eval.json").write_text(json.dumps({"bodies": [[body, body]]}))
    shutil.copy(copy / "config.json", match / "config.json")
    assert experiments.plot_final_bodies(sumo, args) is None


# ---- the cluster path: Hydra's submitit launcher, locally -------------------------------------


@pytest.mark.skipif(
    importlib.util.find_spec("hydra_plugins.hydra_submitit_launcher") is None,
    reason="hydra-submitit-launcher is not installed (pip install -e '.[cluster]')",
)
def test_submitit_local_launcher_runs_a_two_run_grid(tmp_path):
    grid = [
        "fig4_ant_navigation",
        "variants=plain",
        "seeds=0,1",
        "preset=tiny",
        "collector.num_threads=1",
        "collector.iterations=1",
        "task.max_control_steps=5",
        f"root={tmp_path}",
        "launcher=submitit_local",
        "hydra.launcher.timeout_min=10",
    ]
    assert "2/2 runs done" in experiments.main(["run", *grid])
    for seed in (0, 1):
        result = json.loads((FIG4.run_dir("plain", seed, "tiny", tmp_path) / "eval.json").read_text())
        assert result["iteration"] == 1 and result["run"] == f"ant_navigation_plain_seed{seed}"
    assert list((tmp_path / "tiny" / ".submitit").iterdir())  # the jobs ran through submitit


# ---- report, store=, grouping shared with plot.py, --help -------------------------------------


def _store_run(store: Path, exp, variant: str, seed: int, preset: str, value: float) -> None:
    """A finished run with config.json, curves and eval.json, as train.py writes them."""
    from equievo.configs.experiments import VARIANTS

    cfg = make_config([f"task={exp.task}", f"preset={preset}", f"seed={seed}", *VARIANTS[variant]])
    run = store / exp.run_name(variant, seed)
    for name, rows in (
        ("train/episode_return", [value, value + 1]),
        ("time/frames", [64, 128]),
        ("time/collect_s", [1.0, 1.0]),
        ("time/update_s", [1.0, 1.0]),
    ):
        (run / "scalars" / name).parent.mkdir(parents=True, exist_ok=True)
        (run / "scalars" / f"{name}.csv").write_text("".join(f"{i + 1},{v}\n" for i, v in enumerate(rows)))
    (run / "config.json").write_text(json.dumps(cfg.to_dict()))
    (run / "eval.json").write_text(
        json.dumps({"iteration": 2, "frames": 128, "return_mean": value, "goals_mean": 0.0, "episodes": 1})
    )


def test_report_writes_tables_curves_and_the_claims_next_to_the_store(tmp_path):
    store = tmp_path / "store"
    for variant, value in {"equievo": 40.0, "evo": 30.0, "equi": 20.0, "plain": 10.0}.items():
        for seed in (0, 1):
            _store_run(store, FIG4, variant, seed, "tiny", value + seed)
    text = experiments.main(["report", "fig4_ant_navigation", f"store={store}", "seeds=0,1", "preset=tiny"])
    figure = store / "reports" / "figures" / "fig4_ant_navigation_train_episode_return"
    assert figure.with_suffix(".png").exists() and figure.with_suffix(".pdf").exists()
    claims = (store / "reports" / "claims.md").read_text()
    assert "EquiEvo 40.5 ± 0.707 (n=2)" in claims and "**reproduced**" in claims and str(store) in text
    table = (store / "reports" / "fig4_ant_navigation.md").read_text()
    assert "| equievo | EquiEvo | 2/2 | 128 | 40.5 ± 0.707 |" in table


def test_a_variant_whose_runs_are_two_configurations_is_refused(tmp_path):
    store = tmp_path / "store"
    _store_run(store, FIG4, "plain", 0, "tiny", 1.0)
    _store_run(store, FIG4, "plain", 1, "quick", 2.0)  # another preset under the same variant name
    with pytest.raises(SystemExit, match="2 different configurations"):
        experiments.main(["plot", "fig4_ant_navigation", f"store={store}", "seeds=0,1", "variants=plain"])


def test_help_lists_every_key(capsys):
    with pytest.raises(SystemExit) as exit_:
        experiments.main(["--help"])
    assert exit_.value.code == 0
    out = capsys.readouterr().out
    assert all(f"  {key}=" in out for key in experiments.ARGUMENTS) and "report" in out


def test_table_lists_every_run_with_its_evaluation_and_first_goal(tmp_path):
    for seed, goals in ((0, (0.0, 0.5)), (1, (0.0, 0.0))):
        run = FIG4.run_dir("plain", seed, "tiny", tmp_path)
        _fake_run(run, {"return_mean": 10.0 + seed, "goals_mean": 0.0, "length_mean": 50.0, "nodes": [9]})
        config = {"seed": seed, "preset": "tiny", "task": {"name": "ant_navigation"}, "method": {"name": "plain"}}
        (run / "config.json").write_text(json.dumps(config))
        for series, values in (
            ("train/goals_reached", goals),
            ("time/frames", (64, 128)),
            ("time/collect_s", (2.0, 3.0)),
            ("time/update_s", (0.0, 0.0)),
        ):
            (run / "scalars" / series).parent.mkdir(parents=True, exist_ok=True)
            (run / "scalars" / f"{series}.csv").write_text("".join(f"{i + 1},{v}\n" for i, v in enumerate(values)))
    args = {
        **experiments.DEFAULTS,
        "root": str(tmp_path),
        "preset": "tiny",
        "variants": "plain",
        "seeds": "0,1",
        "out": str(tmp_path / "reports"),
    }
    text, result = experiments.write_table(FIG4, args)
    assert [r["run"] for r in result["runs"]] == ["ant_navigation_plain_seed0", "ant_navigation_plain_seed1"]
    assert result["runs"][0]["first_goal"]["frames"] == 128 and result["runs"][1]["first_goal"] is None
    assert "| ant_navigation_plain_seed0 | 10 | 0 | 50 | 9 | 128 | 5 | - | 128, 5 |" in text
    assert "| ant_navigation_plain_seed1 | 11 | 0 | 50 | 9 | 128 | 5 | - | none |" in text
