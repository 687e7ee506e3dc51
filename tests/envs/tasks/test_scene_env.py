"""The pieces the task envs share: ``scene_env`` step helpers, the argument checks and the common base."""

import pytest
import torch

from equievo import keys
from equievo.envs import AntNavigation, AntsSumo, AttributeStage, HumanoidNavigation, SumoAttributeStage
from equievo.envs.inputs import check_nonnegative
from equievo.envs.tasks.navigation.task import NavigationTask
from equievo.envs.tasks.scene_env import BatchedSceneEnv, end_reasons, mask_control
from equievo.episode import EndReason


def test_mask_control_matches_the_plain_rule():
    g = torch.Generator().manual_seed(0)
    action = torch.randn(4, 2, 5, 3, generator=g) * 2
    action[1, 0, 2, 1] = float("nan")  # on a real hinge of a scene in control: bad action
    action[2, 1, 4, 0] = float("inf")  # on padding: masked away
    joint_mask = torch.rand(4, 2, 5, 3, generator=g) > 0.3
    joint_mask[1, 0, 2, 1], joint_mask[2, 1, 4, 0] = True, False
    control = torch.tensor([True, True, True, False])
    ctrl, bad, stepped = mask_control(action, joint_mask, control)
    plain = torch.zeros_like(action)
    for index in joint_mask.nonzero().tolist():
        value = float(action[tuple(index)])
        plain[tuple(index)] = min(max(value, -1.0), 1.0) if value == value and abs(value) != float("inf") else 0.0
    assert torch.equal(ctrl, plain)
    assert bad.tolist() == [False, True, False, False]
    assert stepped.tolist() == [True, False, True, False]


def test_mask_control_negative_control_sees_an_unmasked_nan():
    action = torch.zeros(1, 2, 3)
    action[0, 1, 2] = float("nan")
    _, bad, _ = mask_control(action, torch.ones(1, 2, 3, dtype=torch.bool), torch.tensor([True]))
    _, masked_bad, _ = mask_control(action, torch.zeros(1, 2, 3, dtype=torch.bool), torch.tensor([True]))
    assert bad.tolist() == [True] and masked_bad.tolist() == [False]


def test_end_reasons_later_causes_win():
    t = torch.tensor
    truncated = t([True, True, True, True, True, False])
    task_end = t([False, True, True, True, True, False])
    non_finite = t([False, False, True, True, True, False])
    bad_action = t([False, False, False, True, True, False])
    failed = t([False, False, False, False, True, False])
    reason = end_reasons(truncated, task_end, int(EndReason.OUT_OF_BOUNDS), non_finite, bad_action, failed)
    assert reason.dtype == torch.int64
    assert reason.tolist() == [
        int(EndReason.TRUNCATED),
        int(EndReason.OUT_OF_BOUNDS),
        int(EndReason.NON_FINITE_STATE),
        int(EndReason.NON_FINITE_ACTION),
        int(EndReason.COMPILE_FAILED),
        int(EndReason.RUNNING),
    ]
    per_scene = end_reasons(truncated, task_end, t([7, 8, 9, 10, 11, 12]), non_finite, bad_action)
    assert per_scene[1] == 8 and per_scene[4] == int(EndReason.NON_FINITE_ACTION)


def test_check_nonnegative_names_the_first_bad_argument():
    check_nonnegative(a=0.0, b=1.5)
    with pytest.raises(ValueError, match="argument 'b': expected a finite value >= 0, got -1.0"):
        check_nonnegative(a=0.0, b=-1.0, c=float("nan"))


def test_the_task_envs_share_one_base():
    assert issubclass(AntNavigation, NavigationTask) and issubclass(HumanoidNavigation, NavigationTask)
    assert issubclass(AntNavigation, BatchedSceneEnv) and issubclass(AntsSumo, BatchedSceneEnv)
    assert issubclass(SumoAttributeStage, AttributeStage)
    stage = SumoAttributeStage()
    assert stage.mode == "competevo" and stage.reset_keys == (keys.RESET, keys.AGENT_RESET)
    with pytest.raises(ValueError, match=r"SumoAttributeStage.n_steps: expected an int >= 1, got True"):
        SumoAttributeStage(True)
    with pytest.raises(ValueError, match=r"SumoAttributeStage.n_steps: expected an int >= 1, got 0"):
        SumoAttributeStage(0, mode="nope")  # n_steps is checked before the mode
    with pytest.raises(ValueError, match=r"AttributeStage.mode: expected"):
        AttributeStage(0, mode="nope")
