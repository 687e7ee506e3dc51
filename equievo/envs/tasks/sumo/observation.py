"""The per-agent graph observation of Ants Sumo (docs/design.md §6), built for a whole batch.

Each agent sees its own body graph as in Ant Navigation (``graph_observation``, 26
scalars and 9 vector channels) with the opponent's root as the target (channel
``target`` = opponent root minus node, ``GOAL`` = opponent root minus own root), plus:

* scalar 26: the arena radius;
* vector channel 9 ``arena_centre``: the arena top's centre minus the node;
* vector channel 10 ``opponent_velocity``: the opponent root's world velocity (also
  returned alone as ``OPPONENT_VELOCITY``).

Every vector is a world-frame difference or velocity and the only fixed point used, the
arena centre, lies on the scene's symmetry axis, so rotating the scene about that axis
rotates every vector and leaves every scalar unchanged. In design steps (``rest``) the
agents are observed in their rest pose and every task entry (opponent, centre, radius)
is zero.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

from equievo import keys
from equievo.channels import NUM_SCALARS, NUM_VECTORS, VECTOR_CHANNEL_NAMES
from equievo.envs.morphology.observation import BodyState, graph_observation, rest_pose_state
from equievo.envs.morphology.tree import JOINT_MASK_KEY, NODE_MASK_KEY
from equievo.envs.tasks.sumo.arena import NUM_AGENTS
from equievo.keys import leaf

SUMO_NUM_SCALARS = NUM_SCALARS + 1
"""Per-node scalars: the navigation layout plus the arena radius (last column)."""
SUMO_NUM_VECTORS = NUM_VECTORS + 2
"""Per-node vector channels: the navigation layout plus ``arena_centre`` and ``opponent_velocity``."""
SUMO_VECTOR_CHANNEL_NAMES: tuple[str, ...] = VECTOR_CHANNEL_NAMES + ("arena_centre", "opponent_velocity")


def _opponent(x: torch.Tensor) -> torch.Tensor:
    """Swaps the two agents of every scene in a ``[B * 2, ...]`` tensor."""
    return x.view(-1, NUM_AGENTS, *x.shape[1:]).flip(1).reshape(x.shape)


def _pad(x: torch.Tensor, rows: int) -> torch.Tensor:
    """Pads dim 1 of ``x`` with zero rows up to ``rows``."""
    if x.shape[1] == rows:
        return x
    out = x.new_zeros(x.shape[0], rows, *x.shape[2:])
    out[:, : x.shape[1]] = x
    return out


def sumo_observation(
    state: BodyState,
    morphology: TensorDictBase,
    radius: torch.Tensor,
    centre: torch.Tensor,
    rest: torch.Tensor | None = None,
) -> dict[str, torch.Tensor]:
    """Builds both agents' observation entries (leaf names of ``keys.OBSERVATION``).

    The graph is computed on the first ``n`` node rows of ``state`` (``n <= N``, at least
    every real node: rows past them are padding) and padded back to ``N`` with zeros,
    which is what a full-width computation gives on padding rows (tested exactly).

    Args:
        state: ``[B * 2, n]`` per-node state (agent 0, 1 per scene; finite).
        morphology: ``[B, 2]`` morphology TensorDict (``N`` node rows).
        radius: ``[B]`` arena radius.
        centre: ``[3]`` world position of the arena top's centre.
        rest: ``[B]`` bool, scenes observed in their rest pose (design steps); ``None``: none.

    Returns:
        ``node_scalars`` ``[B, 2, N, 27]``, ``node_vectors`` ``[B, 2, N, 3, 11]``,
        ``node_positions`` ``[B, 2, N, 3]``, ``gravity``, ``goal``, ``opponent_velocity``
        ``[B, 2, 3]`` and ``actuator_mask`` ``[B, 2, N, 3]``.
    """
    b, agents, full = morphology.batch_size[0], NUM_AGENTS, morphology[NODE_MASK_KEY].shape[-1]
    n = state.position.shape[1]
    flat = morphology.reshape(b * agents)
    if n != full:
        flat = flat.apply(lambda x: x[:, :n])
    valid = None
    if rest is not None:
        rest_flat = rest.repeat_interleave(agents)
        state = state.where(~rest_flat, rest_pose_state(flat))
        valid = ~rest_flat
    graph = graph_observation(state, flat, _opponent(state.position[:, 0]), valid)
    node = flat[NODE_MASK_KEY].unsqueeze(-1).float()  # [2B, N, 1]
    if valid is not None:
        node = node * valid.view(-1, 1, 1).float()  # task entries vanish in design steps
    to_centre = (centre - state.position) * node
    opponent_velocity = _opponent(state.linear_velocity[:, 0]) * node[:, 0]
    vectors = torch.cat(
        [
            graph[leaf(keys.NODE_VECTORS)],
            to_centre.unsqueeze(-1),
            (opponent_velocity.unsqueeze(1) * node).unsqueeze(-1),
        ],
        dim=-1,
    )
    scalars = torch.cat(
        [graph[leaf(keys.NODE_SCALARS)], radius.repeat_interleave(agents).view(-1, 1, 1) * node], dim=-1
    )
    shape = (b, agents)
    return {
        leaf(keys.NODE_SCALARS): _pad(scalars, full).view(*shape, full, SUMO_NUM_SCALARS),
        leaf(keys.NODE_VECTORS): _pad(vectors, full).view(*shape, full, 3, SUMO_NUM_VECTORS),
        leaf(keys.NODE_POSITIONS): _pad(graph[leaf(keys.NODE_POSITIONS)], full).view(*shape, full, 3),
        leaf(keys.GRAVITY): torch.tensor([0.0, 0.0, -1.0]).expand(*shape, 3).clone(),
        leaf(keys.GOAL): graph[leaf(keys.GOAL)].view(*shape, 3),
        leaf(keys.OPPONENT_VELOCITY): opponent_velocity.view(*shape, 3),
        leaf(keys.ACTUATOR_MASK): morphology[JOINT_MASK_KEY].clone(),
    }


__all__ = ["SUMO_NUM_SCALARS", "SUMO_NUM_VECTORS", "SUMO_VECTOR_CHANNEL_NAMES", "sumo_observation"]
