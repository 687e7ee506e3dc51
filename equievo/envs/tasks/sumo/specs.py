"""The specs of Ants Sumo (docs/design.md §6): TorchRL's multi-agent layout over ``keys.AGENTS``.

Every per-agent entry is a single-agent entry of ``equievo.envs.tasks.specs`` with batch
``[B, 2]`` under the ``"agents"`` group, with Sumo's graph widths (``SUMO_NUM_SCALARS``,
``SUMO_NUM_VECTORS``), the opponent's velocity beside gravity and goal, and the outcome
among the episode counters; the arena radius is at the root ``[B, 1]``, and the done
flags are at both levels. The state spec lists what the step input carries back: the
episode's step count and the arena radius.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torchrl.data import Composite, Unbounded

from equievo import keys
from equievo.envs.tasks.specs import agent_observation_spec, control_specs
from equievo.envs.tasks.sumo.arena import NUM_AGENTS
from equievo.envs.tasks.sumo.observation import SUMO_NUM_SCALARS, SUMO_NUM_VECTORS


def sumo_specs(b: int, n: int, reward_terms: Sequence[str]) -> dict[str, Composite]:
    """The specs of an Ants Sumo env with ``b`` scenes of two agents with ``n`` padded nodes.

    Returns:
        ``{"observation", "action", "reward", "done", "state"}`` composites of shape ``[b]``.
    """
    shape = (b, NUM_AGENTS)
    agents = agent_observation_spec(
        shape,
        n,
        reward_terms,
        num_scalars=SUMO_NUM_SCALARS,
        num_vectors=SUMO_NUM_VECTORS,
        world_vectors=(keys.GRAVITY, keys.GOAL, keys.OPPONENT_VELOCITY[1:]),
        counters=(keys.CONTROL_STEPS, keys.END_REASON, keys.OUTCOME[1:]),
    )
    obs = Composite(shape=(b,))
    obs[keys.AGENTS] = agents
    obs[keys.ARENA_RADIUS] = Unbounded(shape=(b, 1), dtype=torch.float32)
    per_agent = control_specs(shape, n)
    done = control_specs((b,), n)["done"]
    done[keys.AGENTS] = per_agent["done"]
    carried = Composite({keys.CONTROL_STEPS: agents[keys.CONTROL_STEPS].clone()}, shape=shape)
    state = Composite({keys.AGENTS: carried}, shape=(b,))
    state[keys.ARENA_RADIUS] = obs[keys.ARENA_RADIUS].clone()
    return {
        "observation": obs,
        "action": Composite({keys.AGENTS: per_agent["action"]}, shape=(b,)),
        "reward": Composite({keys.AGENTS: per_agent["reward"]}, shape=(b,)),
        "done": done,
        "state": state,
    }


__all__ = ["sumo_specs"]
