"""Curves on a shared axis (frames or wall-clock), smoothing, and the figure files."""

import numpy as np
import pytest
from runstore import fake_run

from equievo.analysis import common_axis, group_runs, load_runs, run_series, smooth
from equievo.analysis.curves import group_curve
from equievo.analysis.figures import output_paths, plot_groups


def test_seeds_are_interpolated_onto_one_grid_not_the_first_runs_axis():
    a = (np.array([0.0, 2.0, 4.0]), np.array([0.0, 2.0, 4.0]))
    b = (np.array([1.0, 3.0, 5.0]), np.array([10.0, 30.0, 50.0]))
    grid, values = common_axis([a, b])
    assert grid.tolist() == [1.0, 2.0, 3.0, 4.0]  # the union inside the range both cover
    assert values.tolist() == [[1.0, 2.0, 3.0, 4.0], [10.0, 20.0, 30.0, 40.0]]
    with pytest.raises(ValueError, match="do not overlap"):
        common_axis([(np.array([0.0, 1.0]), np.zeros(2)), (np.array([2.0, 3.0]), np.zeros(2))])
    with pytest.raises(ValueError, match="not increasing"):
        common_axis([(np.array([1.0, 1.0]), np.zeros(2))])


def test_smoothing_is_a_trailing_mean_and_off_by_default():
    y = np.array([0.0, 3.0, 6.0, 9.0])
    assert smooth(y, 0).tolist() == y.tolist() and smooth(y, 1).tolist() == y.tolist()
    assert smooth(y, 2).tolist() == [0.0, 1.5, 4.5, 7.5]
    with pytest.raises(ValueError, match="window"):
        smooth(y, -1)


def test_wall_clock_axis_sums_collect_and_update(tmp_path):
    run = fake_run(tmp_path, "r", seconds=(2.0, 3.0, 5.0))
    (record,) = load_runs(tmp_path)
    x, y = run_series(record, "train/episode_return", "wall")
    assert x.tolist() == [2.0, 5.0, 10.0] and y.tolist() == [1.0, 2.0, 3.0]
    assert run_series(record, "train/episode_return", "frames")[0].tolist() == [10.0, 20.0, 30.0]
    assert run_series(record, "train/nothing") is None
    (run / "scalars" / "time" / "update_s.csv").unlink()
    with pytest.raises(ValueError, match="update_s"):
        run_series(record, "train/episode_return", "wall")


def test_cpu_axis_sums_the_process_cpu_seconds(tmp_path):
    run = fake_run(tmp_path, "r")
    (record,) = load_runs(tmp_path)
    with pytest.raises(ValueError, match="axis 'cpu' needs .*cpu_s"):
        run_series(record, "train/episode_return", "cpu")
    (run / "scalars" / "time" / "cpu_s.csv").write_text("1,4.0\n2,1.5\n3,0.5\n")
    x, y = run_series(record, "train/episode_return", "cpu")
    assert x.tolist() == [4.0, 5.5, 6.0] and y.tolist() == [1.0, 2.0, 3.0]


def test_group_curve_uses_seeds_of_different_lengths_on_the_common_range(tmp_path):
    fake_run(tmp_path, "s0", seed=0, values=(1.0, 2.0, 3.0), frames=(10, 20, 30))
    fake_run(tmp_path, "s1", seed=1, values=(3.0, 4.0), frames=(10, 20), seconds=(1.0, 1.0))
    (group,) = group_runs(load_runs(tmp_path))
    grid, mean, std, n = group_curve(group.runs, "train/episode_return")
    assert grid.tolist() == [10.0, 20.0] and mean.tolist() == [2.0, 3.0] and n == 2
    assert std == pytest.approx([np.sqrt(2), np.sqrt(2)])


def test_figure_has_one_panel_per_task_in_png_and_pdf(tmp_path, monkeypatch):
    import matplotlib.figure

    for seed in (0, 1):
        fake_run(tmp_path / "runs", f"ant{seed}", seed=seed, method="equievo")
        fake_run(tmp_path / "runs", f"hum{seed}", seed=seed, task="humanoid_navigation", method="evo")
    saved = []
    original = matplotlib.figure.Figure.savefig

    def spy(self, *args, **kwargs):
        saved.append(self)
        return original(self, *args, **kwargs)

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", spy)
    paths = plot_groups(group_runs(load_runs(tmp_path / "runs")), "train/episode_return", tmp_path / "f.png", window=2)
    assert paths == [tmp_path / "f.png", tmp_path / "f.pdf"]
    assert paths[1].read_bytes()[:4] == b"%PDF" and paths[0].stat().st_size > 5000
    axes = saved[0].axes
    assert [ax.get_title() for ax in axes] == ["Ant Navigation", "Humanoid Navigation"]
    assert axes[0].get_ylabel() == "training episode return" and axes[0].get_xlabel() == "frames collected"
    legend = [t.get_text() for t in axes[0].get_legend().get_texts()]
    assert legend == ["EquiEvo (n=2)", "shaded: ± 1 sample std over seeds"]
    assert "trailing mean of 2 iterations" in saved[0]._suptitle.get_text()
    assert output_paths(tmp_path / "x") == [tmp_path / "x.png", tmp_path / "x.pdf"]
