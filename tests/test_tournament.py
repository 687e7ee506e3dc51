"""equievo.tournament: players, the results table, the heat-map and the zero-design wrapper."""

from __future__ import annotations

import json

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModuleBase

from equievo import keys
from equievo.tournament import (
    Player,
    ZeroAttributeAction,
    fixed_design,
    markdown_table,
    parse_player,
    run_tournament,
    write_results,
)


class _Attr(TensorDictModuleBase):
    in_keys = [keys.NODE_SCALARS]
    out_keys = [keys.ACTION, keys.ATTRIBUTE_ACTION]

    def forward(self, td):
        n = td.get(keys.NODE_SCALARS).shape[:-1]
        td.set(keys.ACTION, torch.zeros(*n, 3))
        td.set(keys.ATTRIBUTE_ACTION, torch.ones(*n, 5))
        return td


def test_parse_player():
    assert parse_player("runs/a/last.pt") == ("runs/a/last.pt", 0)
    assert parse_player("runs/a/last.pt:1") == ("runs/a/last.pt", 1)
    assert parse_player("runs/a/last.pt:0") == ("runs/a/last.pt", 0)


def test_fixed_design_zeroes_only_non_evolving_players():
    td = TensorDict({keys.NODE_SCALARS: torch.zeros(2, 4, 3)}, batch_size=[2])
    actor = _Attr()
    assert fixed_design(actor, True) is actor
    wrapped = fixed_design(actor, False)
    assert isinstance(wrapped, ZeroAttributeAction)
    assert float(wrapped(td.clone())[keys.ATTRIBUTE_ACTION].abs().max()) == 0.0
    assert float(actor(td.clone())[keys.ATTRIBUTE_ACTION].min()) == 1.0  # negative control


def _result():
    return {
        "players": ["a", "b"],
        "episodes": 4,
        "win_rate": [[0.25, 0.5], [0.0, 0.5]],
        "lose_rate": [[0.25, 0.25], [0.75, 0.25]],
        "draw_rate": [[0.5, 0.25], [0.25, 0.25]],
        "length_mean": [[10.0, 12.0], [8.0, 9.0]],
    }


def test_write_results_json_markdown_png(tmp_path):
    paths = write_results(_result(), tmp_path / "t")
    assert json.loads(paths["json"].read_text()) == _result()
    assert paths["png"].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    table = markdown_table(_result())
    assert "| a | 0.25 / 0.25 / 0.50 | 0.50 / 0.25 / 0.25 |" in table
    assert "| b | 0.00 / 0.75 / 0.25 | 0.50 / 0.25 / 0.25 |" in table
    assert "over 4 episodes per cell" in table
    assert "over 1 episode per cell" in markdown_table({**_result(), "episodes": 1})


def test_run_tournament_plays_every_ordered_pair(monkeypatch):
    calls = []

    class Env:
        def close(self):
            calls.append("closed")

    def fake_play(env, a, b, episodes):
        tags = (getattr(a, "module", a).tag, getattr(b, "module", b).tag)
        calls.append((*tags, isinstance(a, ZeroAttributeAction), isinstance(b, ZeroAttributeAction)))
        return {"win_rate": 1.0, "lose_rate": 0.0, "draw_rate": 0.0, "length_mean": 3.0}

    monkeypatch.setattr("equievo.tournament.play_matches", fake_play)

    def actor(tag):
        module = _Attr()
        module.tag = tag
        return module

    players = [Player("e", actor("e"), "equievo", True, {}), Player("p", actor("p"), "plain", False, {})]
    seen = []
    result = run_tournament(players, lambda evolve: seen.append(evolve) or Env(), episodes=3)
    assert seen == [True] and calls[-1] == "closed"
    pairs = [c[:2] for c in calls[:-1]]
    assert pairs == [("e", "e"), ("e", "p"), ("p", "e"), ("p", "p")]
    assert [c[2:] for c in calls[:-1]] == [(False, False), (False, True), (True, False), (True, True)]
    assert result["win_rate"] == [[1.0, 1.0], [1.0, 1.0]] and result["episodes"] == 3
