"""The first iteration a metric passes a level, and a run's line of a results table."""

from __future__ import annotations

import math

from runstore import fake_run

from equievo.analysis import Run, first_above, run_record

GOALS = "train/goals_reached"


def test_first_goal_is_the_first_iteration_above_zero_with_its_frames_and_seconds(tmp_path):
    run = Run.read(
        fake_run(
            tmp_path,
            "r",
            metric=GOALS,
            values=(0.0, 0.0, 0.25, 0.0, 1.0),
            frames=(10, 20, 30, 40, 50),
            seconds=(1.0, 2.0, 3.0, 4.0, 5.0),
        )
    )
    goal = first_above(run)
    assert (goal.iteration, goal.frames, goal.wall_s, goal.value) == (3, 30.0, 6.0, 0.25)
    later = first_above(run, level=0.5)
    assert (later.iteration, later.frames, later.wall_s) == (5, 50.0, 15.0)
    assert goal.cpu_s is None  # no time/cpu_s logged


def test_first_goal_reads_the_cpu_seconds_where_they_were_logged(tmp_path):
    path = fake_run(tmp_path, "r", metric=GOALS, values=(0.0, 0.5, 1.0), seconds=(1.0, 1.0, 1.0))
    (path / "scalars" / "time" / "cpu_s.csv").write_text("1,0.5\n2,0.75\n3,2.0\n")
    run = Run.read(path)
    assert first_above(run).cpu_s == 1.25 and run_record(run)["cpu_s"] == 3.25


def test_no_goal_nan_and_a_missing_metric_give_none(tmp_path):
    never = Run.read(fake_run(tmp_path, "never", metric=GOALS, values=(0.0, math.nan, 0.0)))
    assert first_above(never) is None
    other = Run.read(fake_run(tmp_path, "other", metric="train/episode_return", values=(5.0, 6.0, 7.0)))
    assert first_above(other) is None


def test_run_record_reads_the_final_evaluation_and_the_body_size(tmp_path):
    result = {"return_mean": 12.5, "goals_mean": 0.5, "length_mean": 300.0, "nodes": [9, 13, 11]}
    record = run_record(
        Run.read(fake_run(tmp_path, "done", metric=GOALS, values=(0.0, 1.0, 2.0), seed=4, result=result))
    )
    assert record == {
        "run": "done",
        "seed": 4,
        "finished": True,
        "return": 12.5,
        "goals": 0.5,
        "length": 300.0,
        "nodes": 11.0,
        "frames": 30.0,
        "wall_s": 3.0,
        "cpu_s": None,  # the fake run logged no time/cpu_s
        "first_goal": {"iteration": 2, "frames": 20.0, "wall_s": 2.0, "value": 1.0, "cpu_s": None},
    }
    unfinished = run_record(Run.read(fake_run(tmp_path, "partial", metric=GOALS, values=(0.0, 0.0), frames=(10, 20))))
    assert unfinished["finished"] is False and unfinished["return"] is None and unfinished["first_goal"] is None
    assert unfinished["frames"] == 20.0
