"""One grouping of runs (task and every differing config value, not the seed), one aggregate."""

import logging
import math

import numpy as np
import pytest
from runstore import fake_run

from equievo.analysis import group_runs, load_runs, mean_std
from equievo.analysis.aggregate import format_mean_std
from equievo.configs.experiments import Summary


def groups_of(*roots):
    return {g.title: g for g in group_runs(load_runs(roots))}


def test_two_presets_are_two_groups(tmp_path):
    for seed in (0, 1):
        fake_run(tmp_path, f"quick{seed}", seed=seed, preset="quick", collector__iterations=15)
        fake_run(tmp_path, f"tiny{seed}", seed=seed, preset="tiny", collector__iterations=2)
    groups = groups_of(tmp_path)
    # the preset is named, not the fields that only follow it (collector.iterations)
    assert sorted(groups) == ["Ant Navigation: Plain (preset quick)", "Ant Navigation: Plain (preset tiny)"]
    assert [g.seeds for g in groups.values()] == [[0, 1], [0, 1]]


def test_a_differing_override_splits_and_names_the_group(tmp_path):
    fake_run(tmp_path, "a", method="evo", method__frame="none", ppo__lr_policy=1e-4)
    fake_run(tmp_path, "b", method="evo", method__frame="goal", ppo__lr_policy=1e-4)
    fake_run(tmp_path, "c", method="evo", method__frame="none", ppo__lr_policy=3e-4)
    fake_run(
        tmp_path,
        "d",
        method="evo",
        method__frame="none",
        ppo__lr_policy=3e-4,
        seed=1,
        collector__num_threads=4,
        logging__checkpoint_every=1,
    )  # where and how fast: same group
    titles = {t: g.seeds for t, g in groups_of(tmp_path).items()}
    assert titles == {
        "Ant Navigation: Evo (ppo.lr_policy=0.0001)": [0],
        "Ant Navigation: Evo (ppo.lr_policy=0.0003)": [0, 1],
        "Ant Navigation: Evo+DN (ppo.lr_policy=0.0001)": [0],
    }


def test_the_same_seed_twice_is_one_seed_and_flagged(tmp_path, caplog):
    fake_run(tmp_path / "store1", "run", seed=0, values=(1.0, 2.0, 3.0))
    fake_run(tmp_path / "store2", "run", seed=0, values=(5.0, 5.0, 5.0))
    fake_run(tmp_path / "store2", "run1", seed=1)
    with caplog.at_level(logging.WARNING):
        (group,) = group_runs(load_runs([tmp_path / "store1", tmp_path / "store2"]))
    assert group.seeds == [0, 1]
    assert [r.path for r in group.duplicates[0]] == [tmp_path / "store2" / "run"]
    assert group.runs[0].path == tmp_path / "store1" / "run"
    assert "seed 0 appears 2 times" in caplog.text


def test_humanoid_forward_label_only_off_the_task_default(tmp_path):
    fake_run(tmp_path, "default", task="humanoid_navigation", method="equievo", task__forward_reward_weight=1.25)
    fake_run(tmp_path, "five", task="humanoid_navigation", method="equievo", task__forward_reward_weight=5.0)
    fake_run(tmp_path, "ant", task="ant_navigation", method="equievo", task__forward_reward_weight=0.0)
    assert sorted(groups_of(tmp_path)) == [
        "Ant Navigation: EquiEvo",
        "Humanoid Navigation: EquiEvo",
        "Humanoid Navigation: EquiEvo, forward reward ×5",
    ]
    alone = tmp_path / "alone"
    fake_run(alone, "h", task="humanoid_navigation", method="plain", task__forward_reward_weight=1.25)
    assert list(groups_of(alone)) == ["Humanoid Navigation: Plain"]


def test_sumo_groups_include_the_opponent(tmp_path):
    for opponent in ("plain", "equi", ""):
        fake_run(tmp_path, f"vs_{opponent}", task="ants_sumo", method="equievo", selfplay__opponent_method=opponent)
    assert sorted(groups_of(tmp_path)) == [
        "Ants Sumo: EquiEvo vs Equi",
        "Ants Sumo: EquiEvo vs Plain",
        "Ants Sumo: EquiEvo vs itself",
    ]


def test_keys_missing_in_older_runs_are_not_compared(tmp_path):
    fake_run(tmp_path, "old", seed=0)
    fake_run(tmp_path, "new", seed=1, network__parity="physical")
    (group,) = group_runs(load_runs(tmp_path))
    assert group.seeds == [0, 1]


def test_the_aggregate_is_the_sample_std_everywhere():
    values = [180.0, 20.0, 340.0]
    mean, std = mean_std(np.array(values))
    summary = Summary.of(values)
    assert mean == pytest.approx(summary.mean) and std == pytest.approx(summary.std)
    assert std == pytest.approx(160.0)  # ddof=1; the population std would be 130.6
    assert format_mean_std(values, 1) == "180.0 ± 160.0"
    assert format_mean_std([3.0], 1) == "3.0"  # one seed: no spread
    rows = np.array([[1.0, 2.0], [3.0, 6.0]])
    assert mean_std(rows)[1] == pytest.approx([math.sqrt(2), math.sqrt(8)])
    assert np.isnan(mean_std(rows[:1])[1]).all()
