"""Offscreen rendering of batch elements (MUJOCO_GL=egl)."""

import numpy as np
import pytest

from equievo.envs import AntNavigation


def test_render_one_frame():
    env = AntNavigation(batch_size=[2], seed=0, num_threads=1)
    env.reset()
    frame = env.render(1, width=160, height=120)
    assert frame.shape == (120, 160, 3) and frame.dtype == np.uint8
    assert frame.std() > 1.0  # not a constant image
    again = env.render(1, width=160, height=120)  # cached renderer
    np.testing.assert_array_equal(frame, again)
    free = env.render(0, width=160, height=120, camera=-1)
    assert free.shape == (120, 160, 3)
    with pytest.raises(ValueError, match="index"):
        env.render(5)
    with pytest.raises(ValueError, match="width"):
        env.render(0, width=4000, height=100)
    env.close()
