"""The ``device`` field: the networks and the update on it, the env (physics) on the CPU.

No GPU here: ``meta`` stands in for a non-CPU device where only placement is checked
(``benchmarks/device_check.py`` runs real iterations on a CUDA machine).
"""

from __future__ import annotations

import pytest
import torch
import utils_train  # noqa: E402  (examples/, see conftest.py)

from equievo import collectors, policy_loading
from equievo.collectors import resolve_device
from equievo.configs import ConfigError, config_from_dict, make_config
from equievo.policy_loading import make_networks

BASE = ["preset=tiny", "collector.num_threads=1"]


def test_cpu_and_auto_resolve():
    assert resolve_device("cpu") == torch.device("cpu")
    expected = "cuda" if torch.cuda.is_available() else "cpu"
    assert resolve_device("auto").type == expected
    assert make_config(BASE).device == "cpu"


@pytest.mark.skipif(torch.cuda.is_available(), reason="checks the error of a machine without CUDA")
@pytest.mark.parametrize("name", ["cuda", "cuda:0"])
def test_cuda_without_cuda_names_the_field(name):
    with pytest.raises(ConfigError, match=r"^device: .*cuda.* 0 CUDA devices"):
        resolve_device(name)
    cfg = make_config(BASE + [f"device={name}"])
    with pytest.raises(ConfigError, match="^device:"):
        make_networks(cfg, utils_train.make_env(cfg, 2, 0))


@pytest.mark.parametrize("name", ["gpu", "meta", "cuda:x"])
def test_unknown_device_names_the_field(name):
    with pytest.raises(ConfigError, match="^device: expected 'cpu', 'auto', 'cuda'"):
        resolve_device(name)


def test_device_reaches_the_networks_and_the_collector(monkeypatch):
    """The networks' parameters and the collector's policy / storing device follow
    ``device``; the env device stays the CPU (negative control: the default is the CPU)."""
    seen = {}
    monkeypatch.setattr(collectors, "Collector", lambda *args, **kwargs: seen.update(kwargs))
    cfg = make_config(BASE)
    env = utils_train.make_env(cfg, 2, 0)
    actor, critic = make_networks(cfg, env)
    utils_train.make_collector(cfg, env, actor, 1)
    assert {p.device.type for p in [*actor.parameters(), *critic.parameters()]} == {"cpu"}
    assert seen["policy_device"] == seen["storing_device"] == torch.device("cpu")

    monkeypatch.setattr(utils_train, "resolve_device", lambda name: torch.device("meta"))  # the collector's
    monkeypatch.setattr(policy_loading, "resolve_device", lambda name: torch.device("meta"))  # the networks'
    actor, critic = make_networks(cfg, env)
    utils_train.make_collector(cfg, env, actor, 1)
    assert {p.device.type for p in [*actor.parameters(), *critic.parameters()]} == {"meta"}
    assert {b.device.type for b in actor.buffers()} == {"meta"}
    assert seen["policy_device"] == seen["storing_device"] == torch.device("meta")
    assert seen["env_device"] == torch.device("cpu")


def test_gae_constants_follow_the_critic():
    cfg = make_config(BASE)
    env = utils_train.make_env(cfg, 2, 0)
    actor, critic = make_networks(cfg, env)
    _, advantage, _ = utils_train.make_objective(cfg, actor, critic.to("meta"))
    assert advantage.gamma.device.type == "meta" and advantage.lmbda.device.type == "meta"


def test_old_checkpoint_config_with_collector_device_reads():
    """Configs saved before the top-level ``device`` had ``collector.device``: dropped."""
    saved = make_config(BASE).to_dict()
    saved["collector"]["device"] = "cpu"
    del saved["device"]
    cfg = config_from_dict(saved)
    assert cfg.device == "cpu" and not hasattr(cfg.collector, "device")


def test_device_check_script_runs_on_the_cpu():
    """benchmarks/device_check.py's own checks, on the CPU (on a GPU the lead runs it with cuda)."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[2] / "benchmarks" / "device_check.py"
    spec = importlib.util.spec_from_file_location("device_check", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    seen = module.main(["--device", "cpu", "--method", "plain"])
    assert seen["batches"] == 2 and seen["losses"] > 0
    if not torch.cuda.is_available():
        with pytest.raises(SystemExit) as exit_info:
            module.main(["--device", "cuda"])
        assert exit_info.value.code == 2
