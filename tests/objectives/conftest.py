"""Hand-built batches and a tiny stage-aware TorchRL policy and critic for the loss tests."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import (
    CompositeDistribution,
    ProbabilisticTensorDictModule,
    ProbabilisticTensorDictSequential,
    TensorDictModule,
    set_composite_lp_aggregate,
)
from torch import distributions as D

from equievo import keys
from equievo.modules.heads import MaskedNormal

N_NODES, N_SCALARS, N_ATTR = 4, 5, 2
LOC, SCALE, LOGITS, ATTR_LOC, ATTR_SCALE = "loc", "scale", "logits", "attr_loc", "attr_scale"
#: where the tiny policy's ProbabilisticTensorDictModule writes two of its heads' log-probabilities
STRUCTURE_LP, CONTROL_LP = (keys.DESIGN, "structure_action_log_prob"), "action_log_prob"


class TinyHeads(torch.nn.Module):
    """One linear head per stage on the node scalars."""

    def __init__(self) -> None:
        super().__init__()
        self.control = torch.nn.Linear(N_SCALARS, 3)
        self.structure = torch.nn.Linear(N_SCALARS, 3)
        self.attribute = torch.nn.Linear(N_SCALARS, N_ATTR)
        self.control_log_std = torch.nn.Parameter(torch.full((3,), -0.5))
        self.attribute_log_std = torch.nn.Parameter(torch.full((N_ATTR,), -0.3))

    def forward(self, x):
        loc, attr_loc = self.control(x), self.attribute(x)
        scale = self.control_log_std.exp().expand_as(loc)
        return loc, scale, self.structure(x), attr_loc, self.attribute_log_std.exp().expand_as(attr_loc)


class _NodeCategorical(D.Categorical):
    """Per-node categorical, node rows summed over the real nodes (plain torch, not equievo's)."""

    def __init__(self, logits, mask):
        super().__init__(logits=logits)
        self.mask = mask

    def log_prob(self, value):
        return (super().log_prob(value) * self.mask).sum(-1)

    def entropy(self):
        return (super().entropy() * self.mask).sum(-1)


def tiny_distribution(loc, scale, logits, attr_loc, attr_scale, node_mask, actuator_mask, stage):
    """Three heads; a head counts only on the samples of its stage (stage ids 0, 1, 2)."""
    in_stage = [(stage == s)[..., None] & node_mask for s in range(3)]
    heads = {
        keys.STRUCTURE_ACTION: _NodeCategorical(logits, in_stage[0].float()),
        keys.ATTRIBUTE_ACTION: MaskedNormal(attr_loc, attr_scale, in_stage[1][..., None].expand(attr_loc.shape)),
        keys.ACTION: MaskedNormal(loc, scale, actuator_mask & in_stage[2][..., None]),
    }
    return CompositeDistribution.from_distributions(TensorDict(batch_size=stage.shape), heads)


def TinyStageActor() -> ProbabilisticTensorDictSequential:  # noqa: N802 (a factory standing in for a class)
    """A TorchRL probabilistic policy: a TensorDictModule of parameters + a composite distribution."""
    return ProbabilisticTensorDictSequential(
        TensorDictModule(TinyHeads(), in_keys=[keys.NODE_SCALARS], out_keys=[LOC, SCALE, LOGITS, ATTR_LOC, ATTR_SCALE]),
        ProbabilisticTensorDictModule(
            in_keys={
                "loc": LOC,
                "scale": SCALE,
                "logits": LOGITS,
                "attr_loc": ATTR_LOC,
                "attr_scale": ATTR_SCALE,
                "node_mask": keys.NODE_MASK,
                "actuator_mask": keys.ACTUATOR_MASK,
                "stage": keys.STAGE,
            },
            out_keys=[keys.STRUCTURE_ACTION, keys.ATTRIBUTE_ACTION, keys.ACTION],
            distribution_class=tiny_distribution,
            return_log_prob=True,
        ),
    )


def lp_ent(policy, td: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
    """Summed log-probability of the stored samples and entropy, through TorchRL's protocol."""
    dist = policy.get_dist(td)
    with set_composite_lp_aggregate(True):
        return dist.log_prob(td), dist.entropy()


def stored_log_prob(td: TensorDictBase, policy) -> torch.Tensor:
    """The sum of the per-head log-probabilities stored in ``td``."""
    return sum(td.get(key) for key in policy.log_prob_keys)


class TinyCritic(torch.nn.Module):
    """Mean over real nodes of a linear map of the node scalars, plus a stage bias."""

    def __init__(self) -> None:
        super().__init__()
        self.linear = torch.nn.Linear(N_SCALARS, 1)
        self.stage_bias = torch.nn.Parameter(torch.tensor([0.1, -0.2, 0.3]))

    def forward(self, x, node_mask, stage):
        if x.ndim != 3:
            raise AssertionError(f"TinyCritic expects a flat batch, got {tuple(x.shape)}")
        m = node_mask.float()[..., None]
        return (self.linear(x) * m).sum(1) / m.sum(1) + self.stage_bias[stage][:, None]


def make_critic() -> TensorDictModule:
    return TensorDictModule(
        TinyCritic(),
        in_keys=[keys.NODE_SCALARS, keys.NODE_MASK, keys.STAGE],
        out_keys=[keys.STATE_VALUE],
    )


STAGES = [0, 0, 0, 1, 1, 2, 2, 2, 2, 2, 2, 2]


def make_batch(actor, stages=STAGES, seed: int = 0, spread: float = 0.2):
    """A flat batch with every key the loss reads; stored log-probs are perturbed."""
    g = torch.Generator().manual_seed(seed)
    b = len(stages)
    node_mask = torch.ones(b, N_NODES, dtype=torch.bool)
    node_mask[::2, -1] = False
    act_mask = node_mask[..., None].expand(b, N_NODES, 3).clone()
    act_mask[:, 0] = False
    act_mask[:, 1, 2] = False
    td = TensorDict(
        {
            keys.NODE_SCALARS: torch.randn(b, N_NODES, N_SCALARS, generator=g),
            keys.NODE_MASK: node_mask,
            keys.ACTUATOR_MASK: act_mask,
            keys.STAGE: torch.tensor(stages, dtype=torch.int64),
            keys.ACTION: torch.rand(b, N_NODES, 3, generator=g) * 2 - 1,
            keys.STRUCTURE_ACTION: torch.randint(0, 3, (b, N_NODES), generator=g),
            keys.ATTRIBUTE_ACTION: torch.rand(b, N_NODES, N_ATTR, generator=g) * 2 - 1,
            keys.ADVANTAGE: torch.randn(b, 1, generator=g) * 3 + 1,
            keys.VALUE_TARGET: torch.randn(b, 1, generator=g) * 2,
        },
        batch_size=[b],
    )
    with torch.no_grad():
        per_head = actor.get_dist(td).log_prob(td)  # TorchRL's default: one entry per head
    noise = spread * torch.randn(b, generator=g)
    for s, key in enumerate(actor.log_prob_keys):  # structure, attribute, control
        lp = per_head.get(key)
        td.set(key, lp + noise * (td.get(keys.STAGE) == s))
    td.set(keys.STATE_VALUE, torch.randn(b, 1, generator=g))
    return td


@pytest.fixture
def actor() -> ProbabilisticTensorDictSequential:
    torch.manual_seed(0)
    return TinyStageActor()


@pytest.fixture
def critic() -> TensorDictModule:
    torch.manual_seed(1)
    return make_critic()


@pytest.fixture
def batch(actor) -> TensorDict:
    return make_batch(actor)


@pytest.fixture
def batch_factory():
    return make_batch


@pytest.fixture
def critic_factory():
    return make_critic


# Row 0: design, design, design, control x3 (terminated at t=5), then a new episode's design.
# Row 1: control x4 (truncated at t=3), new episode: design x3, control.
TRAJ_STAGES = [[0, 0, 1, 2, 2, 2, 0, 1], [2, 2, 2, 2, 0, 0, 1, 2]]
TERMINATED = [[0, 0, 0, 0, 0, 1, 0, 0], [0] * 8]
TRUNCATED = [[0] * 8, [0, 0, 0, 1, 0, 0, 0, 0]]


def _collector_like_batch(seed: int = 0) -> TensorDict:
    """A [2, 8] collector-shaped batch: stage boundaries, a termination, a truncation."""
    g = torch.Generator().manual_seed(seed)
    b, t = 2, 8
    stage = torch.tensor(TRAJ_STAGES)
    next_stage = torch.cat([stage[:, 1:], torch.full((b, 1), 2)], 1)
    terminated = torch.tensor(TERMINATED, dtype=torch.bool)[..., None]
    truncated = torch.tensor(TRUNCATED, dtype=torch.bool)[..., None]
    done = terminated | truncated
    next_stage = torch.where(done[..., 0], 2, next_stage)  # the episode's final control obs
    obs = torch.randn(b, t + 1, N_NODES, N_SCALARS, generator=g)
    next_obs = obs[:, 1:].clone()
    next_obs[done[..., 0]] = torch.randn(int(done.sum()), N_NODES, N_SCALARS, generator=g)
    reward = torch.randn(b, t, 1, generator=g) * (stage == 2)[..., None]
    mask = torch.ones(b, t, N_NODES, dtype=torch.bool)
    return TensorDict(
        {
            keys.NODE_SCALARS: obs[:, :-1],
            keys.NODE_MASK: mask,
            keys.STAGE: stage,
            "next": {
                keys.NODE_SCALARS: next_obs,
                keys.NODE_MASK: mask,
                keys.STAGE: next_stage,
                keys.REWARD: reward,
                keys.DONE: done,
                keys.TERMINATED: terminated,
                keys.TRUNCATED: truncated,
            },
        },
        batch_size=[b, t],
    )


@pytest.fixture
def collector_like_batch():
    return _collector_like_batch
