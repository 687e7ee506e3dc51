"""logging.eval_every: deterministic evaluations during training, logged, without touching the training RNG."""

from __future__ import annotations

import torch
import train  # noqa: E402  (examples/, see conftest.py)

from equievo.utils.checkpoint import load_checkpoint

TINY = ["preset=tiny", "collector.num_threads=1", "collector.iterations=3"]
RUN = "ant_navigation_equievo_seed0"


def test_eval_every_logs_eval_and_leaves_the_weights_bitwise_unchanged(tmp_path):
    train.main(TINY + [f"logging.output_dir={tmp_path / 'plain'}"])
    train.main(TINY + [f"logging.output_dir={tmp_path / 'evals'}", "logging.eval_every=1", "logging.log_video=true"])
    rows = (tmp_path / "evals" / RUN / "scalars" / "eval" / "return_mean.csv").read_text().strip().splitlines()
    assert [int(float(r.split(",")[0])) for r in rows] == [1, 2, 3]  # 1, 2 during training, 3 the final one
    plain = (tmp_path / "plain" / RUN / "scalars" / "eval" / "return_mean.csv").read_text().strip().splitlines()
    assert [int(float(r.split(",")[0])) for r in plain] == [3]
    assert rows[-1] == plain[-1]  # the same final evaluation
    a = load_checkpoint(tmp_path / "plain" / RUN / "checkpoints" / "last.pt")
    b = load_checkpoint(tmp_path / "evals" / RUN / "checkpoints" / "last.pt")
    for name in ("actor", "critic"):
        for key, value in a[name].items():
            assert torch.equal(b[name][key], value), (name, key)
    videos = list((tmp_path / "evals" / RUN / "videos").rglob("*.pt"))  # the CSV logger: videos/eval/video_3.pt
    assert len(videos) == 1, videos
    video = torch.load(videos[0])
    assert video.dtype == torch.uint8 and video.shape[0] == 1 and video.shape[2] == 3  # [1, T, 3, H, W]
    assert not list((tmp_path / "plain" / RUN / "videos").rglob("*.pt"))


def test_the_evaluation_restores_the_rng_states_it_draws_from(monkeypatch):
    import random

    import numpy as np
    import utils_train  # noqa: E402

    from equievo.configs import make_config

    def drawing(env, actor):  # an evaluation that draws from every global generator
        torch.rand(3), random.random(), np.random.rand()
        return {"return_mean": 1.0, "returns": [1.0]}

    monkeypatch.setattr(utils_train, "evaluate_policy", drawing)
    cfg = make_config(["preset=tiny", "collector.num_threads=1"])
    torch.manual_seed(5)
    before = (torch.get_rng_state(), random.getstate(), np.random.get_state()[1].copy())
    assert utils_train.evaluate_during_training(cfg, None, 1) == {"eval/return_mean": 1.0}
    assert torch.equal(torch.get_rng_state(), before[0]) and random.getstate() == before[1]
    assert np.array_equal(np.random.get_state()[1], before[2])
