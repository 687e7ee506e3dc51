"""Two-player evaluation for multi-agent tasks (Ants Sumo): per-agent policies and match results.

``AgentPolicies`` turns single-agent modules (``CoEvolutionActor``, ``CoEvolutionCritic``
or any module that reads and writes the single-agent keys) into a module over TorchRL's
multi-agent layout: one shared module runs on the whole ``td[keys.AGENTS]`` group
(batch ``[B, M]``, which the equievo networks flatten), or one module per agent runs
on its own slice ``td[keys.AGENTS][:, m]`` and the results are stacked back.

``play_matches`` plays ``episodes`` sumo episodes between two policies with mean
actions (agent 0 = ``policy_a``; the env's start layout is rotation invariant and
random, so neither side is favoured) and returns ``policy_a``'s win / lose / draw rates;
``record_match`` renders one match to frames (``equievo.evaluation.save_video`` writes them).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import nn
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type, step_mdp

from equievo import keys
from equievo.envs.morphology.tree import Morphology
from equievo.envs.tasks.sumo.outcome import Outcome
from equievo.episode import Stage

logger = logging.getLogger(__name__)


class AgentPolicies(TensorDictModuleBase):
    """Applies single-agent modules to the ``"agents"`` group of a multi-agent TensorDict.

    Args:
        modules: one module shared by every agent, or one module per agent (in agent order).
        group_key: the group of per-agent entries.

    Raises:
        ValueError: no modules.
    """

    def __init__(self, modules: nn.Module | Sequence[nn.Module], group_key: str = keys.AGENTS) -> None:
        super().__init__()
        modules = [modules] if isinstance(modules, nn.Module) else list(modules)
        if not modules:
            raise ValueError("AgentPolicies argument 'modules': expected at least one module, got none")
        self.agent_modules = nn.ModuleList(modules)
        self.group_key = group_key
        self.in_keys = [(group_key, *(k if isinstance(k, tuple) else (k,))) for k in getattr(modules[0], "in_keys", [])]
        self.out_keys = [
            (group_key, *(k if isinstance(k, tuple) else (k,))) for k in getattr(modules[0], "out_keys", [])
        ]

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        """Runs the module(s) on ``td[group_key]`` and writes their outputs there."""
        group = td.get(self.group_key)
        if len(self.agent_modules) == 1:
            self.agent_modules[0](group)
            return td
        agents = group.batch_size[-1]
        if agents != len(self.agent_modules):
            raise ValueError(
                f"AgentPolicies: group {self.group_key!r} has {agents} agents (batch {list(group.batch_size)}), "
                f"expected {len(self.agent_modules)} (one per module)"
            )
        before = set(group.keys(True, True))
        outs = [module(group[:, m].clone()) for m, module in enumerate(self.agent_modules)]
        written = None
        for module, out in zip(self.agent_modules, outs, strict=True):
            present = set(out.keys(True, True))
            declared = {k for k in getattr(module, "out_keys", []) if k in present}
            mine = declared | (present - before)
            written = mine if written is None else written & mine
        for key in sorted(written, key=str):
            group.set(key, torch.stack([out.get(key) for out in outs], dim=1))
        return td


def match_step_limit(td: TensorDictBase, max_steps: int) -> int:
    """Env steps that a match started by ``td`` (a reset's output) can take at most.

    The design steps left (structure plus attribute, the largest over the batch and the
    agents), ``max_steps`` control steps, and one step to spare.

    Args:
        td: the reset output, with ``keys.AGENT_STRUCTURE_STEPS_LEFT`` and
            ``keys.AGENT_ATTRIBUTE_STEPS_LEFT`` ``[B, M]``.
        max_steps: the env's control steps before truncation.
    """
    design = td[keys.AGENT_STRUCTURE_STEPS_LEFT].max() + td[keys.AGENT_ATTRIBUTE_STEPS_LEFT].max()
    return int(design) + int(max_steps) + 1


@torch.no_grad()
def play_matches(
    env: EnvBase,
    policy_a: nn.Module,
    policy_b: nn.Module,
    episodes: int | None = None,
    *,
    deterministic: bool = True,
    max_steps: int | None = None,
) -> dict:
    """Plays sumo episodes between ``policy_a`` (agent 0) and ``policy_b`` (agent 1).

    Runs rounds of ``B`` episodes (the env's batch), the first episode of every scene
    per round, until ``episodes`` have finished.

    Args:
        env: an ``AntsSumo`` (possibly a ``TransformedEnv`` with design stages).
        policy_a: single-agent module for agent 0 (reads and writes the single-agent keys).
        policy_b: single-agent module for agent 1.
        episodes: number of episodes; ``None``: one round (``B``).
        deterministic: mean actions (``ExplorationType.DETERMINISTIC``).
        max_steps: step limit per round; ``None``: the design steps of the reset
            plus the env's ``max_control_steps`` plus one.

    Returns:
        A JSON-ready dict: ``episodes``, ``win_rate``, ``lose_rate``, ``draw_rate`` (of
        ``policy_a``), ``length_mean`` (control steps) and per-episode lists
        ``outcomes`` (``Outcome`` of agent 0), ``lengths``, ``radii`` and ``bodies``
        (per episode the two agents' bodies, ``[agent 0, agent 1]``, each a
        ``Morphology.to_dict``).
    """
    batch = env.batch_size[0]
    episodes = batch if episodes is None else int(episodes)
    if episodes < 1:
        raise ValueError(f"play_matches argument 'episodes': expected >= 1, got {episodes}")
    both = AgentPolicies([policy_a, policy_b])
    base = getattr(env, "base_env", env)
    mode = ExplorationType.DETERMINISTIC if deterministic else ExplorationType.RANDOM
    outcomes: list[int] = []
    lengths: list[int] = []
    radii: list[float] = []
    bodies: list[list[dict]] = []
    with set_exploration_type(mode):
        while len(outcomes) < episodes:
            td = env.reset()
            limit = max_steps if max_steps is not None else match_step_limit(td, base.max_control_steps)
            finished = torch.zeros(batch, dtype=torch.bool)
            result = torch.zeros(batch, dtype=torch.int64)
            length = torch.zeros(batch, dtype=torch.int64)
            radius = torch.zeros(batch)
            body: list[list[dict] | None] = [None] * batch
            for _ in range(limit):
                td = env.step(both(td))
                nxt = td[keys.NEXT]
                done = nxt[keys.DONE].reshape(batch) & ~finished
                result[done] = nxt[keys.OUTCOME][:, 0, 0][done]
                length[done] = nxt[keys.AGENT_CONTROL_STEPS][:, 0, 0][done]
                radius[done] = nxt[keys.ARENA_RADIUS][:, 0][done]
                for i in done.nonzero().flatten().tolist():
                    agents = nxt[keys.AGENT_MORPHOLOGY][i]
                    body[i] = [Morphology.from_tensordict(agents[k]).to_dict() for k in range(agents.batch_size[0])]
                finished |= done
                if bool(finished.all()):
                    break
                td = step_mdp(td)
            if not bool(finished.all()):
                logger.warning("play_matches: %d episodes did not end within %d steps", int((~finished).sum()), limit)
            take = min(episodes - len(outcomes), int(finished.sum()))
            if take == 0:
                break
            ids = finished.nonzero().squeeze(-1)[:take]
            outcomes += result[ids].tolist()
            lengths += length[ids].tolist()
            radii += radius[ids].tolist()
            bodies += [body[i] for i in ids.tolist()]
    n = len(outcomes)

    def rate(outcome: Outcome) -> float:
        return sum(o == int(outcome) for o in outcomes) / n if n else math.nan

    return {
        "episodes": n,
        "win_rate": rate(Outcome.WIN),
        "lose_rate": rate(Outcome.LOSS),
        "draw_rate": rate(Outcome.DRAW),
        "length_mean": sum(lengths) / n if n else math.nan,
        "outcomes": outcomes,
        "lengths": lengths,
        "radii": radii,
        "bodies": bodies,
    }


@torch.no_grad()
def record_match(
    env: EnvBase,
    policy_a: nn.Module,
    policy_b: nn.Module,
    *,
    index: int = 0,
    width: int = 320,
    height: int = 240,
    every: int = 2,
) -> tuple[list, dict]:
    """Renders scene ``index``'s first match between ``policy_a`` (agent 0) and ``policy_b`` with mean actions.

    Steps at most ``match_step_limit`` of the reset, the limit ``play_matches`` uses.

    Args:
        env: an ``AntsSumo`` (possibly transformed).
        policy_a: single-agent module for agent 0.
        policy_b: single-agent module for agent 1.
        index: which scene to film.
        width: frame width in pixels.
        height: frame height in pixels.
        every: render every ``every``-th control step.

    Returns:
        ``(frames, result)``: RGB frames (``uint8 [H, W, 3]``) and ``{"outcome": Outcome of
        agent 0, "length": control steps}``.
    """
    both = AgentPolicies([policy_a, policy_b])
    base = getattr(env, "base_env", env)
    frames = []
    td = env.reset()
    limit = match_step_limit(td, base.max_control_steps)
    result = {"outcome": int(Outcome.RUNNING), "length": 0}
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        for _ in range(limit):
            control = bool((td[keys.AGENT_STAGE][index] == int(Stage.CONTROL)).all())
            if control and result["length"] % every == 0:
                frames.append(base.render(index, width=width, height=height))
            td = env.step(both(td))
            result["length"] += int(control)
            nxt = td[keys.NEXT]
            if bool(nxt[keys.DONE][index]):
                result["outcome"] = int(nxt[keys.OUTCOME][index, 0, 0])
                frames.append(base.render(index, width=width, height=height))
                break
            td = step_mdp(td)
    return frames, result


__all__ = ["AgentPolicies", "match_step_limit", "play_matches", "record_match"]
