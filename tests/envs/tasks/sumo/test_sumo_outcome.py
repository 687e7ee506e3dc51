"""Sumo outcome logic and reward terms as pure functions: truth table, weights, O_g(3) invariance."""

import itertools
import math

import pytest
import torch

from equievo.envs.tasks.sumo.outcome import (
    Outcome,
    SumoRewardWeights,
    combine_terms,
    competevo_dense_weight,
    decide,
    dense_terms,
    is_out,
    sparse_terms,
)
from equievo.testing import random_og3_element, rotate

W, L, D, R = Outcome.WIN, Outcome.LOSS, Outcome.DRAW, Outcome.RUNNING


@pytest.mark.parametrize(
    "out0,out1,time_up,expected",
    [
        (False, False, False, (R, R)),
        (False, False, True, (D, D)),  # time limit
        (True, False, False, (L, W)),
        (False, True, False, (W, L)),
        (True, True, False, (D, D)),  # simultaneous loss: a draw, never two wins
        (True, False, True, (L, W)),  # a loss in the last step is still a loss
        (True, True, True, (D, D)),
    ],
)
def test_decide_truth_table(out0, out1, time_up, expected):
    result = decide(torch.tensor([[out0, out1]]), torch.tensor([time_up]))
    assert result.tolist() == [[int(e) for e in expected]]


def test_never_a_double_win_and_sparse_terms_follow_the_outcome():
    cases = list(itertools.product([False, True], repeat=3))
    out = torch.tensor([[a, b] for a, b, _ in cases])
    time_up = torch.tensor([t for _, _, t in cases])
    outcome = decide(out, time_up)
    assert not bool((outcome == int(W)).all(-1).any())
    assert bool(((outcome == int(W)).sum(-1) == (outcome == int(L)).sum(-1)).all())  # a win needs a loser
    terms = sparse_terms(outcome, SumoRewardWeights())
    total = terms["win"] + terms["lose"] + terms["draw"]
    assert set(total.flatten().tolist()) <= {0.0, 2000.0, -2000.0, -1000.0}
    assert bool((total.sum(-1)[(outcome == int(W)).any(-1)] == 0).all())  # zero-sum when decided


def test_is_out_ring_and_fall():
    root = torch.tensor([[[2.9, 0.0, 1.0], [0.0, 3.1, 1.0]], [[0.0, 0.0, 0.79], [0.0, 0.0, 0.7899]]])
    out = is_out(root, torch.tensor([3.0, 3.0]), 0.5, 0.29)
    assert out.tolist() == [[False, True], [False, True]]


def test_dense_terms_by_hand():
    root = torch.tensor([[[1.0, 0.0, 1.0], [-2.0, 0.0, 1.0]]])
    velocity = torch.tensor([[[-0.5, 0.3, 0.2], [-1.0, 0.0, 0.0]]])
    action = torch.zeros(1, 2, 4, 3)
    action[0, 0, 0, 0] = 0.5
    terms = dense_terms(root, velocity, action, SumoRewardWeights())
    assert terms["control"].tolist() == [[pytest.approx(-0.025), 0.0]]
    assert terms["push"].tolist() == [[pytest.approx(-10 * math.exp(-2.0)), pytest.approx(-10 * math.exp(-1.0))]]
    assert terms["move"].tolist() == [[pytest.approx(5.0), 0.0]]  # agent 1 runs away: clipped at 0
    assert terms["survive"].tolist() == [[2.0, 2.0]]


@pytest.mark.parametrize("reflect", [False, True])
def test_dense_terms_invariant_under_og3_about_the_centre(reflect):
    g = torch.Generator().manual_seed(0)
    root = torch.randn(64, 2, 3, generator=g, dtype=torch.float64)
    velocity = torch.randn(64, 2, 3, generator=g, dtype=torch.float64)
    action = torch.rand(64, 2, 5, 3, generator=g, dtype=torch.float64)
    rot, shift = random_og3_element(g, torch.float64, reflect=reflect)
    weights = SumoRewardWeights()
    a = dense_terms(root, velocity, action, weights)
    b = dense_terms(rotate(root, rot, -1), rotate(velocity, rot, -1), action, weights)
    for name in a:
        torch.testing.assert_close(a[name], b[name], atol=1e-5, rtol=1e-5)
    # negative control: the centre is special, a horizontal translation is not a symmetry
    c = dense_terms(root + shift, velocity, action, weights)
    assert (a["push"] - c["push"]).abs().max() > 1e-2


def test_combine_terms_and_annealing():
    terms = {
        name: torch.tensor([float(i + 1)])
        for i, name in enumerate(["win", "lose", "draw", "control", "push", "move", "survive"])
    }
    assert combine_terms(terms).item() == 28.0
    assert combine_terms(terms, 0.25).item() == pytest.approx(0.25 * 22 + 0.75 * 6)
    assert competevo_dense_weight(0) == 1.0 and competevo_dense_weight(250) == 0.75
    assert competevo_dense_weight(1000) == 0.0 and competevo_dense_weight(5000) == 0.0
    with pytest.raises(ValueError):
        SumoRewardWeights(win_reward=float("nan"))
