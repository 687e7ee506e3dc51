"""The specs of a single-agent task env (docs/design.md §1-§5).

``task_specs`` builds the observation, action, reward and done specs of a
``MorphologyTaskEnv`` with ``B`` scenes, ``N`` padded nodes and the task's reward terms;
``agent_observation_spec`` (its ``keys.MORPHOLOGY`` part ``morphology_spec``) and
``control_specs`` build them for any batch shape, so Ants Sumo's ``[B, 2]`` agents group
(``equievo.envs.tasks.sumo.specs``) has the same entries. The specs are fixed at
construction (collectors preallocate from them).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict.utils import NestedKey
from torchrl.data import Binary, Bounded, Categorical, Composite, Unbounded

from equievo import keys
from equievo.channels import NUM_SCALARS, NUM_VECTORS
from equievo.episode import Stage
from equievo.keys import leaf


def morphology_spec(b: int | Sequence[int], n: int) -> Composite:
    """The spec of the padded morphology leaves (``keys.MORPHOLOGY``).

    Args:
        b: the batch: ``B`` (one agent per scene) or a shape such as ``(B, M)`` (per agent).
        n: the padded node count ``N``.
    """
    f32 = torch.float32
    shape = (b,) if isinstance(b, int) else tuple(b)
    return Composite(
        {
            leaf(keys.NODE_MASK): Binary(n=n, shape=(*shape, n), dtype=torch.bool),
            leaf(keys.PARENT): Bounded(low=-1, high=n - 1, shape=(*shape, n), dtype=torch.int64),
            leaf(keys.DEPTH): Bounded(low=0, high=n - 1, shape=(*shape, n), dtype=torch.int64),
            leaf(keys.BONE): Unbounded(shape=(*shape, n, 3), dtype=f32),
            leaf(keys.RADIUS): Unbounded(shape=(*shape, n), dtype=f32),
            leaf(keys.JOINT_MASK): Binary(n=3, shape=(*shape, n, 3), dtype=torch.bool),
            leaf(keys.JOINT_AXIS): Unbounded(shape=(*shape, n, 3, 3), dtype=f32),
            leaf(keys.JOINT_RANGE): Unbounded(shape=(*shape, n, 3, 2), dtype=f32),
            leaf(keys.GEAR): Unbounded(shape=(*shape, n, 3), dtype=f32),
        },
        shape=shape,
    )


def agent_observation_spec(
    shape: Sequence[int],
    n: int,
    reward_terms: Sequence[str],
    *,
    num_scalars: int = NUM_SCALARS,
    num_vectors: int = NUM_VECTORS,
    world_vectors: Sequence[NestedKey] = (keys.GRAVITY, keys.GOAL),
    counters: Sequence[NestedKey] = (keys.GOALS_REACHED, keys.CONTROL_STEPS, keys.END_REASON),
) -> Composite:
    """The observation spec of one agent per batch entry: morphology, graph, design and episode entries.

    Args:
        shape: the batch, ``(B,)`` or ``(B, M)`` (per agent).
        n: the padded node count ``N``.
        reward_terms: the task's reward terms (``(keys.REWARD_TERMS, name)`` each).
        num_scalars: per-node scalars ``S`` of ``keys.NODE_SCALARS``.
        num_vectors: vector channels ``C`` of ``keys.NODE_VECTORS``.
        world_vectors: ``[*shape, 3]`` float32 entries (gravity, goal ...), in this order.
        counters: ``[*shape, 1]`` int64 episode entries (control steps, end reason ...), in this order.
    """
    f32, shape = torch.float32, tuple(shape)
    obs = Composite(shape=shape)
    obs[keys.MORPHOLOGY] = morphology_spec(shape, n)
    obs[keys.NODE_SCALARS] = Unbounded(shape=(*shape, n, num_scalars), dtype=f32)
    obs[keys.NODE_VECTORS] = Unbounded(shape=(*shape, n, 3, num_vectors), dtype=f32)
    obs[keys.NODE_POSITIONS] = Unbounded(shape=(*shape, n, 3), dtype=f32)
    for key in world_vectors:
        obs[key] = Unbounded(shape=(*shape, 3), dtype=f32)
    obs[keys.ACTUATOR_MASK] = Binary(n=3, shape=(*shape, n, 3), dtype=torch.bool)
    obs[keys.STAGE] = Categorical(n=len(Stage), shape=shape, dtype=torch.int64)
    obs[keys.STRUCTURE_STEPS_LEFT] = Unbounded(shape=shape, dtype=torch.int64)
    obs[keys.ATTRIBUTE_STEPS_LEFT] = Unbounded(shape=shape, dtype=torch.int64)
    for key in counters:
        obs[key] = Unbounded(shape=(*shape, 1), dtype=torch.int64)
    for name in reward_terms:
        obs[(keys.REWARD_TERMS, name)] = Unbounded(shape=(*shape, 1), dtype=f32)
    return obs


def control_specs(shape: Sequence[int], n: int) -> dict[str, Composite]:
    """``{"action", "reward", "done"}`` composites of batch ``shape``: ``[*shape, N, 3]`` hinge
    controls in ``[-1, 1]``, a ``[*shape, 1]`` reward and the three ``[*shape, 1]`` done flags."""
    f32, shape = torch.float32, tuple(shape)
    action = Composite({keys.ACTION: Bounded(low=-1.0, high=1.0, shape=(*shape, n, 3), dtype=f32)}, shape=shape)
    reward = Composite({keys.REWARD: Unbounded(shape=(*shape, 1), dtype=f32)}, shape=shape)
    flags = (keys.DONE, keys.TERMINATED, keys.TRUNCATED)
    done = Composite({key: Categorical(n=2, shape=(*shape, 1), dtype=torch.bool) for key in flags}, shape=shape)
    return {"action": action, "reward": reward, "done": done}


def task_specs(b: int, n: int, reward_terms: Sequence[str]) -> dict[str, Composite]:
    """The specs of a task env with ``b`` scenes of ``n`` padded nodes.

    Returns:
        ``{"observation", "action", "reward", "done"}`` composites of shape ``[b]``.
    """
    return {"observation": agent_observation_spec((b,), n, reward_terms), **control_specs((b,), n)}


__all__ = ["agent_observation_spec", "control_specs", "morphology_spec", "task_specs"]
