"""The structure stage refuses a start body and rules whose grown bodies cannot start inside the height bounds."""

from __future__ import annotations

import pytest
import torch
from torchrl.envs import Compose, TransformedEnv

from equievo import keys
from equievo.envs import AntNavigation, AttributeStage, StructureStage
from equievo.envs.morphology.presets import START_STRUCTURE_RULES
from equievo.envs.morphology.tree import Morphology
from equievo.envs.stages.structure import grown_rest_heights
from equievo.episode import Stage
from equievo.testing import StageContractEnv


def test_the_fixed_ant_with_design_stages_is_refused_naming_body_rules_and_bound():
    # the 9-node fixed ant without the gym ant's hip segment (the default ``ant`` before issue 18):
    # its grown bodies rest at up to 0.95 m; the default ``ant`` (13 nodes, the code's geometry) stays inside
    env = TransformedEnv(
        AntNavigation(batch_size=[2], morphology="ant_no_aux", seed=0, num_threads=1),
        Compose(StructureStage(5), AttributeStage(1)),
    )
    with pytest.raises(
        ValueError,
        match=r"(?s)start body of element 0 \(9 nodes.*root_max_children=4, "
        r"min_remove_depth=1.*rest at up to 0\.9\d m.*healthy_z\[1\]=0\.8",
    ):
        env.reset()
    env.close()


@pytest.mark.parametrize("start", sorted(START_STRUCTURE_RULES))
def test_the_paper_combinations_start_inside_the_bounds(start):
    env = TransformedEnv(
        AntNavigation(batch_size=[3], morphology=start, seed=0, num_threads=1),
        Compose(StructureStage(5, **START_STRUCTURE_RULES[start]), AttributeStage(1)),
    )
    td = env.reset()
    assert td[keys.STAGE].eq(int(Stage.STRUCTURE)).all()  # in design: no refusal
    env.close()


def test_grown_rest_height_bounds_random_designs():
    # the grow-every-node design reaches lowest: random designs of the same rules rest no higher
    base = AntNavigation(batch_size=[8], morphology="ant_no_aux", seed=3, num_threads=1, healthy_z=(0.28, 5.0))
    stage = StructureStage(5)
    env = TransformedEnv(base, Compose(stage, AttributeStage(1)))
    td = env.reset()
    bound = grown_rest_heights(td[keys.MORPHOLOGY], stage)
    torch.manual_seed(0)
    for _ in range(5):
        td = env.rand_step(td)["next"]
    heights = torch.tensor([Morphology.from_tensordict(td[keys.MORPHOLOGY][i]).rest_height() for i in range(8)])
    assert (heights <= bound + 1e-9).all() and (bound > 0.8).all()
    env.close()


def test_an_env_without_height_bounds_is_not_checked():
    env = TransformedEnv(StageContractEnv(batch_size=2), StructureStage(5))
    env.reset()
