"""record_episode: design steps held for hold_frames frames, control filmed with body and goal in view."""

from __future__ import annotations

import numpy as np
import pytest
from torchrl.envs import Compose, TransformedEnv

from equievo.envs import AntNavigation, AttributeStage, StructureStage
from equievo.evaluation import DESIGN_HOLD_FRAMES, goal_camera, record_episode
from equievo.modules import make_actor

W, H = 160, 120
STEPS = 8


@pytest.fixture(scope="module")
def env():
    env = TransformedEnv(
        AntNavigation(batch_size=[1], morphology="atomic", max_control_steps=STEPS, seed=0, num_threads=1),
        Compose(StructureStage(5), AttributeStage(1)),
    )
    yield env
    env.close()


def _red(frame: np.ndarray) -> int:
    f = frame.astype(int)  # the goal marker's colour (0.9, 0.1, 0.1)
    return int(((f[..., 0] > 150) & (f[..., 1] < 80) & (f[..., 2] < 80)).sum())


@pytest.mark.parametrize("hold", [1, 4])
def test_each_design_step_is_held_for_hold_frames(env, hold):
    actor = make_actor(env, method="equievo")
    frames, last = record_episode(env, actor, width=W, height=H, every=1, hold_frames=hold, view="track")
    design_steps = 6  # 5 structure + 1 attribute
    assert len(frames) == design_steps * hold + STEPS
    for k in range(design_steps):  # runs of identical frames, one run per design step
        run = frames[k * hold : (k + 1) * hold]
        assert all(np.array_equal(run[0], f) for f in run)
    assert DESIGN_HOLD_FRAMES == 15  # the default: 0.5 s at save_video's 30 fps


def test_the_goal_view_keeps_the_marker_in_view(env):
    actor = make_actor(env, method="equievo")
    frames, _ = record_episode(env, actor, width=W, height=H, every=1, hold_frames=1, view="both")
    assert {f.shape for f in frames} == {(H, 2 * W, 3)}
    control = frames[6:]
    assert len(control) == STEPS
    assert all(_red(f[:, W:]) > 0 for f in control)  # the right half: body and goal camera


def test_goal_camera_pulls_back_with_the_separation():
    near = goal_camera(np.zeros(3), np.array([1.0, 0.0, 0.0]))
    far = goal_camera(np.zeros(3), np.array([8.0, 0.0, 0.0]))
    assert far.distance > near.distance >= 3.0
    np.testing.assert_allclose(far.lookat, [4.0, 0.0, 0.3])


def test_bad_hold_frames_and_view_are_named(env):
    actor = make_actor(env, method="equievo")
    with pytest.raises(ValueError, match="'hold_frames': expected an int >= 1, got 0"):
        record_episode(env, actor, hold_frames=0)
    with pytest.raises(ValueError, match=r"'view': expected one of \['both', 'goal', 'track'\], got 'top'"):
        record_episode(env, actor, view="top")
