"""Per-iteration training metrics from collected ``[B, T]`` batches.

Episodes span batches (a collector cuts every ``T`` steps), so
:class:`EpisodeStatistics` carries each env's running sums from one batch to the
next and reports the episodes that *ended* in the batch: return, each reward term,
control length and goals reached (``train/``), and the design of every body that
*entered* its control stage in the batch (``design/``). Everything is computed with
segment sums over the time dimension, no loop over envs or steps.
"""

from __future__ import annotations

from collections.abc import Mapping

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey

from equievo import keys
from equievo.episode import Stage


def _segment_sums(values: torch.Tensor, done: torch.Tensor, carry: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Sums ``values`` over the episodes of each row.

    Args:
        values: ``[B, T]`` per-step values.
        done: ``[B, T]`` bool, the step ends its episode.
        carry: ``[B]`` running sums of the episodes open at the start of the batch.

    Returns:
        ``(completed, new_carry)``: the sums of the episodes that ended in the batch
        (row-major order, ``[K]``) and the running sums of the episodes still open.
    """
    batch, steps = values.shape
    d = done.long()
    segment = torch.cumsum(d, 1) - d  # a done step belongs to the episode it ends
    sums = torch.zeros(batch, steps + 1, dtype=values.dtype, device=values.device)
    sums.scatter_add_(1, segment, values)
    sums[:, 0] += carry
    ended = d.sum(1)
    completed_mask = torch.arange(steps + 1, device=values.device)[None] < ended[:, None]
    return sums[completed_mask], sums.gather(1, ended[:, None]).squeeze(1)


def _mean(values: torch.Tensor) -> float:
    return float(values.float().mean()) if values.numel() else float("nan")


class EpisodeStatistics:
    """Accumulates episode and design statistics across collected batches.

    Call :meth:`update` once per collected batch (shape ``[B, T]``, time last). The
    returned dict always holds ``train/episodes``, ``train/reward_per_step`` and
    ``design/bodies``; the other entries appear when at least one episode ended (or
    one body entered control) in the batch:

    - ``train/episode_return`` (and ``_std``), ``train/reward_<term>`` (per-episode
      sum of each entry under ``("next", reward_terms_key)``),
      ``train/episode_length`` (control steps), ``train/goals_reached``;
    - ``design/node_count``, ``design/limb_length`` (mean bone length of the non-root
      limbs), ``design/gear`` (mean gear of the hinges), ``design/hinges``.

    Args:
        num_envs: ``B``.
        reward_key: the reward, read under ``"next"``.
        done_key: the done flag, read under ``"next"``.
        reward_terms_key: the sub-TensorDict of reward terms, read under ``"next"``.
        goals_key: goals reached this episode, read under ``"next"``.
        stage_key: the input stage of each step.
    """

    def __init__(
        self,
        num_envs: int,
        *,
        reward_key: NestedKey = keys.REWARD,
        done_key: NestedKey = keys.DONE,
        reward_terms_key: NestedKey = keys.REWARD_TERMS,
        goals_key: NestedKey = keys.GOALS_REACHED,
        stage_key: NestedKey = keys.STAGE,
    ) -> None:
        if num_envs < 1:
            raise ValueError(f"num_envs: expected >= 1, got {num_envs}.")
        self.num_envs = num_envs
        self.reward_key = reward_key
        self.done_key = done_key
        self.reward_terms_key = reward_terms_key
        self.goals_key = goals_key
        self.stage_key = stage_key
        self._carry: dict[str, torch.Tensor] = {}
        self._in_control = torch.zeros(num_envs, dtype=torch.bool)

    def state_dict(self) -> dict[str, torch.Tensor | dict[str, torch.Tensor]]:
        """The running sums, for checkpoints (weights_only-safe)."""
        return {"carry": dict(self._carry), "in_control": self._in_control.clone()}

    def load_state_dict(self, state: Mapping) -> None:
        """Restores :meth:`state_dict`."""
        self._carry = {k: v.clone() for k, v in state["carry"].items()}
        self._in_control = state["in_control"].clone()

    def _next(self, batch: TensorDictBase, key: NestedKey) -> torch.Tensor:
        """Reads ``("next", key)`` as a ``[B, T]`` tensor."""
        key = (keys.NEXT, *_as_tuple(key))
        value = batch.get(key)
        if value.shape[:2] != batch.shape or value[0, 0].numel() != 1:
            raise ValueError(
                f"EpisodeStatistics: {key!r} expected shape [B, T] or [B, T, 1] with [B, T] = "
                f"{list(batch.shape)}, got {list(value.shape)}."
            )
        return value.reshape(*batch.shape, -1)[..., 0]

    def _sum(self, name: str, values: torch.Tensor, done: torch.Tensor) -> torch.Tensor:
        carry = self._carry.get(name)
        if carry is None:
            carry = torch.zeros(self.num_envs, dtype=values.dtype)
        completed, self._carry[name] = _segment_sums(values, done, carry.to(values))
        return completed

    def update(self, batch: TensorDictBase) -> dict[str, float]:
        """Reads one collected batch and returns its metrics.

        Args:
            batch: collector output of shape ``[B, T]``.

        Returns:
            Metric name -> value.

        Raises:
            ValueError: if the batch is not ``[num_envs, T]``.
        """
        if batch.batch_dims != 2 or batch.shape[0] != self.num_envs:
            raise ValueError(
                f"EpisodeStatistics: expected a batch of shape [{self.num_envs}, T], got {list(batch.shape)}."
            )
        done = self._next(batch, self.done_key).bool()
        reward = self._next(batch, self.reward_key).float()
        in_control = batch.get(self.stage_key) == int(Stage.CONTROL)
        metrics = {"train/reward_per_step": float(reward.mean())}

        returns = self._sum("return", reward, done)
        lengths = self._sum("length", in_control.float(), done)
        metrics["train/episodes"] = float(returns.numel())
        terms_key = (keys.NEXT, *_as_tuple(self.reward_terms_key))
        term_names = list(batch.get(terms_key).keys()) if terms_key in batch.keys(True) else []
        term_sums = {
            name: self._sum(
                f"term/{name}",
                self._next(batch, (*_as_tuple(self.reward_terms_key), name)).float(),
                done,
            )
            for name in term_names
        }
        goals = None
        if (keys.NEXT, *_as_tuple(self.goals_key)) in batch.keys(True):
            goals_at_end = self._next(batch, self.goals_key).float() * done
            goals, _ = _segment_sums(goals_at_end, done, torch.zeros(self.num_envs, device=done.device))
        if returns.numel():
            metrics["train/episode_return"] = _mean(returns)
            metrics["train/episode_return_std"] = float(returns.std()) if returns.numel() > 1 else 0.0
            metrics["train/episode_length"] = _mean(lengths)
            for name, sums in term_sums.items():
                metrics[f"train/reward_{name}"] = _mean(sums)
            if goals is not None:
                metrics["train/goals_reached"] = _mean(goals)

        metrics.update(self._design_metrics(batch, in_control, done))
        return metrics

    def _design_metrics(self, batch: TensorDictBase, in_control: torch.Tensor, done: torch.Tensor) -> dict[str, float]:
        """Design statistics of the bodies whose control stage starts in the batch."""
        previous = torch.cat([self._in_control.to(in_control.device)[:, None], (in_control & ~done)[:, :-1]], dim=1)
        entering = in_control & ~previous
        self._in_control = (in_control & ~done)[:, -1].clone()
        metrics = {"design/bodies": float(entering.sum())}
        if not entering.any():
            return metrics
        node_mask = batch.get(keys.NODE_MASK)[entering]
        parent = batch.get(keys.PARENT)[entering]
        bone = batch.get(keys.BONE)[entering]
        joint_mask = batch.get(keys.JOINT_MASK)[entering]
        gear = batch.get(keys.GEAR)[entering]
        limb = (node_mask & (parent >= 0)).float()
        limb_length = (bone.norm(dim=-1) * limb).sum(-1) / limb.sum(-1).clamp_min(1)
        hinges = joint_mask.float().sum((-1, -2))
        mean_gear = (gear * joint_mask).sum((-1, -2)) / hinges.clamp_min(1)
        metrics["design/node_count"] = _mean(node_mask.sum(-1))
        metrics["design/limb_length"] = _mean(limb_length[limb.sum(-1) > 0])
        metrics["design/gear"] = _mean(mean_gear[hinges > 0])
        metrics["design/hinges"] = _mean(hinges)
        return {k: v for k, v in metrics.items() if v == v}  # drop NaN (no limb, no hinge)


def _as_tuple(key: NestedKey) -> tuple[str, ...]:
    return (key,) if isinstance(key, str) else tuple(key)


def time_metrics(frames: int, collect_s: float, update_s: float) -> dict[str, float]:
    """Throughput of one iteration, namespaced ``time/``.

    Args:
        frames: transitions collected in the iteration.
        collect_s: seconds spent collecting.
        update_s: seconds spent in the PPO update (advantages included).

    Returns:
        ``time/collect_s``, ``time/update_s``, ``time/fps_collect`` and ``time/fps``
        (frames over the whole iteration).
    """
    total = collect_s + update_s
    return {
        "time/collect_s": collect_s,
        "time/update_s": update_s,
        "time/fps_collect": frames / collect_s if collect_s > 0 else float("nan"),
        "time/fps": frames / total if total > 0 else float("nan"),
    }
