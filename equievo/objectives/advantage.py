"""Advantages for co-evolution PPO: TorchRL's GAE across stage boundaries (paper §3.2; docs/design.md §5).

Design steps carry reward 0 and are not done, so GAE needs nothing special: the credit
of the control stage flows back into the structure and attribute steps of the same
episode through the recursion (paper §3.2).
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torchrl.objectives.value import GAE

from equievo import keys
from equievo.objectives.gae import ReusedValueGAE


class FlatBatchModule(TensorDictModuleBase):
    """Calls a module on a one-dimensional view of the batch and writes its outputs back.

    Graph critics are written for a ``[B]`` batch; GAE calls its value network on
    ``[B, T]`` collector batches. This wrapper reshapes the input to ``[B * T]``, calls
    the module (the critic's packed path) on consecutive chunks of ``chunk_size``
    samples and reshapes every output entry back to the input batch shape. Chunks keep
    the working set in cache: on 2 CPU cores the packed critic costs about 1.5x more
    per sample in one 40k-sample call than in chunks of 1-2k; a row-wise module
    gives the same outputs either way.

    Args:
        module: a row-wise TensorDict module with ``in_keys`` and ``out_keys``.
        chunk_size: samples per call (``None``: the whole batch in one call).
    """

    def __init__(self, module: TensorDictModuleBase, chunk_size: int | None = 2048) -> None:
        super().__init__()
        if chunk_size is not None and chunk_size < 1:
            raise ValueError(f"FlatBatchModule: chunk_size expected >= 1 or None, got {chunk_size}")
        self.module = module
        self.chunk_size = chunk_size
        self.in_keys = list(module.in_keys)
        self.out_keys = list(module.out_keys)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Runs the wrapped module on the flattened batch.

        Args:
            tensordict: input of any batch shape.

        Returns:
            ``tensordict`` with the module's output entries set, shaped like the batch.
        """
        batch_size = tensordict.batch_size
        if tensordict.batch_dims <= 1 and (self.chunk_size is None or tensordict.numel() <= self.chunk_size):
            return self.module(tensordict)
        flat = tensordict.select(*self.in_keys, strict=False).reshape(-1)
        if self.chunk_size is None or flat.numel() <= self.chunk_size:
            parts = [self.module(flat)]
        else:
            parts = [self.module(part) for part in flat.split(self.chunk_size)]
        for key in self.out_keys:
            value = torch.cat([part.get(key) for part in parts]) if len(parts) > 1 else parts[0].get(key)
            tensordict.set(key, value.reshape(*batch_size, *value.shape[1:]))
        return tensordict


def make_advantage_module(
    critic: TensorDictModuleBase,
    gamma: float = 0.995,
    lmbda: float = 0.95,
    *,
    advantage_key: NestedKey = keys.ADVANTAGE,
    value_target_key: NestedKey = keys.VALUE_TARGET,
    value_key: NestedKey = keys.STATE_VALUE,
    reward_key: NestedKey = keys.REWARD,
    done_key: NestedKey = keys.DONE,
    terminated_key: NestedKey = keys.TERMINATED,
    value_chunk_size: int | None = None,
    critic_chunk_size: int | None = 2048,
    reuse_next_values: bool = True,
) -> GAE:
    """Builds TorchRL's GAE over equievo's keys (paper Table 2 defaults).

    The returned module reads ``("next", reward_key)``, ``("next", done_key)`` and
    ``("next", terminated_key)`` (``[*B, T, 1]``), calls ``critic`` on the batch and on
    ``"next"`` (through :class:`FlatBatchModule`, so the critic sees a 1-D batch) and
    writes ``advantage_key`` and ``value_target_key`` (``[*B, T, 1]``). The time
    dimension is the last batch dimension. Advantages are not standardised here
    (``average_gae=False``): the loss standardises per minibatch. Truncated episodes
    bootstrap from the value of their final observation; terminated ones do not.

    Args:
        critic: a TensorDict module writing ``value_key``.
        gamma: discount. Defaults to 0.995.
        lmbda: GAE lambda. Defaults to 0.95.
        advantage_key: where the advantage is written.
        value_target_key: where the value target is written.
        value_key: the critic's output key.
        reward_key: the reward key (read under ``"next"``).
        done_key: the done key (read under ``"next"``).
        terminated_key: the terminated key (read under ``"next"``).
        value_chunk_size: if given, the critic is called on chunks of this many
            trajectories, to bound memory on large batches.
        critic_chunk_size: samples per critic call inside each value pass
            (:class:`FlatBatchModule`); ``None``: one call.
        reuse_next_values: take the value of ``next[t]`` from the roots' pass where it
            is the root of ``t + 1`` (:class:`~equievo.objectives.gae.ReusedValueGAE`,
            one pass instead of two, same values); ``False``: TorchRL's GAE.

    Returns:
        A configured :class:`torchrl.objectives.value.GAE`. Call it under
        ``torch.no_grad()`` on a collected batch.

    Raises:
        ValueError: if ``gamma`` or ``lmbda`` is outside ``[0, 1]``.
    """
    for name, value in (("gamma", gamma), ("lmbda", lmbda)):
        if not 0.0 <= value <= 1.0:
            raise ValueError(f"{name}: expected a value in [0, 1], got {value}.")
    gae = (ReusedValueGAE if reuse_next_values else GAE)(
        gamma=torch.tensor(float(gamma)),
        lmbda=torch.tensor(float(lmbda)),
        device=next(iter(critic.parameters()), torch.empty(0)).device,  # GAE's constants beside the critic
        value_network=FlatBatchModule(critic, critic_chunk_size),
        average_gae=False,
        deactivate_vmap=True,
        value_chunk_size=value_chunk_size,
    )
    gae.set_keys(
        advantage=advantage_key,
        value_target=value_target_key,
        value=value_key,
        reward=reward_key,
        done=done_key,
        terminated=terminated_key,
    )
    return gae


def standardise_advantage(flat: TensorDictBase) -> TensorDictBase:
    """A shallow copy of ``flat`` with ``keys.ADVANTAGE`` standardised over the whole batch.

    ``ppo.advantage_scope=batch``: the paper's code standardises once per iteration
    (``lib/rl/core/common.py``, ``estimate_advantages``), before the epochs, instead of
    per minibatch (TorchRL's ``normalize_advantage``).

    Args:
        flat: a flat batch with ``keys.ADVANTAGE``.

    Returns:
        The copy (``flat`` itself is not changed); std floored at 1e-8.
    """
    advantage = flat.get(keys.ADVANTAGE)
    out = flat.clone(recurse=False)
    out.set(keys.ADVANTAGE, (advantage - advantage.mean()) / advantage.std().clamp_min(1e-8))
    return out
