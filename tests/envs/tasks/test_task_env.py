"""``MorphologyTaskEnv``'s per-episode task state travels in the TensorDict (docs/design.md §4).

The navigation envs write the goal (``keys.TARGET``), the distance the next step's
progress is measured from (``keys.TARGET_DISTANCE``) and the episode counters on reset
and step, declare them in the state spec, and read them back from the step's input
(Ants Sumo's step count and arena radius: ``tests/envs/tasks/sumo/test_sumo.py``). Each
test edits an entry of the TensorDict and checks that the next step follows the edit,
beside an unedited twin (the negative control: the same env, same seed, same actions).
"""

from __future__ import annotations

import pytest
import torch
from torchrl.envs import ParallelEnv
from torchrl.envs.utils import check_env_specs

from equievo import keys
from equievo.envs import AntNavigation, HumanoidNavigation
from equievo.episode import EndReason

N = 20
CARRIED = (keys.TARGET, keys.TARGET_DISTANCE, keys.CONTROL_STEPS, keys.GOALS_REACHED)
NAVIGATION = [AntNavigation, HumanoidNavigation]


def _env(cls, b: int = 2, **kwargs):
    return cls(batch_size=[b], seed=0, max_nodes=N, num_threads=1, **kwargs)


def _twins(cls, **kwargs):
    """Two envs with equal seeds, reset, with zero actions set."""
    envs = [_env(cls, **kwargs) for _ in range(2)]
    tds = [env.reset() for env in envs]
    for td in tds:
        td.set(keys.ACTION, torch.zeros(2, N, 3))
    torch.testing.assert_close(tds[0][keys.TARGET], tds[1][keys.TARGET], rtol=0, atol=0)
    return envs, tds


def _root(td) -> torch.Tensor:
    """``[B, 3]`` root positions: ``GOAL`` is the target minus the root."""
    return td[keys.TARGET] - td[keys.GOAL]


@pytest.mark.parametrize("cls", NAVIGATION)
def test_task_state_is_declared_written_and_specs_check(cls):
    env = _env(cls)
    for key in CARRIED:
        assert key in env.state_spec.keys(True, True) and key in env.observation_spec.keys(True, True)
    td = env.reset()
    torch.testing.assert_close(td[keys.TARGET], env._target)
    # the distance the next step starts from is the observed goal's horizontal distance
    torch.testing.assert_close(td[keys.TARGET_DISTANCE][:, 0], td[keys.GOAL][:, :2].norm(dim=-1), rtol=0, atol=1e-5)
    check_env_specs(env, seed=0)
    env.close()


@pytest.mark.parametrize("cls", NAVIGATION)
def test_goal_reached_follows_the_tensordict_goal(cls):
    (edited_env, twin_env), (edited, twin) = _twins(cls)
    goal = edited[keys.TARGET].clone()
    goal[0, :2] = _root(edited)[0, :2]  # element 0's goal moved onto its root
    goal[0, 2] = 0.0
    edited.set(keys.TARGET, goal)
    distance = edited[keys.TARGET_DISTANCE].clone()
    distance[0] = 0.0  # the distance set with the goal (a goal alone is refused, see below)
    edited.set(keys.TARGET_DISTANCE, distance)
    out, ref = edited_env.step(edited)["next"], twin_env.step(twin)["next"]
    success = edited_env.weights["success"]
    assert out[keys.REWARD_TERMS, "success"][:, 0].tolist() == [success, 0.0]
    assert out[keys.GOALS_REACHED][:, 0].tolist() == [1, 0]
    assert not torch.equal(out[keys.TARGET][0], goal[0])  # reached: a new goal was drawn
    # negative control: the unedited twin reaches nothing; element 1 is the same in both
    assert ref[keys.REWARD_TERMS, "success"][:, 0].tolist() == [0.0, 0.0]
    assert ref[keys.GOALS_REACHED][:, 0].tolist() == [0, 0]
    torch.testing.assert_close(out[keys.REWARD][1], ref[keys.REWARD][1], rtol=0, atol=0)


@pytest.mark.parametrize("cls", NAVIGATION)
def test_distance_reward_follows_the_tensordict_goal_and_distance(cls):
    (edited_env, twin_env), (edited, twin) = _twins(cls)
    goal = _root(edited).clone()
    goal[:, 0] += 10.0  # 10 m away along +x, for both elements
    goal[:, 2] = 0.0
    edited.set(keys.TARGET, goal)
    edited.set(keys.TARGET_DISTANCE, torch.full((2, 1), 10.0))  # the new goal's distance, set with it
    out, ref = edited_env.step(edited)["next"], twin_env.step(twin)["next"]
    torch.testing.assert_close(out[keys.TARGET], goal)  # not reached: kept
    distance = out[keys.GOAL][:, :2].norm(dim=-1)
    # Humanoid Navigation divides by the physics timestep, as the paper's code (time_base="timestep")
    rate_dt = (
        edited_env.scene_options.timestep
        if getattr(edited_env, "time_base", "control") == "timestep"
        else edited_env.control_dt
    )
    expected = edited_env.weights["distance"] * (10.0 - distance) / rate_dt
    got = out[keys.REWARD_TERMS, "distance"][:, 0]
    torch.testing.assert_close(got, expected, rtol=1e-4, atol=1e-3)
    torch.testing.assert_close(out[keys.TARGET_DISTANCE][:, 0], distance, rtol=0, atol=1e-5)
    # negative control: the twin measured its distance to its own goal, which differs
    assert (out[keys.TARGET_DISTANCE][:, 0] - ref[keys.TARGET_DISTANCE][:, 0]).abs().min() > 1.0


@pytest.mark.parametrize("cls", NAVIGATION)
def test_truncation_follows_the_tensordict_step_count(cls):
    (edited_env, twin_env), (edited, twin) = _twins(cls, max_control_steps=50)
    edited.set(keys.CONTROL_STEPS, torch.tensor([[49], [0]]))
    out, ref = edited_env.step(edited)["next"], twin_env.step(twin)["next"]
    assert out[keys.TRUNCATED][:, 0].tolist() == [True, False]
    assert out[keys.END_REASON][0, 0].item() == EndReason.TRUNCATED
    assert out[keys.CONTROL_STEPS][:, 0].tolist() == [50, 1]
    assert ref[keys.TRUNCATED][:, 0].tolist() == [False, False]  # negative control


@pytest.mark.parametrize("cls", NAVIGATION)
def test_a_goal_edited_without_its_distance_is_refused(cls):
    (edited_env, twin_env), (edited, twin) = _twins(cls)
    goal = edited[keys.TARGET].clone()
    goal[1, 0] += 5.0  # element 1's goal moved 5 m, its distance left as it was
    edited.set(keys.TARGET, goal)
    with pytest.raises(
        ValueError, match=r"\('task', 'target_distance'\): element 1 carries .* from its \('task', 'target'\)"
    ):
        edited_env.step(edited)
    # positive control: the distance set with the goal steps, with the true progress
    root = _root(twin)[1, :2]
    edited.set(keys.TARGET_DISTANCE, (goal[:, :2] - _root(twin)[:, :2]).norm(dim=-1, keepdim=True))
    out = edited_env.step(edited)["next"]
    moved = (out[keys.TARGET][1, :2] - out[keys.GOAL][1, :2] - root).norm()
    progress = edited_env.weights["distance"] * float(edited[keys.TARGET_DISTANCE][1, 0] - out[keys.GOAL][1, :2].norm())
    assert abs(float(out[keys.REWARD_TERMS, "distance"][1, 0]) * edited_env.control_dt - progress) < 1e-4
    assert float(moved) < 0.5  # one control step moves the root centimetres, not metres


@pytest.mark.parametrize("cls", NAVIGATION)
def test_a_tensordict_observed_before_set_state_is_refused(cls):
    env = _env(cls, b=1)
    before = env.reset()
    td = env.set_state(0, (0.0, 0.0, 0.75), (1.0, 0.0, 0.0, 0.0), target=(2.0, 0.0, 0.0))
    assert td[keys.TARGET][0].tolist() == [2.0, 0.0, 0.0]
    assert td[keys.TARGET_DISTANCE][0, 0].item() == pytest.approx(2.0, abs=1e-6)
    before.set(keys.ACTION, torch.zeros(1, N, 3))
    with pytest.raises(ValueError, match=r"target_distance.*observed before set_state"):
        env.step(before)
    # the TensorDict set_state returned steps, paying the step's own progress (centimetres)
    td.set(keys.ACTION, torch.zeros(1, N, 3))
    out = env.step(td)["next"]
    torch.testing.assert_close(out[keys.TARGET], td[keys.TARGET])
    assert abs(float(out[keys.REWARD_TERMS, "distance"][0, 0])) * env.control_dt < 0.1 * env.weights["distance"]
    env.close()


def test_wrong_size_task_state_is_named():
    env = _env(AntNavigation)
    td = env.reset()
    td.set(keys.ACTION, torch.zeros(2, N, 3))
    td.set(keys.TARGET, torch.zeros(2, 2))
    with pytest.raises(ValueError, match=r"\('task', 'target'\): expected shape \[2, 3\], got \[2, 2\]"):
        env.step(td)
    env.close()


def _make_worker():
    return AntNavigation(batch_size=[1], seed=0, max_nodes=N, num_threads=1)


@pytest.mark.slow
def test_parallel_env_workers_follow_the_parent_tensordict():
    # ParallelEnv sends a worker only the action and state-spec entries: the goal must be one
    env = ParallelEnv(2, _make_worker)
    try:
        td = env.reset()
        td.set(keys.ACTION, torch.zeros(2, 1, N, 3))
        goal = td[keys.TARGET].clone()
        goal[0, 0, :2] = _root(td)[0, 0, :2]  # worker 0's goal moved onto its root
        goal[0, 0, 2] = 0.0
        td.set(keys.TARGET, goal)
        distance = td[keys.TARGET_DISTANCE].clone()
        distance[0, 0] = 0.0  # set with the goal
        td.set(keys.TARGET_DISTANCE, distance)
        out = env.step(td)["next"]
        assert out[keys.GOALS_REACHED].flatten().tolist() == [1, 0]  # worker 1: negative control
    finally:
        env.close()
