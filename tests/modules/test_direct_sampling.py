"""The actor's direct sampling (``CoEvolutionActor.direct_sampling``) is tensordict's sampling, bitwise.

Without a graph and at random (the collector's call) the actor samples its three heads itself
instead of through tensordict's ``ProbabilisticTensorDictModule``; every key, value, key order and
the state of the random generator afterwards must equal tensordict's path, for every mix of
stages; every other call (deterministic, with a graph, aggregated log-probabilities, the switch
off) must take tensordict's path.
"""

from __future__ import annotations

import pytest
import torch
from module_helpers import N, build_actor, padded_graph
from tensordict.nn import set_composite_lp_aggregate
from torchrl.envs.utils import ExplorationType, set_exploration_type

from equievo.episode import Stage
from equievo.modules import heads


def _sample(actor, td, direct: bool, seed: int = 5):
    actor.direct_sampling = direct
    torch.manual_seed(seed)
    with torch.no_grad():
        out = actor(td.clone())
    return out, torch.get_rng_state()


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize("stage", [None, Stage.STRUCTURE, Stage.ATTRIBUTE, Stage.CONTROL])
@pytest.mark.parametrize("method", ["equievo", "evo"])
def test_direct_sampling_is_tensordicts_sampling(dtype, stage, method):
    actor = build_actor(method, dtype)
    td = padded_graph(9, 6, N, seed=1, stage=None if stage is None else int(stage), dtype=dtype)
    (fast, fast_rng), (slow, slow_rng) = _sample(actor, td, True), _sample(actor, td, False)
    assert list(fast.keys(True, True)) == list(slow.keys(True, True))
    for key in slow.keys(True, True):
        assert torch.equal(fast.get(key), slow.get(key)), key
    assert torch.equal(fast_rng, slow_rng)


def test_direct_sampling_draws_fresh_samples():
    actor = build_actor("equievo")
    td = padded_graph(9, 6, N, seed=1, stage=int(Stage.CONTROL))
    first, _ = _sample(actor, td, True, seed=1)
    second, _ = _sample(actor, td, True, seed=2)
    assert not torch.equal(first.get("action"), second.get("action"))


@pytest.mark.parametrize(
    "context",
    ["deterministic", "grad", "aggregate", "switched off"],
)
def test_other_calls_take_tensordicts_path(monkeypatch, context):
    actor = build_actor("equievo")
    td = padded_graph(5, 6, N, seed=0)
    built = []
    original = heads.stage_distribution
    monkeypatch.setattr(actor.module[1], "distribution_class", lambda **kw: built.append(1) or original(**kw))
    with torch.no_grad():
        actor(td.clone())
    assert not built  # the collector's call: direct
    if context == "deterministic":
        with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
            actor(td.clone())
    elif context == "grad":
        actor(td.clone())
    elif context == "aggregate":  # tensordict's path refuses the mode the actor was not built in: so must this call
        with set_composite_lp_aggregate(True), torch.no_grad(), pytest.raises(RuntimeError, match="executing module"):
            actor(td.clone())
        return
    else:
        actor.direct_sampling = False
        with torch.no_grad():
            actor(td.clone())
    assert built == [1]
