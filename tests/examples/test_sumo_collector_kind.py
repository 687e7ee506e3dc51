"""Ants Sumo collects locally: its opponents and dense weight are set on the local env."""

import pytest
import train_sumo  # noqa: E402  (examples/, see conftest.py)

from equievo.configs import ConfigError, make_config


def test_sumo_refuses_the_ray_collector():
    sumo = ["preset=tiny", "task=ants_sumo"]
    assert train_sumo.check_task(make_config(sumo)).collector.kind == "local"
    with pytest.raises(ConfigError, match="^collector.kind: Ants Sumo collects locally"):
        train_sumo.check_task(make_config(sumo + ["collector.kind=ray"]))


@pytest.mark.parametrize("override", ["logging.eval_every=2", "logging.log_video=true"])
def test_sumo_refuses_train_py_only_evaluation_fields(override):
    sumo = ["task=ants_sumo", "preset=tiny"]
    field = override.split("=")[0]
    with pytest.raises(ConfigError, match=f"^{field}: Ants Sumo"):
        train_sumo.check_task(make_config(sumo + [override]))
