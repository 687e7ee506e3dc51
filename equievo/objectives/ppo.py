"""Stage-aware clipped PPO for morphology-behaviour co-evolution (paper §3.2, §4.2; docs/design.md §5).

One batch mixes samples of the three stages of an episode (structure, attribute,
control). :class:`CoEvolutionPPOLoss` is TorchRL's ``ClipPPOLoss`` with the parts that
know about stages: an entropy coefficient per stage, diagnostics per stage, and a
missing ``keys.STAGE`` read as CONTROL. Everything else is ClipPPOLoss's own machinery:
the policy is any TorchRL probabilistic module (``get_dist``, ``log_prob_keys``,
``dist_sample_keys``), its log-probabilities and entropies come from the distribution
(a ``CompositeDistribution``'s per-head values are summed), advantages are standardised,
ratios clipped and the critic loss (optionally value-clipped) computed by ClipPPOLoss.
With ``equievo.modules.CoEvolutionActor`` a sample's log-probability is that of its
own stage's head, summed over that stage's valid entries, because the other heads
contribute exactly zero.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from typing import Literal

import torch
from tensordict import TensorDict, TensorDictBase, is_tensor_collection
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.utils import ValueEstimators, _sum_td_features

from equievo import keys
from equievo.episode import Stage
from equievo.objectives.advantage import make_advantage_module

#: Stage names in stage-id order; per-stage diagnostics are suffixed with them.
STAGE_NAMES: tuple[str, ...] = tuple(stage.name.lower() for stage in Stage)


def _entropy_coef_table(
    entropy_coef: float | Sequence[float] | Mapping[str, float],
) -> torch.Tensor:
    """Turns the ``entropy_coef`` argument into a ``[3]`` tensor indexed by stage id."""
    if isinstance(entropy_coef, Mapping):
        unknown = set(entropy_coef) - set(STAGE_NAMES)
        if unknown:
            raise ValueError(
                f"entropy_coef: unknown stage name(s) {sorted(unknown)}; expected a subset of {list(STAGE_NAMES)}."
            )
        values = [float(entropy_coef.get(name, 0.0)) for name in STAGE_NAMES]
    elif isinstance(entropy_coef, (int, float)):
        values = [float(entropy_coef)] * len(STAGE_NAMES)
    else:
        values = [float(v) for v in entropy_coef]
        if len(values) != len(STAGE_NAMES):
            raise ValueError(
                f"entropy_coef: expected one value per stage {list(STAGE_NAMES)}, got {len(values)} values."
            )
    return torch.tensor(values, dtype=torch.float32)


def _per_sample(value: torch.Tensor | TensorDictBase, size: int) -> torch.Tensor:
    """A ``[M]`` tensor from ClipPPOLoss's ``[M, 1]`` values (a TensorDict is summed over its heads)."""
    if is_tensor_collection(value):
        value = _sum_td_features(value)
    return value.reshape(size)


class CoEvolutionPPOLoss(ClipPPOLoss):
    """Clipped PPO over a batch that mixes design and control samples.

    ``loss_objective = -mean(min(r A, clip(r, 1 - eps, 1 + eps) A))`` with
    ``r = exp(log_prob - stored log_prob)`` (summed over the heads of a composite
    policy) and ``A`` the advantage (optionally standardised over the minibatch);
    ``loss_critic = critic_coef * mean(d(V, V_target))`` with ``d`` the squared error
    (``"l2"``) or the smooth L1 distance, optionally clipped around the stored value
    (``clip_value``); ``loss_entropy = -mean(c[stage] * entropy)`` with a coefficient
    per stage, present only when a coefficient is non-zero. The clipping, the
    standardisation, the log-ratio and entropy of the policy's distribution and the
    critic loss are ``ClipPPOLoss``'s.

    Beside the ``loss_*`` terms the output holds detached diagnostics: ``entropy``,
    ``clip_fraction``, ``approx_kl`` (the ``(r - 1) - log r`` estimator) over the whole
    minibatch, ``value_clip_fraction`` with ``clip_value``, and for each stage name
    ``s`` in ``structure, attribute, control``: ``kl_s``, ``clip_fraction_s``,
    ``entropy_s`` over that stage's samples only, and ``count_s`` (how many samples of
    that stage the minibatch held). A stage absent from the minibatch reports 0 with
    ``count_s = 0``, so the set of keys is fixed. A minibatch without the advantage
    gets it from ``value_estimator`` first (TorchRL's convention).

    The networks are used as they are (``functional=False``): the loss's parameters
    are the actor's and the critic's.

    Args:
        actor: a TorchRL probabilistic policy (``ProbabilisticTensorDictSequential``,
            ``ProbabilisticActor``, ...): ``equievo.modules.CoEvolutionActor`` or a
            user's own. Its ``dist_sample_keys`` and ``log_prob_keys`` set the
            ``action`` and ``sample_log_prob`` keys.
        critic: a ``TensorDictModule`` writing ``keys.STATE_VALUE`` (``[*B, 1]``) on a
            flat batch.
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
        >>> loss.make_value_estimator(gamma=0.995, lmbda=0.95)
        >>> with torch.no_grad():
        ...     loss.value_estimator(batch)
        >>> out = loss(minibatch)
        >>> total = out["loss_objective"] + out["loss_critic"]
    """

    @dataclasses.dataclass
    class _AcceptedKeys(ClipPPOLoss._AcceptedKeys):
        """Every TensorDict key the loss (and its value estimator) reads.

        Attributes:
            advantage: the advantage ``[*B, 1]``, written by GAE.
            value_target: the value target ``[*B, 1]``, written by GAE.
            value: the critic's output ``[*B, 1]``.
            sample_log_prob: the log-probabilities stored at collection ``[*B]``, one
                key per head (set from the actor's ``log_prob_keys``).
            action: the stored samples, one key per head (the actor's
                ``dist_sample_keys``).
            reward: the reward, read under ``"next"`` by the value estimator.
            done: the done flag, read under ``"next"`` by the value estimator.
            terminated: the terminated flag, read under ``"next"`` by the value
                estimator.
            stage: the stage id of each sample ``[*B]`` (missing: CONTROL).
        """

        advantage: NestedKey = keys.ADVANTAGE
        value_target: NestedKey = keys.VALUE_TARGET
        value: NestedKey = keys.STATE_VALUE
        reward: NestedKey = keys.REWARD
        done: NestedKey = keys.DONE
        terminated: NestedKey = keys.TERMINATED
        stage: NestedKey = keys.STAGE

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    default_value_estimator = ValueEstimators.GAE

    def __init__(
        self,
        actor: TensorDictModuleBase,
        critic: TensorDictModuleBase,
        *,
        clip_epsilon: float = 0.2,
        entropy_coef: float | Sequence[float] | Mapping[str, float] = 0.0,
        critic_coef: float = 0.5,
        loss_critic_type: Literal["l2", "smooth_l1"] = "l2",
        normalize_advantage: bool = True,
        clip_value: float | None = None,
    ) -> None:
        if not hasattr(actor, "get_dist"):
            raise TypeError(
                f"actor: expected a TorchRL probabilistic module (with get_dist, e.g. a "
                f"ProbabilisticActor), got {type(actor).__name__}."
            )
        if not clip_epsilon > 0:
            raise ValueError(f"clip_epsilon: expected > 0, got {clip_epsilon}.")
        if loss_critic_type not in ("l2", "smooth_l1"):
            raise ValueError(f"loss_critic_type: expected 'l2' or 'smooth_l1', got {loss_critic_type!r}.")
        if clip_value is not None and not clip_value > 0:
            raise ValueError(f"clip_value: expected > 0 or None, got {clip_value}.")
        table = _entropy_coef_table(entropy_coef)
        super().__init__(
            actor,
            critic,
            clip_epsilon=float(clip_epsilon),
            entropy_bonus=False,  # the per-stage bonus below replaces ClipPPOLoss's
            entropy_coeff=0.0,
            critic_coeff=float(critic_coef),
            loss_critic_type=loss_critic_type,
            normalize_advantage=bool(normalize_advantage),
            clip_value=None if clip_value is None else float(clip_value),
            functional=False,
            log_explained_variance=False,
        )
        self.critic_coef = float(critic_coef)
        self.register_buffer("entropy_coef", table)

    @property
    def in_keys(self) -> list[NestedKey]:
        """Keys read from the input TensorDict (besides the actor's and critic's own inputs)."""
        tk = self.tensor_keys
        found = [tk.advantage, tk.value_target, tk.stage]
        for group in (tk.sample_log_prob, tk.action):
            found += [group] if isinstance(group, (str, tuple)) else list(group)
        found += list(self.actor_network.in_keys) + list(self.critic_network.in_keys)
        if self.clip_value is not None:
            found.append(tk.value)
        return list(dict.fromkeys(found))

    @in_keys.setter
    def in_keys(self, value) -> None:  # ClipPPOLoss caches its own list; ours is derived
        pass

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
        """Builds equievo's GAE (:func:`make_advantage_module`) with this loss's critic and keys.

        Args:
            value_type: only ``ValueEstimators.GAE`` (or ``None``) is supported.
            **hyperparams: passed to :func:`make_advantage_module` (``gamma``,
                ``lmbda``, ``value_chunk_size``, ``critic_chunk_size``).

        Returns:
            The loss itself; the estimator is ``self.value_estimator``.
        """
        if value_type not in (None, ValueEstimators.GAE):
            raise NotImplementedError(f"value_type: only ValueEstimators.GAE is supported, got {value_type}.")
        hyperparams.pop("device", None)  # LossModule.value_estimator passes it; GAE follows the critic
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

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        estimator = getattr(self, "_value_estimator", None)
        if estimator is not None:
            tk = self.tensor_keys
            estimator.set_keys(
                advantage=tk.advantage,
                value_target=tk.value_target,
                value=tk.value,
                reward=tk.reward,
                done=tk.done,
                terminated=tk.terminated,
            )

    def _checked(self, tensordict: TensorDictBase, name: str, key: NestedKey, trailing_one: bool) -> torch.Tensor:
        """Reads ``key`` (the ``name`` key) from a flat batch, checking its shape."""
        value = tensordict.get(key, None)
        if value is None:
            raise KeyError(f"CoEvolutionPPOLoss: the key {key!r} ({name}) is missing.")
        batch = tuple(tensordict.batch_size)
        allowed = {batch, batch + (1,)} if trailing_one else {batch}
        if tuple(value.shape) not in allowed:
            expected = " or ".join(str(list(s)) for s in sorted(allowed, key=len))
            raise ValueError(
                f"CoEvolutionPPOLoss: {key!r} ({name}) expected shape {expected}, got {list(value.shape)}."
            )
        return value

    def _stage(self, tensordict: TensorDictBase) -> torch.Tensor:
        key = self.tensor_keys.stage
        if tensordict.get(key, None) is None:
            return torch.full(tensordict.batch_size, int(Stage.CONTROL), dtype=torch.long, device=tensordict.device)
        stage = self._checked(tensordict, "stage", key, trailing_one=False).long()
        if stage.numel() and (stage.min() < 0 or stage.max() >= len(STAGE_NAMES)):
            raise ValueError(
                f"CoEvolutionPPOLoss: {key!r} expected values in [0, {len(STAGE_NAMES) - 1}], "
                f"got min {int(stage.min())}, max {int(stage.max())}."
            )
        return stage

    def critic_loss(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor | None]:
        """The critic's term alone: ``(loss_critic, value clip fraction or None)``.

        The same numbers as the ``keys.LOSS_CRITIC`` and ``keys.VALUE_CLIP_FRACTION`` entries
        of ``forward``, which calls it; it reads only the critic's inputs and the value
        target, so it can run beside the actor's terms (``ppo_update(critic_thread=True)``).

        Args:
            tensordict: a minibatch of any batch shape with the value target.
        """
        flat = tensordict.reshape(-1)
        self._checked(flat, "value_target", self.tensor_keys.value_target, trailing_one=True)
        loss_critic, value_clip_fraction, _ = self.loss_critic(flat)
        return loss_critic.mean() * (1.0 if self._has_critic else 0.0), value_clip_fraction

    def forward(self, tensordict: TensorDictBase, critic: bool = True) -> TensorDictBase:
        """Computes the losses and diagnostics on a minibatch.

        Args:
            tensordict: a minibatch of any batch shape holding the advantage (else the
                value estimator computes it, which needs ``"next"``), the value target,
                the stored log-probabilities and samples, the stage and whatever the
                actor and the critic read.
            critic: compute the critic's term (``keys.LOSS_CRITIC``,
                ``keys.VALUE_CLIP_FRACTION``); ``False`` leaves both out (a caller that
                computes ``critic_loss`` itself, e.g. in another thread).

        Returns:
            A TensorDict with no batch dimension holding ``out_keys`` (less the critic's
            entries with ``critic=False``).
        """
        tk = self.tensor_keys
        tensordict = tensordict.clone(False)
        if tensordict.get(tk.advantage, None) is None:
            if tensordict.get((keys.NEXT, tk.reward), None) is None:
                raise KeyError(
                    f"CoEvolutionPPOLoss: the key {tk.advantage!r} (advantage) is missing, and without "
                    f"{(keys.NEXT, tk.reward)!r} the value estimator cannot compute it; run "
                    "loss.value_estimator on the collected batch first."
                )
            with torch.no_grad():
                self.value_estimator(tensordict)
        flat = tensordict.reshape(-1)
        size = flat.numel()
        advantage = self._checked(flat, "advantage", tk.advantage, trailing_one=True).detach().reshape(size, 1)
        self._checked(flat, "value_target", tk.value_target, trailing_one=True)
        lp_keys = [tk.sample_log_prob] if isinstance(tk.sample_log_prob, (str, tuple)) else tk.sample_log_prob
        stored = [self._checked(flat, "sample_log_prob", key, trailing_one=False) for key in lp_keys]
        stage = self._stage(flat)
        advantage = self._maybe_normalize_advantage(advantage, flat, update_norm=False)

        # ClipPPOLoss's log-prob of the stored samples; the stored per-head values are
        # summed by key (so remapped keys work), the current ones over the heads.
        log_prob, dist, _ = self._get_cur_log_prob(flat)
        log_weight = _per_sample(log_prob, size) - sum(stored[1:], stored[0]).detach()
        log_weight_clip = log_weight.clamp(*self._clip_bounds)
        adv = advantage.reshape(size)
        surrogate = torch.minimum(log_weight.exp() * adv, log_weight_clip.exp() * adv)
        entropy = _per_sample(self._get_entropy(dist, adv_shape=advantage.shape[:-1]), size)

        out = TensorDict({keys.LOSS_OBJECTIVE: -surrogate.mean()}, batch_size=[], device=surrogate.device)
        value_clip_fraction = None
        if critic:
            loss_critic, value_clip_fraction = self.critic_loss(flat)
            out.set(keys.LOSS_CRITIC, loss_critic)
        coef = self.entropy_coef.to(device=entropy.device, dtype=entropy.dtype)[stage]
        if self._has_entropy_bonus:
            out.set(keys.LOSS_ENTROPY, -(coef * entropy).mean())

        with torch.no_grad():
            log_ratio = log_weight.detach()
            kl = (log_ratio.exp() - 1.0) - log_ratio
            clipped = (log_weight_clip != log_weight).to(kl.dtype)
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
