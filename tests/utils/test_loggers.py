"""The run's loggers: the CSV log always, W&B and TensorBoard beside it, one W&B step per iteration."""

import json

import pytest
from torchrl.record.loggers.wandb import WandbLogger

from equievo.utils import loggers
from equievo.utils.loggers import log_metrics, make_logger

CONFIG = {"ppo": {"epochs": 3, "sizes": [4, 4]}, "seed": 1}
ITERATION = {"train/episode_return": 2.5, "train/episode_length": 10.0, "loss/loss_objective": -0.1, "time/fps": 100.0}


def _csv_rows(run, metric):
    return [line.split(",") for line in (run / "scalars" / f"{metric}.csv").read_text().split()]


@pytest.mark.slow
def test_wandb_beside_the_csv_one_step_per_iteration(tmp_path, monkeypatch):
    pytest.importorskip("wandb")
    monkeypatch.setenv("WANDB_MODE", "offline")
    monkeypatch.setenv("WANDB_SILENT", "true")
    sink = make_logger(["wandb"], "run", tmp_path, config=CONFIG, group="fig4", tags=["quick", "ant"], entity="lab")
    wandb_sink = sink.get(WandbLogger)
    run = wandb_sink.experiment
    calls = []
    original = run.log
    monkeypatch.setattr(run, "log", lambda payload, *a, **k: (calls.append(dict(payload)), original(payload, *a, **k)))
    for iteration in (1, 2, 3):
        log_metrics(sink, ITERATION, iteration)
    assert len(calls) == 3  # one history row per iteration, not one per scalar
    assert all(set(ITERATION) <= set(c) for c in calls)
    assert (run.group, list(run.tags), run.config["ppo"]["epochs"]) == ("fig4", ["quick", "ant"], 3)
    assert wandb_sink._wandb_kwargs["entity"] == "lab"
    sink.shutdown()
    out = tmp_path / "run"
    assert len(list((out / "wandb").glob("offline-run-*"))) == 1
    # the CSV log and config.json are written with W&B too: the project's tools read them
    assert _csv_rows(out, "train/episode_return") == [["1", "2.5"], ["2", "2.5"], ["3", "2.5"]]
    assert json.loads((out / "config.json").read_text()) == CONFIG


def test_tensorboard_beside_the_csv_or_a_clear_error(tmp_path):
    if not loggers._installed("tensorboard"):
        with pytest.raises(ImportError, match=r"logging.backend='tensorboard' needs the 'tensorboard' package"):
            make_logger(["csv", "tensorboard"], "run", tmp_path, config=CONFIG)
        assert not (tmp_path / "run").exists()  # refused before anything was written
        pytest.skip("tensorboard is not installed: the backend's error is tested, not its files")
    sink = make_logger(["csv", "tensorboard"], "run", tmp_path, config=CONFIG)
    for iteration in (1, 2):
        log_metrics(sink, ITERATION, iteration)
    sink.shutdown()
    assert list((tmp_path / "run" / "tensorboard").glob("events.out.tfevents.*"))
    assert _csv_rows(tmp_path / "run", "time/fps") == [["1", "100.0"], ["2", "100.0"]]


def test_a_missing_backend_package_is_named(tmp_path, monkeypatch):
    monkeypatch.setattr(loggers, "_installed", lambda package: package != "wandb")
    with pytest.raises(ImportError, match=r"needs the 'wandb' package, which is not installed \(pip install wandb\)"):
        make_logger("wandb", "run", tmp_path)


def test_csv_alone_and_unknown_backends(tmp_path):
    sink = make_logger("csv", "run", tmp_path, config=CONFIG)
    assert [type(s).__name__ for s in sink.loggers] == ["CSVLogger"]
    log_metrics(sink, ITERATION, 4)
    assert _csv_rows(tmp_path / "run", "loss/loss_objective") == [["4", "-0.1"]]
    with pytest.raises(ValueError, match=r"got \['mlflow'\]"):
        make_logger(["csv", "mlflow"], "x", tmp_path)
