"""Hand-built batches and a tiny stage-aware actor and critic for the loss tests."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule

from equievo import keys

N_NODES, N_SCALARS, N_ATTR = 4, 5, 2


class TinyStageActor(torch.nn.Module):
    """One linear head per stage; log-probs summed over each stage's valid entries."""

    def __init__(self) -> None:
        super().__init__()
        self.control = torch.nn.Linear(N_SCALARS, 3)
        self.structure = torch.nn.Linear(N_SCALARS, 3)
        self.attribute = torch.nn.Linear(N_SCALARS, N_ATTR)
        self.control_log_std = torch.nn.Parameter(torch.full((3,), -0.5))
        self.attribute_log_std = torch.nn.Parameter(torch.full((N_ATTR,), -0.3))

    def log_prob_and_entropy(self, td: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
        x = td.get(keys.NODE_SCALARS)
        node_mask = td.get(keys.NODE_MASK).float()
        act_mask = td.get(keys.ACTUATOR_MASK).float()
        control = torch.distributions.Normal(self.control(x), self.control_log_std.exp())
        lp_c = (control.log_prob(td.get(keys.ACTION)) * act_mask).sum((-1, -2))
        ent_c = (control.entropy() * act_mask).sum((-1, -2))
        structure = torch.distributions.Categorical(logits=self.structure(x))
        lp_s = (structure.log_prob(td.get(keys.STRUCTURE_ACTION)) * node_mask).sum(-1)
        ent_s = (structure.entropy() * node_mask).sum(-1)
        attribute = torch.distributions.Normal(self.attribute(x), self.attribute_log_std.exp())
        lp_a = (attribute.log_prob(td.get(keys.ATTRIBUTE_ACTION)).sum(-1) * node_mask).sum(-1)
        ent_a = (attribute.entropy().sum(-1) * node_mask).sum(-1)
        stage = td.get(keys.STAGE)
        log_prob = torch.stack([lp_s, lp_a, lp_c], -1).gather(-1, stage[..., None]).squeeze(-1)
        entropy = torch.stack([ent_s, ent_a, ent_c], -1).gather(-1, stage[..., None]).squeeze(-1)
        return log_prob, entropy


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


def make_batch(actor: TinyStageActor, stages=STAGES, seed: int = 0, spread: float = 0.2):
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
        lp, _ = actor.log_prob_and_entropy(td)
    td.set(keys.LOG_PROB, lp + spread * torch.randn(b, generator=g))
    td.set(keys.STATE_VALUE, torch.randn(b, 1, generator=g))
    return td


@pytest.fixture
def actor() -> TinyStageActor:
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
