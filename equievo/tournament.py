"""Cross-checkpoint Ants Sumo tournaments: players from checkpoints, a results table and a heat-map.

A *player* is one side's actor from a ``examples/train_sumo.py`` checkpoint
(``path`` for side 0, ``path:1`` for side 1), with that side's method. Every ordered pair
``(row, column)`` plays ``episodes`` matches with mean actions (``play_matches``: the
row player is agent 0); the table holds the row player's win / lose / draw rates. The
start layout is rotation invariant and random, so the agent slot favours no one; a
checkpoint against itself is the diagonal (expected near symmetric: win ~ lose).

A player whose method does not evolve, in an arena with a design stage, acts through
:func:`fixed_design`: its attribute action is zero (the template body, CompetEvo's
scaling form).
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import nn

from equievo import keys
from equievo.matches import play_matches
from equievo.policy_loading import load_policy
from equievo.utils.checkpoint import load_checkpoint

logger = logging.getLogger(__name__)

RATES: tuple[str, ...] = ("win_rate", "lose_rate", "draw_rate")


class ZeroAttributeAction(TensorDictModuleBase):
    """Runs a single-agent actor and sets its attribute action to zero (a non-evolving player).

    Args:
        module: the actor.
    """

    def __init__(self, module: nn.Module) -> None:
        super().__init__()
        self.module = module
        self.in_keys = list(getattr(module, "in_keys", []))
        self.out_keys = list(getattr(module, "out_keys", []))

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        """The module's outputs with ``keys.ATTRIBUTE_ACTION`` zeroed."""
        td = self.module(td)
        if keys.ATTRIBUTE_ACTION in td.keys(True, True):
            td.set(keys.ATTRIBUTE_ACTION, torch.zeros_like(td.get(keys.ATTRIBUTE_ACTION)))
        return td


def fixed_design(actor: nn.Module, evolves: bool) -> nn.Module:
    """``actor`` itself when its method evolves, else :class:`ZeroAttributeAction` around it."""
    return actor if evolves else ZeroAttributeAction(actor)


@dataclass
class Player:
    """One side of one checkpoint.

    Attributes:
        name: a label for tables (``<run>@<iteration>:<side>/<method>``).
        actor: the side's actor (eval mode).
        method: the side's method name.
        evolves: whether the method evolves.
        config: the checkpoint's config dict.
    """

    name: str
    actor: nn.Module
    method: str
    evolves: bool
    config: dict


def parse_player(spec: str) -> tuple[str, int]:
    """``"path"`` -> ``(path, 0)``; ``"path:0"`` / ``"path:1"`` -> that side."""
    path, sep, side = spec.rpartition(":")
    if sep and side in ("0", "1"):
        return path, int(side)
    return spec, 0


def load_player(spec: str, dims: Mapping[str, int] | None = None) -> Player:
    """Loads one side's actor from a sumo checkpoint (:func:`equievo.load_policy`: the
    networks of the checkpoint's config, in eval mode on the CPU).

    Args:
        spec: ``path`` or ``path:side``.
        dims: one agent's graph sizes (:data:`equievo.policy_loading.GRAPH_DIMS`); default
            from a one-scene arena of the checkpoint's task.

    Raises:
        KeyError: the checkpoint is not a two-sided sumo checkpoint (no ``"actors"``).
    """
    path, side = parse_player(spec)
    ckpt = load_checkpoint(path)
    if "actors" not in ckpt:
        raise KeyError(f"{path}: expected a train_sumo checkpoint with key 'actors', got keys {sorted(ckpt)}")
    method = ckpt["methods"][side]
    policy = load_policy(ckpt, dims=dims)
    actor, evolves = policy.actors[side], policy.methods[side].evolve
    run = ckpt["config"]["logging"]["exp_name"] or Path(path).parent.parent.name
    name = f"{run}@{ckpt['iteration']}:{side}/{method}"
    return Player(name=name, actor=actor, method=method, evolves=evolves, config=ckpt["config"])


def run_tournament(players: Sequence[Player], make_env: Callable[[bool], object], episodes: int) -> dict:
    """Every player against every player (ordered pairs, the diagonal included).

    Args:
        players: the players.
        make_env: ``evolve -> env`` (an ``AntsSumo``, with the design stage when
            ``evolve``); called once, with ``evolve`` true when any player evolves.
        episodes: matches per ordered pair.

    Returns:
        ``{"players": names, "episodes": n, "win_rate": [[...]], "lose_rate": ...,
        "draw_rate": ..., "length_mean": ...}``: matrices indexed ``[row][column]``, rates of
        the row player (agent 0).
    """
    evolve = any(p.evolves for p in players)
    env = make_env(evolve)
    n = len(players)
    table = {name: [[0.0] * n for _ in range(n)] for name in (*RATES, "length_mean")}
    try:
        for i, a in enumerate(players):
            for j, b in enumerate(players):
                result = play_matches(
                    env,
                    fixed_design(a.actor, a.evolves or not evolve),
                    fixed_design(b.actor, b.evolves or not evolve),
                    episodes,
                )
                for name in table:
                    table[name][i][j] = result[name]
                logger.info(
                    "%s vs %s: win %.2f lose %.2f draw %.2f",
                    a.name,
                    b.name,
                    result["win_rate"],
                    result["lose_rate"],
                    result["draw_rate"],
                )
    finally:
        env.close()
    return {"players": [p.name for p in players], "episodes": int(episodes), **table}


def _episodes(result: Mapping) -> str:
    """``"1 episode"``, ``"10 episodes"``: the matches per cell of a tournament result."""
    n = result["episodes"]
    return f"{n} episode" + ("" if n == 1 else "s")


def markdown_table(result: Mapping) -> str:
    """The row player's ``win / lose / draw`` per cell as a markdown table."""
    names = result["players"]
    lines = [f"Row player's win / lose / draw over {_episodes(result)} per cell (mean actions).", ""]
    lines.append("| row \\ column | " + " | ".join(names) + " |")
    lines.append("|---" * (len(names) + 1) + "|")
    for i, name in enumerate(names):
        cells = [" / ".join(f"{result[r][i][j]:.2f}" for r in RATES) for j in range(len(names))]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def heatmap(result: Mapping, path: str | Path) -> Path:
    """Writes the row player's win rate minus lose rate as a heat-map PNG (matplotlib, Agg)."""
    # Here, not at the module's top: the headless backend is chosen just before pyplot is first
    # imported, and only when a heat-map is drawn (importing equievo.tournament changes no backend).
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = result["players"]
    score = torch.tensor(result["win_rate"]) - torch.tensor(result["lose_rate"])
    size = 2.0 + 1.3 * len(names)
    label = 0.07 * max(len(name) for name in names)  # inches of the longest tick label
    fig, ax = plt.subplots(figsize=(size + label + 1.5, size + label))
    image = ax.imshow(score.numpy(), cmap="RdBu", vmin=-1, vmax=1)
    ax.set_xticks(range(len(names)), names, rotation=45, ha="right", fontsize=7)
    ax.set_yticks(range(len(names)), names, fontsize=7)
    ax.set_xlabel("column player (agent 1)")
    ax.set_ylabel("row player (agent 0)")
    for i in range(len(names)):
        for j in range(len(names)):
            win, lose, draw = (result[r][i][j] for r in RATES)
            ax.text(j, i, f"{win:.2f}/{lose:.2f}/{draw:.2f}", ha="center", va="center", fontsize=7)
    fig.colorbar(image, ax=ax, label="win rate - lose rate (row)")
    ax.set_title(f"Ants Sumo: row's win/lose/draw, {_episodes(result)} per cell", fontsize=9)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def write_results(result: Mapping, out_dir: str | Path) -> dict[str, Path]:
    """Writes ``tournament.json``, ``tournament.md`` and ``tournament.png`` into ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"json": out / "tournament.json", "markdown": out / "tournament.md"}
    paths["json"].write_text(json.dumps(result, indent=2))
    paths["markdown"].write_text(markdown_table(result))
    paths["png"] = heatmap(result, out / "tournament.png")
    return paths


__all__ = [
    "Player",
    "RATES",
    "ZeroAttributeAction",
    "fixed_design",
    "heatmap",
    "load_player",
    "markdown_table",
    "parse_player",
    "run_tournament",
    "write_results",
]
