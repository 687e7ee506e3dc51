"""Structure choices sampled as the paper's code (unmasked categorical, invalid = no-op) or masked."""

from __future__ import annotations

import pytest
import torch
from torchrl.envs import TransformedEnv

from equievo import keys
from equievo.collectors import make_task_env
from equievo.configs import make_config
from equievo.envs import AntNavigation, StructureStage
from equievo.envs.morphology import design_ops as D
from equievo.modules.heads import MaskedNodeCategorical


def _first_mask(masked: bool):
    env = TransformedEnv(
        AntNavigation(batch_size=[1], morphology="four_leg", seed=0, num_threads=1),
        StructureStage(5, root_max_children=0, min_remove_depth=2, freeze_first_child=True, masked=masked),
    )
    td = env.reset()
    out = td[keys.STRUCTURE_MASK].clone(), td[keys.NODE_MASK].clone(), td[keys.MORPHOLOGY].clone()
    env.close()
    return out


@pytest.mark.parametrize("masked, leg_probs", [(False, [1 / 3, 1 / 3, 1 / 3]), (True, [0.5, 0.5, 0.0])])
def test_noop_probability_at_the_start(masked, leg_probs):
    mask, node_mask, morphology = _first_mask(masked)
    dist = MaskedNodeCategorical(torch.zeros(*mask.shape), mask, node_mask)
    probs = dist.probs[0]
    torch.testing.assert_close(probs[1:5], torch.tensor([leg_probs] * 4))  # the four legs
    # the root: no-op and add and remove (all invalid) alike unmasked, no-op alone masked
    torch.testing.assert_close(probs[0], torch.tensor([1 / 3] * 3 if not masked else [1.0, 0.0, 0.0]))
    # applied: an invalid choice is a no-op, so a leg adds a child with probability 1/3 (code) or 1/2
    g = torch.Generator().manual_seed(0)
    b = 20_000
    choice = torch.multinomial(probs[1:5], b, replacement=True, generator=g).T  # [b, 4]
    action = torch.zeros(b, mask.shape[1], dtype=torch.int64)
    action[:, 1:5] = choice
    edited, invalid = D.apply_structure(morphology.expand(b).clone(), action, D.StructureLimits(0 + 4, 2, 0, 2, True))
    added = (edited.get(D.NODE_MASK_KEY).sum(-1) - 5).float().mean() / 4
    assert added.item() == pytest.approx(leg_probs[1], abs=0.01)
    assert invalid.float().mean().item() == pytest.approx(4 * leg_probs[2], abs=0.04)  # removes of a leg: no-ops


def test_config_default_is_unmasked_and_masking_an_option():
    env = make_task_env(make_config(["preset=tiny"]), 1, 0)
    assert env.transform[0].masked is False and env.transform[0].limits.freeze_first_child is True
    env.close()
    env = make_task_env(make_config(["preset=tiny", "task.mask_structure_choices=true"]), 1, 0)
    assert env.transform[0].masked is True
    env.close()
