"""Masked distributions of the actor's heads, in TorchRL's distribution protocol.

A policy's action is padded: ``N`` node rows of which only the real ones exist, three
hinge slots per node of which only the actuated ones exist, ``A`` attribute entries of
which only those in ``keys.ATTRIBUTE_MASK`` change the body. The distributions here
treat every entry outside their ``mask`` as a fixed zero: it is sampled as 0, its value
is ignored by ``log_prob`` and it adds exactly 0 to ``log_prob`` and ``entropy``, which
sum over the event dimensions (the node rows and the entries of each node).

* :class:`MaskedNormal`: diagonal Gaussian (control torques, attribute edits); usable
  on its own as a ``ProbabilisticActor``'s ``distribution_class``.
* :class:`MaskedNodeCategorical`: TorchRL's ``MaskedCategorical`` per node (structure
  choices) with the same entry mask.
* :func:`stage_distribution`: tensordict's ``CompositeDistribution`` of the three heads
  of ``CoEvolutionActor``; each head's entry mask includes "the sample is in my stage",
  so the inactive heads of a sample contribute exactly zero and the composite's summed
  log-probability is that of the sample's own stage (paper §3.2).
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDict
from tensordict.nn import CompositeDistribution
from torch import distributions as D
from torchrl.modules import MaskedCategorical

from equievo import keys
from equievo.episode import Stage

#: Logit given to invalid categorical choices (finite, so ``p log p`` stays 0, not NaN).
INVALID_LOGIT = -1.0e9
_LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)
#: Sample keys of the three heads of :func:`stage_distribution`, in stage-id order.
STAGE_SAMPLE_KEYS = (keys.STRUCTURE_ACTION, keys.ATTRIBUTE_SAMPLE, keys.ACTION_SAMPLE)


def _event_sum(x: torch.Tensor, event_dims: int) -> torch.Tensor:
    return x.sum(tuple(range(-event_dims, 0))) if event_dims else x


def _entry_mask(mask: torch.Tensor | None, shape: torch.Size, name: str) -> torch.Tensor:
    if mask is None:
        return torch.ones(shape, dtype=torch.bool)
    if mask.dtype != torch.bool:
        raise TypeError(f"{name}: expected a bool mask, got {mask.dtype}")
    try:
        return mask.expand(shape)
    except RuntimeError:
        raise ValueError(f"{name}: expected shape {list(shape)}, got {list(mask.shape)}") from None


#: The default ``sample_shape`` of :meth:`MaskedNormal.sample`: one sample.
_NO_SHAPE = torch.Size()


class MaskedNormal(D.Distribution):
    """Diagonal Gaussian whose entries outside ``mask`` are fixed zeros.

    ``log_prob`` and ``entropy`` sum over the last ``event_dims`` dimensions and only
    over the masked entries, so padding adds exactly zero and the values stored there
    do not matter; ``sample``, ``rsample``, ``mean``, ``mode`` and
    ``deterministic_sample`` are 0 outside the mask.

    Args:
        loc: ``[*B, *E]`` means.
        scale: standard deviations, broadcastable to ``loc``.
        mask: bool, broadcastable to ``loc``: the entries that exist (``None``: all).
        event_dims: how many trailing dimensions form one event (``E``). Defaults to 2
            (node rows and the entries of a node).

    Examples:
        >>> loc = torch.zeros(4, 8, 3)
        >>> mask = torch.zeros(4, 8, 3, dtype=torch.bool); mask[:, :2] = True
        >>> dist = MaskedNormal(loc, torch.ones(3), mask)
        >>> dist.log_prob(dist.sample()).shape
        torch.Size([4])
        >>> bool((dist.sample()[:, 2:] == 0).all())
        True
    """

    arg_constraints = {"loc": D.constraints.real, "scale": D.constraints.positive}
    support = D.constraints.real
    has_rsample = True

    def __init__(
        self, loc: torch.Tensor, scale: torch.Tensor, mask: torch.Tensor | None = None, event_dims: int = 2
    ) -> None:
        if not 0 <= event_dims <= loc.ndim:
            raise ValueError(f"MaskedNormal.event_dims: expected 0..{loc.ndim}, got {event_dims}")
        self.loc, self.scale = torch.broadcast_tensors(loc, scale)
        self.mask = _entry_mask(mask, self.loc.shape, "MaskedNormal.mask").to(self.loc.device)
        self.event_dims = event_dims
        split = self.loc.ndim - event_dims
        super().__init__(self.loc.shape[:split], self.loc.shape[split:], validate_args=False)

    def _log_scale(self) -> torch.Tensor:
        """``log(scale)`` at ``loc``'s shape, for ``log_prob`` and ``entropy``.

        The scale is usually a state-independent vector expanded over the batch and the
        nodes; torch's unary ``log`` on such a broadcast view runs an inner loop as long as
        the last dimension (30x slower at ``[2048, 32, 3]``), so the view is copied first.
        The values and gradients are the same bits as ``scale.log()`` (computed at each
        use, as before: one shared log would sum the two uses' gradients before dividing
        by the scale, another rounding).
        """
        return self.scale.contiguous().log()

    def _masked(self, x: torch.Tensor) -> torch.Tensor:
        return torch.where(self.mask, x, torch.zeros((), dtype=x.dtype, device=x.device))

    @property
    def mean(self) -> torch.Tensor:
        return self._masked(self.loc)

    @property
    def mode(self) -> torch.Tensor:
        return self.mean

    @property
    def deterministic_sample(self) -> torch.Tensor:
        return self.mean

    @property
    def variance(self) -> torch.Tensor:
        return self._masked(self.scale.square())

    def rsample(self, sample_shape: torch.Size = _NO_SHAPE) -> torch.Tensor:
        shape = self._extended_shape(torch.Size(sample_shape))
        eps = torch.randn(shape, dtype=self.loc.dtype, device=self.loc.device)
        return self._masked(self.loc + self.scale * eps)

    def sample(self, sample_shape: torch.Size = _NO_SHAPE) -> torch.Tensor:
        with torch.no_grad():
            return self.rsample(sample_shape)

    def log_prob(self, value: torch.Tensor) -> torch.Tensor:
        value = torch.where(self.mask, value, self.loc)  # ignored entries: no NaN, no gradient
        lp = -0.5 * ((value - self.loc) / self.scale).square() - self._log_scale() - _LOG_SQRT_2PI
        return _event_sum(self._masked(lp), self.event_dims)

    def entropy(self) -> torch.Tensor:
        return _event_sum(self._masked(0.5 + _LOG_SQRT_2PI + self._log_scale()), self.event_dims)


def valid_choices(valid: torch.Tensor) -> torch.Tensor:
    """``valid`` with choice 0 allowed on the rows that allow nothing.

    Args:
        valid: ``[..., K]`` bool.

    Returns:
        ``[..., K]`` bool with at least one True per row.
    """
    none_valid = ~valid.any(-1, keepdim=True)
    first = torch.zeros_like(valid)
    first[..., 0] = True
    return valid | (none_valid & first)


def masked_logits(logits: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """Sets invalid choices to ``INVALID_LOGIT``; rows with no valid choice keep choice 0.

    Args:
        logits: ``[B, N, K]``. valid: ``[B, N, K]`` bool.

    Returns:
        ``[B, N, K]`` masked logits.
    """
    return logits.masked_fill(~valid_choices(valid), INVALID_LOGIT)


class MaskedNodeCategorical(MaskedCategorical):
    """TorchRL's ``MaskedCategorical`` per node, with the node rows as the event.

    Choices outside ``choice_mask`` have probability 0; rows outside ``mask`` (padding,
    or a head whose stage is not the sample's) have the single choice 0, so they are
    sampled as 0 and add exactly 0 to ``log_prob`` (whatever value is stored there) and
    to ``entropy``, which sum over the last ``event_dims`` dimensions. A choice has no
    mean: ``mean`` is the mode, as the deterministic action is.

    Args:
        logits: ``[*B, *E, K]`` unnormalised log-probabilities.
        choice_mask: ``[*B, *E, K]`` bool, the valid choices (``None``: all).
        mask: ``[*B, *E]`` bool, the rows that exist (``None``: all).
        event_dims: trailing dimensions of one event. Defaults to 1 (the node rows).
    """

    def __init__(
        self,
        logits: torch.Tensor,
        choice_mask: torch.Tensor | None = None,
        mask: torch.Tensor | None = None,
        event_dims: int = 1,
    ) -> None:
        rows = logits.shape[:-1]
        if not 0 <= event_dims <= len(rows):
            raise ValueError(f"MaskedNodeCategorical.event_dims: expected 0..{len(rows)}, got {event_dims}")
        entry = _entry_mask(mask, rows, "MaskedNodeCategorical.mask").to(logits.device)
        choices = _entry_mask(choice_mask, logits.shape, "MaskedNodeCategorical.choice_mask").to(logits.device)
        super().__init__(logits=logits, mask=valid_choices(choices & entry[..., None]))
        self.entry_mask = entry
        self.event_dims = event_dims
        split = len(rows) - event_dims
        self._batch_shape, self._event_shape = rows[:split], rows[split:]

    @property
    def mean(self) -> torch.Tensor:
        return self.mode

    def log_prob(self, value: torch.Tensor) -> torch.Tensor:
        value = torch.where(self.entry_mask, value, torch.zeros_like(value)).clamp(0, self.logits.shape[-1] - 1)
        lp = super().log_prob(value)
        return _event_sum(torch.where(self.entry_mask, lp, torch.zeros_like(lp)), self.event_dims)

    def entropy(self) -> torch.Tensor:
        ent = categorical_entropy(self.logits, self.mask)
        return _event_sum(torch.where(self.entry_mask, ent, torch.zeros_like(ent)), self.event_dims)


def categorical_entropy(logits: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """Entropy over the last dimension of a masked categorical, with no NaN in its gradient.

    The arithmetic of TorchRL's ``MaskedCategorical.entropy`` (invalid or non-finite logits
    filled with the dtype's most negative value, renormalised, ``-sum(p log p)``), except that
    the invalid choices' ``p log p`` terms are dropped by a ``where`` instead of multiplied out
    as ``finfo.min * 0``: their backward multiplied ``finfo.min`` by the incoming gradient,
    which overflows to infinity and then NaN as soon as a sample's entropy gradient is larger
    than 1 in size (a loss that sums entropies, or weighs them by more than 1). The values,
    and the gradients where TorchRL's are finite, are the same bits.

    Args:
        logits: ``[..., K]`` logits. valid: ``[..., K]`` bool, the choices with probability.

    Returns:
        ``[...]`` entropies.
    """
    dropped = ~valid | ~logits.isfinite()
    filled = logits.masked_fill(dropped, torch.finfo(logits.dtype).min)
    log_p = filled - filled.logsumexp(-1, keepdim=True)
    p_log_p = torch.where(dropped, torch.zeros((), dtype=logits.dtype, device=logits.device), log_p * log_p.exp())
    return -p_log_p.sum(-1)


def stage_distribution(**params: torch.Tensor | None) -> CompositeDistribution:
    """The composite distribution of ``CoEvolutionActor``'s three heads (paper Eqs. 3, 13).

    tensordict's ``CompositeDistribution`` over :func:`stage_heads` (same arguments), with the
    batch ``*B`` as batch shape and each head keyed by its sample key (``STAGE_SAMPLE_KEYS``).

    Returns:
        A ``CompositeDistribution`` with batch shape ``*B``.
    """
    dists = stage_heads(**params)
    node_mask = params["node_mask"]
    batch = node_mask.shape[:-1]
    return CompositeDistribution.from_distributions(TensorDict(batch_size=batch, device=node_mask.device), dists)


def stage_heads(
    *,
    loc: torch.Tensor,
    scale: torch.Tensor,
    actuator_mask: torch.Tensor,
    logits: torch.Tensor,
    attribute_loc: torch.Tensor,
    attribute_scale: torch.Tensor,
    node_mask: torch.Tensor,
    structure_mask: torch.Tensor | None = None,
    attribute_mask: torch.Tensor | None = None,
    stage: torch.Tensor | None = None,
) -> dict:
    """The three heads of ``CoEvolutionActor``'s distribution, by sample key (paper Eqs. 3, 13).

    Heads, each over ``[*B, N, ...]`` with the batch ``*B`` as batch shape and keyed by
    its sample key (``STAGE_SAMPLE_KEYS``): structure (:class:`MaskedNodeCategorical`
    over ``keys.STRUCTURE_ACTION``, real nodes, choices in ``structure_mask``),
    attribute (:class:`MaskedNormal` over ``keys.ATTRIBUTE_SAMPLE``, real nodes and
    ``attribute_mask``), control (:class:`MaskedNormal` over ``keys.ACTION_SAMPLE``,
    actuated hinges of real nodes). Every head's mask also requires ``stage`` to be the
    head's stage, so a sample's summed log-probability and entropy are its own stage's.

    Args:
        loc: ``[*B, N, 3]`` control means. scale: control standard deviations.
        actuator_mask: ``[*B, N, 3]`` bool, actuated hinges.
        logits: ``[*B, N, 3]`` structure logits.
        attribute_loc: ``[*B, N, A]`` attribute means. attribute_scale: their deviations.
        node_mask: ``[*B, N]`` bool, real nodes.
        structure_mask: ``[*B, N, 3]`` bool, valid structure choices (``None``: all).
        attribute_mask: ``[*B, N, A]`` bool, attribute entries that change the body
            (``None``: all of the real nodes).
        stage: ``[*B]`` stage ids (``None``: CONTROL).

    Returns:
        ``{sample key: distribution}`` in ``STAGE_SAMPLE_KEYS`` order (the order in which
        the composite distribution samples them).

    Raises:
        ValueError: if ``attribute_mask`` does not have the attributes' shape.
    """
    batch = node_mask.shape[:-1]
    if stage is None:
        stage = torch.full(batch, int(Stage.CONTROL), dtype=torch.long, device=node_mask.device)
    if attribute_loc.shape[-1] == 0:  # no attribute head: nothing to mask
        attribute_mask = None
    if attribute_mask is not None and attribute_mask.shape != attribute_loc.shape:
        raise ValueError(
            f"{keys.ATTRIBUTE_MASK}: expected shape {list(attribute_loc.shape)}, got {list(attribute_mask.shape)}"
        )

    def in_stage(s: Stage) -> torch.Tensor:
        return node_mask & (stage == int(s))[..., None]

    attr_mask = in_stage(Stage.ATTRIBUTE)[..., None].expand(attribute_loc.shape)
    if attribute_mask is not None:
        attr_mask = attr_mask & attribute_mask
    return {
        keys.STRUCTURE_ACTION: MaskedNodeCategorical(logits, structure_mask, in_stage(Stage.STRUCTURE)),
        keys.ATTRIBUTE_SAMPLE: MaskedNormal(attribute_loc, attribute_scale, attr_mask),
        keys.ACTION_SAMPLE: MaskedNormal(loc, scale, actuator_mask & in_stage(Stage.CONTROL)[..., None]),
    }
