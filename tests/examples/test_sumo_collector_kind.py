"""Ants Sumo collects locally: its opponents and dense weight are set on the local env."""

import pytest

from equievo.configs import ConfigError, make_config

import train_sumo  # noqa: E402  (examples/, see conftest.py)


def test_sumo_refuses_the_ray_collector():
    sumo = ["preset=tiny", "task=ants_sumo"]
    assert train_sumo.check_task(make_config(sumo)).collector.kind == "local"
    with pytest.raises(ConfigError, match="^collector.kind: Ants Sumo collects locally"):
        train_sumo.check_task(make_config(sumo + ["collector.kind=ray"]))
