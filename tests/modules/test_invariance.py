"""O_g(3)-invariance of the actors and critics, and the negative controls."""

from __future__ import annotations

import pytest
import torch
from module_helpers import A, C, N, S, build_actor, build_critic, deterministic_outputs

from equievo import keys
from equievo.testing import assert_invariant, random_graph_batch, random_og3_element, rotation_x

EQUI_CASES = [("equi", None), ("equievo", None), ("evo", "goal"), ("evo", "heading"), ("equievo", "learned")]


def _graph(dtype, seed=7):
    return random_graph_batch(6, N, S, C, A, min_nodes=2, dtype=dtype, generator=torch.Generator().manual_seed(seed))


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize("method,frame", EQUI_CASES)
def test_actor_invariant(dtype, method, frame):
    actor = build_actor(method, dtype, frame=frame, heading_channel=2)
    td = _graph(dtype)
    for seed in (0, 1):
        rot, _ = random_og3_element(torch.Generator().manual_seed(seed), dtype, reflect=bool(seed))
        assert_invariant(deterministic_outputs(actor), td, rot)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize("method,frame", EQUI_CASES)
def test_critic_invariant(dtype, method, frame):
    critic = build_critic(method, dtype, frame=frame, heading_channel=2)
    td = _graph(dtype)
    for seed in (0, 1):
        rot, _ = random_og3_element(torch.Generator().manual_seed(seed), dtype, reflect=bool(seed))
        assert_invariant(lambda x: critic(x.clone()).get(keys.STATE_VALUE).detach(), td, rot)


@pytest.mark.parametrize("method", ["plain", "evo"])
def test_plain_changes_under_rotation(method):
    actor, critic = build_actor(method), build_critic(method)
    td = _graph(torch.float64)
    rot, _ = random_og3_element(torch.Generator().manual_seed(0), torch.float64)
    with pytest.raises(AssertionError, match="not invariant"):
        assert_invariant(deterministic_outputs(actor), td, rot)
    with pytest.raises(AssertionError, match="not invariant"):
        assert_invariant(lambda x: critic(x.clone()).get(keys.STATE_VALUE).detach(), td, rot)


def test_equivariant_policy_changes_under_tilt():
    """Subequivariance, not E(3): a rotation about a horizontal axis changes the policy."""
    actor, critic = build_actor("equievo"), build_critic("equievo")
    td = _graph(torch.float64)
    td.set(keys.STAGE, torch.full((6,), 2))
    tilt = rotation_x(0.6, torch.float64)
    with pytest.raises(AssertionError, match="not invariant"):
        assert_invariant(deterministic_outputs(actor), td, tilt)
    with pytest.raises(AssertionError, match="not invariant"):
        assert_invariant(lambda x: critic(x.clone()).get(keys.STATE_VALUE).detach(), td, tilt)


def test_ablation_switches_invariance():
    """EquiCritic: plain actor with equivariant critic; EquiActor: the reverse."""
    td = _graph(torch.float64)
    rot, _ = random_og3_element(torch.Generator().manual_seed(3), torch.float64)
    plain_actor = build_actor("equievo", equi_actor=False)
    with pytest.raises(AssertionError):
        assert_invariant(deterministic_outputs(plain_actor), td, rot)
    plain_critic = build_critic("equievo", equi_critic=False)
    with pytest.raises(AssertionError):
        assert_invariant(lambda x: plain_critic(x.clone()).get(keys.STATE_VALUE).detach(), td, rot)
    equi_actor = build_actor("evo", equi_actor=True)
    assert_invariant(deterministic_outputs(equi_actor), td, rot)


def test_jsmlp_actor_invariant():
    actor = build_actor("equievo", jsmlp=True)
    td = _graph(torch.float64)
    rot, _ = random_og3_element(torch.Generator().manual_seed(4), torch.float64, reflect=True)
    assert_invariant(deterministic_outputs(actor), td, rot)


def test_normalizer_keeps_invariance():
    actor = build_actor("equievo")
    td = _graph(torch.float64)
    actor.update_normalizer(_graph(torch.float64, seed=11))
    assert actor.normalizer.count > 0
    rot, _ = random_og3_element(torch.Generator().manual_seed(5), torch.float64, reflect=True)
    assert_invariant(deterministic_outputs(actor), td, rot)
