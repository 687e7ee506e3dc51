"""equievo.selfplay: delta-uniform opponent pool, split-batch policy and per-side batches."""

from __future__ import annotations

import copy

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import TransformedEnv

from equievo import keys
from equievo.envs.stages.sumo_attribute import SumoAttributeStage
from equievo.envs.tasks.sumo.env import AntsSumo
from equievo.envs.tasks.sumo.outcome import Outcome
from equievo.episode import Stage
from equievo.modules import make_actor
from equievo.selfplay import OpponentPool, SelfPlayPolicy, control_only, learner_rows, side_batch, side_metrics
from equievo.utils.checkpoint import load_checkpoint, save_checkpoint


def _state(value: float) -> dict:
    return {"w": torch.full((2,), float(value))}


@pytest.mark.parametrize("n, expected", [(1, [0]), (2, [0, 1]), (3, [1, 2]), (5, [2, 3, 4]), (10, [4, 5, 6, 7, 8, 9])])
def test_candidates_are_the_newer_half(n, expected):
    pool = OpponentPool(delta=0.5)
    for i in range(n):
        pool.add(0, _state(i), i)
    assert list(pool.candidates(0)) == expected  # Bansal et al.: U[delta * v, v], v = n - 1


def test_sampling_is_uniform_over_the_candidates_and_never_older():
    pool = OpponentPool(delta=0.5, seed=3)
    for i in range(9):
        pool.add(1, _state(i), 10 * i)
    draws = [pool.sample(1)[0] for _ in range(4000)]
    assert set(draws) == {40, 50, 60, 70, 80}
    counts = torch.tensor([draws.count(v) for v in (40, 50, 60, 70, 80)], dtype=torch.float)
    assert float((counts / 4000 - 0.2).abs().max()) < 0.03
    zero = OpponentPool(delta=0.0)
    for i in range(4):
        zero.add(0, _state(i), i)
    assert list(zero.candidates(0)) == [0, 1, 2, 3]  # negative control: delta 0 keeps the oldest


def test_add_copies_and_empty_side_and_bad_delta_raise():
    pool = OpponentPool()
    weights = _state(1.0)
    pool.add(0, weights, 0)
    weights["w"].add_(5.0)
    assert float(pool.sample(0)[1]["w"][0]) == 1.0
    with pytest.raises(ValueError, match="side 1 has no snapshot"):
        pool.sample(1)
    with pytest.raises(ValueError, match="delta"):
        OpponentPool(delta=1.0)


def test_state_dict_round_trip_through_a_checkpoint_draws_the_same(tmp_path):
    pool = OpponentPool(delta=0.5, seed=7)
    for i in range(6):
        pool.add(0, _state(i), i)
        pool.add(1, _state(-i), i)
    pool.sample(0)
    save_checkpoint(tmp_path / "p.pt", {"pool": pool.state_dict()})
    restored = OpponentPool(delta=0.1, seed=0)
    restored.load_state_dict(load_checkpoint(tmp_path / "p.pt")["pool"])
    assert restored.delta == 0.5
    for side in (0, 1, 0, 1):
        a, b = pool.sample(side), restored.sample(side)
        assert a[0] == b[0] and torch.equal(a[1]["w"], b[1]["w"])


class _Tag(TensorDictModuleBase):
    """Writes its tag as the action and the attribute action (identifies who acted where)."""

    in_keys = [keys.NODE_SCALARS]
    out_keys = [keys.ACTION, keys.ATTRIBUTE_ACTION]

    def __init__(self, tag: float) -> None:
        super().__init__()
        self.tag = tag

    def forward(self, td):
        n = td.get(keys.NODE_SCALARS).shape[:-1]
        td.set(keys.ACTION, torch.full((*n, 3), self.tag))
        td.set(keys.ATTRIBUTE_ACTION, torch.full((*n, 5), self.tag))
        return td


def _group(b: int, n: int = 4) -> TensorDict:
    group = TensorDict({keys.NODE_SCALARS: torch.zeros(b, 2, n, 3)}, batch_size=[b, 2])
    return TensorDict({keys.AGENTS: group}, batch_size=[b])


def test_policy_routes_learners_and_opponents_by_halves():
    policy = SelfPlayPolicy([_Tag(1.0), _Tag(2.0)], [_Tag(-1.0), _Tag(-2.0)], evolves=[True, True])
    out = policy(_group(4))
    action = out[keys.AGENT_ACTION][:, :, 0, 0]
    # scenes 0-1: learner 0 vs past side 1; scenes 2-3: past side 0 vs learner 1
    assert action.tolist() == [[1.0, -2.0], [1.0, -2.0], [-1.0, 2.0], [-1.0, 2.0]]
    fixed = SelfPlayPolicy([_Tag(1.0), _Tag(2.0)], [_Tag(-1.0), _Tag(-2.0)], evolves=[True, False])
    attribute = fixed(_group(4))[keys.AGENT_ATTRIBUTE_ACTION][:, :, 0, 0]
    assert attribute.tolist() == [[1.0, 0.0], [1.0, 0.0], [-1.0, 0.0], [-1.0, 0.0]]  # side 1 keeps the template
    with pytest.raises(ValueError, match="B even"):
        policy(_group(3))


def test_side_batch_is_the_learner_slot_of_its_half():
    b, t = 4, 3
    value = torch.arange(b * t * 2, dtype=torch.float).reshape(b, t, 2, 1)
    agents = TensorDict({keys.STATE_VALUE: value}, batch_size=[b, t, 2])
    nxt = TensorDict({keys.AGENTS: TensorDict({keys.REWARD: value + 0.5}, batch_size=[b, t, 2])}, batch_size=[b, t])
    batch = TensorDict({keys.AGENTS: agents, "next": nxt}, batch_size=[b, t])
    for side in (0, 1):
        td = side_batch(batch, side)
        rows = learner_rows(b, side)
        assert td.batch_size == (2, t)
        torch.testing.assert_close(td[keys.STATE_VALUE], value[rows, :, side])
        torch.testing.assert_close(td["next", keys.REWARD], value[rows, :, side] + 0.5)
    assert learner_rows(6, 0) == slice(0, 3) and learner_rows(6, 1) == slice(3, 6)


def test_control_only_and_side_metrics():
    stage = torch.tensor([int(Stage.ATTRIBUTE), int(Stage.CONTROL), int(Stage.CONTROL)])
    flat = TensorDict({keys.STAGE: stage, "x": torch.arange(3)}, batch_size=[3])
    assert control_only(flat)["x"].tolist() == [1, 2]
    done = torch.tensor([[False, True, False], [False, False, False]]).unsqueeze(-1)
    outcome = torch.tensor([[0, int(Outcome.WIN), 0], [0, 0, 0]]).unsqueeze(-1)
    reward = torch.tensor([[1.0, 10.0, 100.0], [5.0, 5.0, 5.0]]).unsqueeze(-1)
    nxt = TensorDict({keys.DONE: done, keys.REWARD: reward, keys.OUTCOME[1:]: outcome}, batch_size=[2, 3])
    m = side_metrics(TensorDict({"next": nxt}, batch_size=[2, 3]))
    assert m == {"episodes": 1.0, "return": 11.0, "win_rate": 1.0, "lose_rate": 0.0, "draw_rate": 0.0}


def test_policy_on_a_real_env_each_side_acts_with_its_own_weights():
    torch.manual_seed(0)
    base = AntsSumo(batch_size=[4], max_nodes=14, max_control_steps=4, seed=0, num_threads=1)  # the 13-node ant
    env = TransformedEnv(base, SumoAttributeStage())
    dims = base.graph_dims()
    learners = [make_actor(method="equievo", attribute_dim=5, **dims) for _ in range(2)]
    opponents = [copy.deepcopy(a) for a in learners]
    with torch.no_grad():
        for p in opponents[1].parameters():
            p.add_(0.3)
    policy = SelfPlayPolicy(learners, opponents, [True, True])
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    with set_exploration_type(ExplorationType.DETERMINISTIC):
        td = env.rollout(3, policy)
        group = td[keys.AGENTS]
        for rows, slot, module in (
            (slice(0, 2), 0, learners[0]),
            (slice(0, 2), 1, opponents[1]),
            (slice(2, 4), 0, opponents[0]),
            (slice(2, 4), 1, learners[1]),
        ):
            ref = module(group[rows, :, slot].reshape(-1).clone())
            acted = group[rows, :, slot].reshape(-1)[keys.ACTION]
            torch.testing.assert_close(acted, ref[keys.ACTION], rtol=1e-5, atol=1e-5)  # float32, other batch size
        # negative control: the perturbed opponent does not act like side 1's learner
        other = learners[1](group[0:2, :, 1].reshape(-1).clone())
        assert not torch.allclose(other[keys.ACTION], group[0:2, :, 1].reshape(-1)[keys.ACTION])
    env.close()


def test_a_non_evolving_side_keeps_the_template_body_in_an_evolving_arena():
    torch.manual_seed(0)
    base = AntsSumo(batch_size=[4], max_nodes=14, max_control_steps=4, seed=0, num_threads=1)  # the 13-node ant
    env = TransformedEnv(base, SumoAttributeStage())
    dims = base.graph_dims()
    learners = [
        make_actor(method="equievo", attribute_dim=5, **dims),
        make_actor(method="plain", attribute_dim=5, **dims),
    ]
    with torch.no_grad():  # a wide attribute distribution, so an unzeroed action would visibly edit the body
        for actor in learners:
            actor.attribute_log_std.fill_(0.0)
    opponents = [copy.deepcopy(a) for a in learners]
    radius_key = (keys.AGENTS, *keys.RADIUS)
    for evolves, side1_changes in (([True, False], False), ([True, True], True)):  # the second: negative control
        td = env.reset()
        template = td[radius_key].clone()
        out = env.step(SelfPlayPolicy(learners, opponents, evolves)(td))
        after = out["next", radius_key]
        assert not torch.allclose(after[:, 0], template[:, 0])  # side 0 evolves in every scene
        assert torch.allclose(after[:, 1], template[:, 1]) != side1_changes
    env.close()


@pytest.mark.parametrize("design", [False, True])
def test_one_opponent_snapshot_per_episode_from_the_pool(design):
    """selfplay.opponent_draw=episode (the code): each scene's episode draws its own opponent snapshot on its
    first step (the design step, or control step 0) and keeps it to its end; the next episode draws again."""
    from tensordict.nn import InteractionType, set_interaction_type

    from equievo.envs import AntsSumo
    from equievo.modules.factories import make_actor

    torch.manual_seed(0)
    base = AntsSumo(batch_size=[16], max_nodes=14, max_control_steps=3, seed=0, num_threads=1)
    env = TransformedEnv(base, SumoAttributeStage()) if design else base
    dims = base.graph_dims()
    a_dim = 5 if design else 0
    learners = [make_actor(method="plain", attribute_dim=a_dim, **dims) for _ in range(2)]
    pool = OpponentPool(delta=0.0, seed=3)
    biases = (0.1, 0.3, 0.5, 0.7)
    for k in range(2):
        for i, bias in enumerate(biases):  # snapshot i: every control mean = bias
            snapshot = copy.deepcopy(learners[k])
            with torch.no_grad():
                snapshot.networks.mlp[-1].weight.zero_()
                snapshot.networks.mlp[-1].bias.fill_(bias)
            pool.add(k, snapshot.state_dict(), i)
    opponents = [copy.deepcopy(a) for a in learners]
    policy = SelfPlayPolicy(learners, opponents, [False, False], pool=pool)

    drawn = []
    for _ in range(2):
        td = env.reset()
        assigned = None
        for t in range(3 + design):
            with set_interaction_type(InteractionType.DETERMINISTIC):
                out = policy(td.clone())
            if assigned is None:
                assigned = policy.assigned[1].clone()
            assert torch.equal(policy.assigned[1], assigned), f"redrawn inside the episode at step {t}"
            if td[keys.AGENT_STAGE][0, 1] == int(Stage.CONTROL):  # side 1's opponents act with their snapshots
                means = out[keys.AGENT_ACTION][:8, 1, 2, 0]
                torch.testing.assert_close(means, torch.tensor([biases[i] for i in assigned.tolist()]))
            td = env.step(out)["next"]
        drawn.append(assigned)
    assert len(set(drawn[0].tolist())) >= 2  # scenes of one batch play different snapshots
    assert not torch.equal(drawn[0], drawn[1])  # a new episode draws again
    assert policy.opponent_iterations(1) == pytest.approx(sum(pool.iterations[1][i] for i in drawn[1].tolist()) / 8)
    env.close()
