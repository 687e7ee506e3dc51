"""The loss, GAE and update on a real collected batch with equievo's actor and critic."""

from __future__ import annotations

import pytest
import torch
from torchrl.collectors import Collector
from torchrl.envs import Compose, TransformedEnv

from equievo import keys
from equievo.envs import AntNavigation
from equievo.envs.stages.attribute import AttributeStage
from equievo.envs.stages.structure import StructureStage
from equievo.modules import make_actor, make_critic
from equievo.objectives import CoEvolutionPPOLoss, make_optimizers, ppo_update
from equievo.utils import EpisodeStatistics


@pytest.mark.slow
def test_collect_gae_update_with_coevolution_networks():
    torch.manual_seed(0)
    env = TransformedEnv(
        AntNavigation(batch_size=[2], morphology="atomic", max_nodes=8, max_control_steps=6, seed=0),
        Compose(StructureStage(2, max_depth=2), AttributeStage(1)),
    )
    small = dict(control_hidden=(8,), structure_hidden=(8,), attribute_hidden=(8,))
    actor = make_actor(env, method="equievo", **small)
    critic = make_critic(env, method="equievo", gnn_hidden=(8,), mlp_hidden=(8,))
    collector = Collector(env, actor, frames_per_batch=24, total_frames=24, auto_register_policy_transforms=False)
    batch = next(iter(collector))
    collector.shutdown()
    assert batch.shape == (2, 12)
    assert set(batch[keys.STAGE].unique().tolist()) == {0, 1, 2}

    loss = CoEvolutionPPOLoss(actor, critic, entropy_coef=1e-3)
    with torch.no_grad():
        on_the_fly = loss(batch)  # no advantage yet: the loss runs its value estimator (TorchRL's way)
        loss.value_estimator(batch)
    assert batch[keys.ADVANTAGE].shape == (2, 12, 1) and torch.isfinite(batch[keys.ADVANTAGE]).all()

    flat = batch.reshape(-1)
    with torch.no_grad():
        first = loss(flat)
    for key in first.keys():
        torch.testing.assert_close(on_the_fly[key], first[key])
    # Same parameters as at collection: every ratio is 1.
    assert first["approx_kl"].abs() < 1e-5 and first["clip_fraction"] == 0
    assert first["count_structure"] + first["count_attribute"] + first["count_control"] == 24

    out, applied = ppo_update(loss, flat, make_optimizers(actor, critic, policy_lr=1e-3))
    assert applied and torch.isfinite(out["grad_norm_policy"])
    with torch.no_grad():
        assert loss(flat)["approx_kl"] > 0

    metrics = EpisodeStatistics(2).update(batch)
    assert metrics["design/bodies"] >= 1
