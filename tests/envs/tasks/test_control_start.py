"""The control start that a reset really draws: root height and hinge noise in MjData.

``start_height``, ``start_height_noise`` and ``init_noise`` are read back from the
drawn state (``qpos``/``qvel`` of every element after ``reset``), not from the
constructor attributes, each with a negative control: zero noise gives one height and
no hinge spread.
"""

from __future__ import annotations

import numpy as np
import pytest

from equievo.envs import AntNavigation

B = 64
RESETS = 2


def _env(**kwargs):
    kwargs.setdefault("seed", 0)
    kwargs.setdefault("num_threads", 1)
    return AntNavigation(batch_size=[B], **kwargs)


def _drawn_starts(**kwargs) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Root heights ``[R*B]``, hinge ``qpos - qpos0`` and hinge ``qvel`` ``[R*B, 8]`` over ``RESETS`` resets."""
    env = _env(**kwargs)
    heights, qpos, qvel = [], [], []
    for _ in range(RESETS):
        env.reset()
        for data, index in zip(env._physics.datas, env._physics.indices, strict=True):
            adr = index.root_qpos_adr
            hinges = index.qpos_adr[index.qpos_adr >= 0]
            dofs = index.dof_adr[index.dof_adr >= 0]
            heights.append(data.qpos[adr + 2])
            qpos.append(data.qpos[hinges] - data.model.qpos0[hinges])
            qvel.append(data.qvel[dofs].copy())
    env.close()
    return np.array(heights), np.stack(qpos), np.stack(qvel)


def test_root_height_spreads_over_start_height_noise():
    heights, _, _ = _drawn_starts(start_height=0.75, start_height_noise=0.1)
    assert heights.min() >= 0.65 - 1e-9 and heights.max() <= 0.85 + 1e-9
    assert heights.max() - heights.min() > 0.15  # 128 uniform draws cover most of the 0.2 band
    assert abs(heights.mean() - 0.75) < 0.02
    assert len(np.unique(heights)) == heights.size


def test_zero_height_noise_gives_a_single_height():
    heights, _, _ = _drawn_starts(start_height=0.75, start_height_noise=0.0)
    assert np.unique(heights).tolist() == [0.75]


@pytest.mark.parametrize("height", [0.6, 0.7])
def test_root_starts_at_start_height(height):
    # both above the ant's floor (rest height ~0.51 plus start_lift), so not raised
    heights, _, _ = _drawn_starts(start_height=height)
    assert np.unique(heights).tolist() == [height]


def test_start_below_the_rest_height_is_raised_to_one_height():
    # transform2act's 0.4 +- 0.1 lies below the ant's rest height plus start_lift
    env = _env()
    floor = max(env._physics.indices[0].rest_height, env.healthy_z[0]) + env.start_lift
    env.close()
    heights, _, _ = _drawn_starts(start_height=0.4, start_height_noise=0.1)
    assert np.allclose(heights, floor, rtol=0, atol=1e-12)


def test_joint_noise_spreads_over_start_noise():
    qpos, qvel = _drawn_starts(init_noise=0.2)[1:]
    for values in (qpos, qvel):
        assert values.shape == (RESETS * B, 8)
        assert np.abs(values).max() <= 0.2 + 1e-12
        assert np.abs(values).max() > 0.19
        # U(-a, a) has std a / sqrt(3) = 0.115; 1024 draws put the estimate within a few %
        assert values.std() == pytest.approx(0.2 / np.sqrt(3), rel=0.08)
        assert abs(values.mean()) < 0.02


def test_zero_joint_noise_gives_no_spread():
    qpos, qvel = _drawn_starts(init_noise=0.0)[1:]
    assert not qpos.any() and not qvel.any()
