"""Stage-aware clipped PPO loss for morphology-behaviour co-evolution (paper §3.2, SPEC §6).

One batch mixes samples of the three stages of an episode (structure, attribute,
control). Each sample's log-probability comes from its own stage's head, summed over
that stage's valid nodes; the actor computes it (``log_prob_and_entropy``), so the loss
only needs the stage id of every sample to report per-stage diagnostics and to weight
the entropy bonus per stage.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from typing import Literal, Protocol, runtime_checkable

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torchrl.objectives import LossModule
from torchrl.objectives.utils import ValueEstimators, distance_loss

from equievo import keys
from equievo.episode import Stage
from equievo.objectives.advantage import make_advantage_module

#: Stage names in stage-id order; per-stage diagnostics are suffixed with them.
STAGE_NAMES: tuple[str, ...] = tuple(stage.name.lower() for stage in Stage)


@runtime_checkable
class StageAwareActor(Protocol):
    """What :class:`CoEvolutionPPOLoss` needs from a policy.

    Any ``nn.Module`` with this method works (``equievo.modules.CoEvolutionActor`` is
    one); the loss never samples actions itself.
    """

    def log_prob_and_entropy(
        self, tensordict: TensorDictBase
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Recomputes the log-probability of the stored actions and the entropy.

        Args:
            tensordict: a batch of transitions with the observation, the stored actions
                of every stage and ``keys.STAGE``.

        Returns:
            ``(log_prob, entropy)``, both shaped like the batch: the log-probability of
            the action of each sample's own stage, summed over that stage's valid
            nodes, and the entropy of that stage's distribution (same summation).
        """
        ...


def _entropy_coef_table(
    entropy_coef: float | Sequence[float] | Mapping[str, float],
) -> torch.Tensor:
    """Turns the ``entropy_coef`` argument into a ``[3]`` tensor indexed by stage id."""
    if isinstance(entropy_coef, Mapping):
        unknown = set(entropy_coef) - set(STAGE_NAMES)
        if unknown:
            raise ValueError(
                f"entropy_coef: unknown stage name(s) {sorted(unknown)}; "
                f"expected a subset of {list(STAGE_NAMES)}."
            )
        values = [float(entropy_coef.get(name, 0.0)) for name in STAGE_NAMES]
    elif isinstance(entropy_coef, (int, float)):
        values = [float(entropy_coef)] * len(STAGE_NAMES)
    else:
        values = [float(v) for v in entropy_coef]
        if len(values) != len(STAGE_NAMES):
            raise ValueError(
                f"entropy_coef: expected one value per stage {list(STAGE_NAMES)}, "
                f"got {len(values)} values."
            )
    return torch.tensor(values, dtype=torch.float32)


class CoEvolutionPPOLoss(LossModule):
    """Clipped PPO over a batch that mixes design and control samples.

    ``loss_objective = -mean(min(r A, clip(r, 1 - eps, 1 + eps) A))`` with
    ``r = exp(log_prob - sample_log_prob)`` and ``A`` the advantage (optionally
    standardised over the minibatch); ``loss_critic = critic_coef * mean(d(V, V_target))``
    with ``d`` the squared error (``"l2"``) or the smooth L1 distance, optionally
    clipped around the stored value (``clip_value``); ``loss_entropy =
    -mean(c[stage] * entropy)`` with a coefficient per stage, present only when a
    coefficient is non-zero.

    Beside the ``loss_*`` terms the output holds detached diagnostics: ``entropy``,
    ``clip_fraction``, ``approx_kl`` (the ``(r - 1) - log r`` estimator) over the whole
    minibatch, and for each stage name ``s`` in ``structure, attribute, control``:
    ``kl_s``, ``clip_fraction_s``, ``entropy_s`` over that stage's samples only, and
    ``count_s`` (how many samples of that stage the minibatch held). A stage absent
    from the minibatch reports 0 with ``count_s = 0``, so the set of keys is fixed.

    The networks are used as they are (not functionalised): the loss's parameters are
    the actor's and the critic's.

    Args:
        actor: a module with ``log_prob_and_entropy(td) -> (log_prob, entropy)``
            (:class:`StageAwareActor`).
        critic: a ``TensorDictModule`` writing ``keys.STATE_VALUE`` (``[*B, 1]``).
        clip_epsilon: PPO ratio clip. Defaults to 0.2 (paper Table 2).
        entropy_coef: entropy bonus, one float for all stages, or one per stage as a
            sequence in stage order or a mapping from stage name. Defaults to 0.
        critic_coef: weight of the value loss. Defaults to 0.5.
        loss_critic_type: ``"l2"`` or ``"smooth_l1"``. Defaults to ``"l2"``.
        normalize_advantage: standardise the advantage over the minibatch. Defaults to
            ``True``.
        clip_value: if given, the value loss is the larger of the plain loss and the
            loss of the prediction clipped to ``stored value +- clip_value``.

    Examples:
        >>> loss = CoEvolutionPPOLoss(actor, critic, entropy_coef={"control": 1e-3})
        >>> loss.set_keys(advantage="my_advantage")
        >>> out = loss(minibatch)
        >>> total = out["loss_objective"] + out["loss_critic"]
    """

    @dataclasses.dataclass
    class _AcceptedKeys:
        """Every TensorDict key the loss (and its value estimator) reads.

        Attributes:
            advantage: the advantage ``[*B, 1]``, written by GAE.
            value_target: the value target ``[*B, 1]``, written by GAE.
            value: the critic's output ``[*B, 1]``.
            sample_log_prob: the log-probability stored at collection ``[*B]``.
            stage: the stage id of each sample ``[*B]``.
            reward: the reward, read under ``"next"`` by the value estimator.
            done: the done flag, read under ``"next"`` by the value estimator.
            terminated: the terminated flag, read under ``"next"`` by the value
                estimator.
            action: the control action (read by the actor, listed for reference).
            structure_action: the structure action (read by the actor).
            attribute_action: the attribute action (read by the actor).
        """

        advantage: NestedKey = keys.ADVANTAGE
        value_target: NestedKey = keys.VALUE_TARGET
        value: NestedKey = keys.STATE_VALUE
        sample_log_prob: NestedKey = keys.LOG_PROB
        stage: NestedKey = keys.STAGE
        reward: NestedKey = keys.REWARD
        done: NestedKey = keys.DONE
        terminated: NestedKey = keys.TERMINATED
        action: NestedKey = keys.ACTION
        structure_action: NestedKey = keys.STRUCTURE_ACTION
        attribute_action: NestedKey = keys.ATTRIBUTE_ACTION

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    default_value_estimator = ValueEstimators.GAE

    def __init__(
        self,
        actor: torch.nn.Module,
        critic: TensorDictModuleBase,
        *,
        clip_epsilon: float = 0.2,
        entropy_coef: float | Sequence[float] | Mapping[str, float] = 0.0,
        critic_coef: float = 0.5,
        loss_critic_type: Literal["l2", "smooth_l1"] = "l2",
        normalize_advantage: bool = True,
        clip_value: float | None = None,
    ) -> None:
        if not isinstance(actor, StageAwareActor):
            raise TypeError(
                f"actor: expected a module with log_prob_and_entropy(td), got "
                f"{type(actor).__name__}."
            )
        if not clip_epsilon > 0:
            raise ValueError(f"clip_epsilon: expected > 0, got {clip_epsilon}.")
        if loss_critic_type not in ("l2", "smooth_l1"):
            raise ValueError(
                f"loss_critic_type: expected 'l2' or 'smooth_l1', got {loss_critic_type!r}."
            )
        if clip_value is not None and not clip_value > 0:
            raise ValueError(f"clip_value: expected > 0 or None, got {clip_value}.")
        super().__init__()
        self.actor_network = actor
        self.critic_network = critic
        self.clip_epsilon = float(clip_epsilon)
        self.critic_coef = float(critic_coef)
        self.loss_critic_type = loss_critic_type
        self.normalize_advantage = bool(normalize_advantage)
        self.clip_value = None if clip_value is None else float(clip_value)
        self.register_buffer("entropy_coef", _entropy_coef_table(entropy_coef))

    @property
    def functional(self) -> bool:
        """The networks are called as they are, not through functional parameters."""
        return False

    @property
    def in_keys(self) -> list[NestedKey]:
        """Keys read from the input TensorDict (besides the actor's own inputs)."""
        tk = self.tensor_keys
        found = [tk.advantage, tk.value_target, tk.sample_log_prob, tk.stage]
        found += list(getattr(self.actor_network, "in_keys", []))
        found += list(self.critic_network.in_keys)
        if self.clip_value is not None:
            found.append(tk.value)
        return list(dict.fromkeys(found))

    @property
    def out_keys(self) -> list[str]:
        """Keys of the output TensorDict, fixed at construction."""
        out = [keys.LOSS_OBJECTIVE, keys.LOSS_CRITIC]
        if self._has_entropy_bonus:
            out.append(keys.LOSS_ENTROPY)
        out += [keys.ENTROPY, keys.CLIP_FRACTION, keys.APPROX_KL]
        if self.clip_value is not None:
            out.append(keys.VALUE_CLIP_FRACTION)
        for name in STAGE_NAMES:
            out += [f"{stat}_{name}" for stat in keys.STAGE_STATISTICS]
        return out

    @out_keys.setter
    def out_keys(self, value) -> None:
        raise AttributeError("CoEvolutionPPOLoss.out_keys is fixed by its configuration.")

    @property
    def _has_entropy_bonus(self) -> bool:
        return bool((self.entropy_coef != 0).any())

    def make_value_estimator(self, value_type: ValueEstimators | None = None, **hyperparams):
        """Builds the GAE estimator with this loss's critic and keys.

        Args:
            value_type: only ``ValueEstimators.GAE`` (or ``None``) is supported.
            **hyperparams: passed to :func:`make_advantage_module` (``gamma``,
                ``lmbda``, ``value_chunk_size``).

        Returns:
            The loss itself; the estimator is ``self.value_estimator``.
        """
        if value_type not in (None, ValueEstimators.GAE):
            raise NotImplementedError(
                f"value_type: only ValueEstimators.GAE is supported, got {value_type}."
            )
        tk = self.tensor_keys
        self._value_estimator = make_advantage_module(
            self.critic_network,
            advantage_key=tk.advantage,
            value_target_key=tk.value_target,
            value_key=tk.value,
            reward_key=tk.reward,
            done_key=tk.done,
            terminated_key=tk.terminated,
            **hyperparams,
        )
        return self

    def _get_flat(
        self, tensordict: TensorDictBase, name: str, trailing_one: bool
    ) -> torch.Tensor:
        """Reads ``tensor_keys.<name>`` and flattens it to ``[M]``, checking its shape."""
        key = getattr(self.tensor_keys, name)
        value = tensordict.get(key, None)
        if value is None:
            hint = (
                " Run the advantage module (make_advantage_module) on the batch first."
                if name in ("advantage", "value_target")
                else ""
            )
            raise KeyError(f"CoEvolutionPPOLoss: the key {key!r} ({name}) is missing.{hint}")
        batch = tuple(tensordict.batch_size)
        allowed = {batch, batch + (1,)} if trailing_one else {batch}
        if tuple(value.shape) not in allowed:
            expected = " or ".join(str(list(s)) for s in sorted(allowed, key=len))
            raise ValueError(
                f"CoEvolutionPPOLoss: {key!r} ({name}) expected shape {expected}, "
                f"got {list(value.shape)}."
            )
        return value.reshape(-1)

    def _critic_loss(
        self, tensordict: TensorDictBase
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Value loss against the value target; returns ``(loss, clip_fraction)``."""
        target = self._get_flat(tensordict, "value_target", trailing_one=True)
        old_value = (
            self._get_flat(tensordict, "value", trailing_one=True).detach()
            if self.clip_value is not None
            else None
        )
        critic_in = tensordict.select(*self.critic_network.in_keys, strict=False)
        value = self.critic_network(critic_in).get(self.tensor_keys.value, None)
        if value is None:
            raise KeyError(
                f"CoEvolutionPPOLoss: the critic did not write {self.tensor_keys.value!r}."
            )
        value = value.reshape(-1)
        if value.shape != target.shape:
            raise ValueError(
                f"CoEvolutionPPOLoss: critic output has {value.numel()} elements, "
                f"expected {target.numel()}."
            )
        loss = distance_loss(target, value, loss_function=self.loss_critic_type)
        clip_fraction = None
        if old_value is not None:
            clipped = old_value + (value - old_value).clamp(-self.clip_value, self.clip_value)
            loss_clipped = distance_loss(target, clipped, loss_function=self.loss_critic_type)
            clip_fraction = (loss_clipped > loss).float().mean().detach()
            loss = torch.maximum(loss, loss_clipped)
        return self.critic_coef * loss.mean(), clip_fraction

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Computes the losses and diagnostics on a minibatch.

        Args:
            tensordict: a minibatch of any batch shape holding the advantage, the value
                target, the stored log-probability, the stage and whatever the actor and
                the critic read.

        Returns:
            A TensorDict with no batch dimension holding ``out_keys``.
        """
        advantage = self._get_flat(tensordict, "advantage", trailing_one=True).detach()
        old_log_prob = self._get_flat(tensordict, "sample_log_prob", trailing_one=False)
        stage = self._get_flat(tensordict, "stage", trailing_one=False).long()
        if stage.numel() and (stage.min() < 0 or stage.max() >= len(STAGE_NAMES)):
            raise ValueError(
                f"CoEvolutionPPOLoss: {self.tensor_keys.stage!r} expected values in "
                f"[0, {len(STAGE_NAMES) - 1}], got min {int(stage.min())}, max {int(stage.max())}."
            )

        log_prob, entropy = self.actor_network.log_prob_and_entropy(tensordict)
        if log_prob.numel() != old_log_prob.numel() or entropy.numel() != old_log_prob.numel():
            raise ValueError(
                f"CoEvolutionPPOLoss: log_prob_and_entropy returned {log_prob.numel()} "
                f"log-probs and {entropy.numel()} entropies for a batch of "
                f"{old_log_prob.numel()} samples."
            )
        log_prob, entropy = log_prob.reshape(-1), entropy.reshape(-1)

        if self.normalize_advantage and advantage.numel() > 1:
            advantage = (advantage - advantage.mean()) / advantage.std().clamp_min(1e-8)

        log_ratio = log_prob - old_log_prob.detach()
        ratio = log_ratio.exp()
        clipped_ratio = ratio.clamp(1.0 - self.clip_epsilon, 1.0 + self.clip_epsilon)
        surrogate = torch.minimum(ratio * advantage, clipped_ratio * advantage)

        out = TensorDict(
            {keys.LOSS_OBJECTIVE: -surrogate.mean()}, batch_size=[], device=surrogate.device
        )
        loss_critic, value_clip_fraction = self._critic_loss(tensordict)
        out.set(keys.LOSS_CRITIC, loss_critic)
        coef = self.entropy_coef.to(entropy.device)[stage]
        if self._has_entropy_bonus:
            out.set(keys.LOSS_ENTROPY, -(coef * entropy).mean())

        with torch.no_grad():
            log_ratio_d = log_ratio.detach()
            kl = (log_ratio_d.exp() - 1.0) - log_ratio_d
            clipped = ((ratio.detach() - 1.0).abs() > self.clip_epsilon).float()
            entropy_d = entropy.detach()
            out.set(keys.ENTROPY, entropy_d.mean())
            out.set(keys.CLIP_FRACTION, clipped.mean())
            out.set(keys.APPROX_KL, kl.mean())
            if value_clip_fraction is not None:
                out.set(keys.VALUE_CLIP_FRACTION, value_clip_fraction)
            one_hot = torch.nn.functional.one_hot(stage, len(STAGE_NAMES)).to(kl.dtype)
            counts = one_hot.sum(0)
            denom = counts.clamp_min(1.0)
            per_stage = (  # in the order of keys.STAGE_STATISTICS
                (one_hot * kl[:, None]).sum(0) / denom,
                (one_hot * clipped[:, None]).sum(0) / denom,
                (one_hot * entropy_d[:, None]).sum(0) / denom,
                counts,
            )
            for i, name in enumerate(STAGE_NAMES):
                for stat, values in zip(keys.STAGE_STATISTICS, per_stage, strict=True):
                    out.set(f"{stat}_{name}", values[i])
        return out
