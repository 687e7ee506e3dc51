"""The specs of a single-agent task env (docs/design.md §1-§5).

``task_specs`` builds the observation, action, reward and done specs of a
``MorphologyTaskEnv`` with ``B`` scenes, ``N`` padded nodes and the task's reward terms;
``morphology_spec`` is the ``keys.MORPHOLOGY`` part. The specs are fixed at
construction (collectors preallocate from them).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torchrl.data import Binary, Bounded, Categorical, Composite, Unbounded

from equievo import keys
from equievo.envs.observation import NUM_SCALARS, NUM_VECTORS
from equievo.episode import Stage
from equievo.keys import leaf


def morphology_spec(b: int, n: int) -> Composite:
    """The ``[B]`` spec of the padded morphology leaves (``keys.MORPHOLOGY``)."""
    f32 = torch.float32
    return Composite(
        {
            leaf(keys.NODE_MASK): Binary(n=n, shape=(b, n), dtype=torch.bool),
            leaf(keys.PARENT): Bounded(low=-1, high=n - 1, shape=(b, n), dtype=torch.int64),
            leaf(keys.DEPTH): Bounded(low=0, high=n - 1, shape=(b, n), dtype=torch.int64),
            leaf(keys.BONE): Unbounded(shape=(b, n, 3), dtype=f32),
            leaf(keys.RADIUS): Unbounded(shape=(b, n), dtype=f32),
            leaf(keys.JOINT_MASK): Binary(n=3, shape=(b, n, 3), dtype=torch.bool),
            leaf(keys.JOINT_AXIS): Unbounded(shape=(b, n, 3, 3), dtype=f32),
            leaf(keys.JOINT_RANGE): Unbounded(shape=(b, n, 3, 2), dtype=f32),
            leaf(keys.GEAR): Unbounded(shape=(b, n, 3), dtype=f32),
        },
        shape=(b,),
    )


def task_specs(b: int, n: int, reward_terms: Sequence[str]) -> dict[str, Composite]:
    """The specs of a task env with ``b`` scenes of ``n`` padded nodes.

    Returns:
        ``{"observation", "action", "reward", "done"}`` composites of shape ``[b]``.
    """
    f32 = torch.float32
    obs = Composite(shape=(b,))
    obs[keys.MORPHOLOGY] = morphology_spec(b, n)
    obs[keys.NODE_SCALARS] = Unbounded(shape=(b, n, NUM_SCALARS), dtype=f32)
    obs[keys.NODE_VECTORS] = Unbounded(shape=(b, n, 3, NUM_VECTORS), dtype=f32)
    obs[keys.NODE_POSITIONS] = Unbounded(shape=(b, n, 3), dtype=f32)
    obs[keys.GRAVITY] = Unbounded(shape=(b, 3), dtype=f32)
    obs[keys.GOAL] = Unbounded(shape=(b, 3), dtype=f32)
    obs[keys.ACTUATOR_MASK] = Binary(n=3, shape=(b, n, 3), dtype=torch.bool)
    obs[keys.STAGE] = Categorical(n=len(Stage), shape=(b,), dtype=torch.int64)
    obs[keys.STRUCTURE_STEPS_LEFT] = Unbounded(shape=(b,), dtype=torch.int64)
    obs[keys.ATTRIBUTE_STEPS_LEFT] = Unbounded(shape=(b,), dtype=torch.int64)
    for key in (keys.GOALS_REACHED, keys.CONTROL_STEPS, keys.END_REASON):
        obs[key] = Unbounded(shape=(b, 1), dtype=torch.int64)
    for name in reward_terms:
        obs[(keys.REWARD_TERMS, name)] = Unbounded(shape=(b, 1), dtype=f32)
    action = Composite({keys.ACTION: Bounded(low=-1.0, high=1.0, shape=(b, n, 3), dtype=f32)}, shape=(b,))
    reward = Composite({keys.REWARD: Unbounded(shape=(b, 1), dtype=f32)}, shape=(b,))
    done = Composite(
        {key: Categorical(n=2, shape=(b, 1), dtype=torch.bool) for key in (keys.DONE, keys.TERMINATED, keys.TRUNCATED)},
        shape=(b,),
    )
    return {"observation": obs, "action": action, "reward": reward, "done": done}


__all__ = ["morphology_spec", "task_specs"]
