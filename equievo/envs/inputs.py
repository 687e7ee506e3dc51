"""Checking and taking the inputs of a task env: constructor arguments and step entries.

``resolve_morphologies`` turns the ``morphology`` argument into one ``Morphology`` per
batch element; ``check_batch_size``, ``check_positive`` and ``check_nonnegative`` check
constructor arguments; ``step_entry`` reads an
entry of a step's input TensorDict and refuses a missing key or a wrong shape with an
error that names the key, the expected and the actual shape (a raw broadcast error, or
``None`` read as a tensor, would name neither); ``select_rows`` merges two flat
TensorDicts row by row.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey

from equievo.envs.morphology.presets import preset
from equievo.envs.morphology.tree import Morphology


def resolve_morphologies(morphology, batch: int) -> list[Morphology]:
    """One ``Morphology`` per batch element from a preset name, a ``Morphology`` or a list of them.

    Raises:
        ValueError: a list of the wrong length, or an item that is neither.
    """
    if isinstance(morphology, str):
        base = preset(morphology)
        return [base] * batch
    if isinstance(morphology, Morphology):
        return [morphology] * batch
    if isinstance(morphology, Sequence):
        items = list(morphology)
        if len(items) != batch:
            raise ValueError(f"argument 'morphology': expected {batch} morphologies (batch size), got {len(items)}")
        out = []
        for i, item in enumerate(items):
            if isinstance(item, str):
                item = preset(item)
            if not isinstance(item, Morphology):
                raise ValueError(f"argument 'morphology'[{i}]: expected a Morphology or preset name, got {type(item)}")
            out.append(item)
        return out
    raise ValueError(
        f"argument 'morphology': expected a preset name, a Morphology or a list of them, got {type(morphology)}"
    )


def check_positive(name: str, value, integer: bool = False) -> None:
    """Raises ``ValueError`` naming argument ``name`` unless ``value`` is finite and > 0 (an int if ``integer``)."""
    if integer and (not isinstance(value, int) or isinstance(value, bool)):
        raise ValueError(f"argument {name!r}: expected a positive int, got {value!r}")
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"argument {name!r}: expected a finite positive value, got {value!r}")


def check_batch_size(batch_size: Sequence[int] | torch.Size) -> torch.Size:
    """``batch_size`` as a ``torch.Size``; raises ``ValueError`` unless it is ``[B]`` with ``B >= 1``."""
    batch_size = torch.Size(batch_size)
    if len(batch_size) != 1 or batch_size[0] < 1:
        raise ValueError(f"argument 'batch_size': expected [B] with B >= 1, got {list(batch_size)}")
    return batch_size


def check_nonnegative(**values) -> None:
    """Raises ``ValueError`` naming the first argument ``name=value`` whose value is not finite and >= 0."""
    for name, value in values.items():
        if not (math.isfinite(value) and value >= 0):
            raise ValueError(f"argument {name!r}: expected a finite value >= 0, got {value!r}")


def step_entry(tensordict: TensorDictBase, key: NestedKey, shape: Sequence[int], required: bool = True):
    """The entry ``key`` of a step's input, checked against ``shape``.

    Args:
        tensordict: the step's input.
        key: the entry (an action key).
        shape: the expected shape (the action spec's).
        required: raise when the entry is missing; ``False``: return ``None`` then.

    Returns:
        The tensor (as stored), or ``None`` when it is missing and not ``required``.

    Raises:
        KeyError: the entry is missing and ``required`` (names the key and the shape).
        ValueError: the entry's shape is not ``shape`` (names the key, both shapes).
    """
    expected = list(shape)
    value = tensordict.get(key, None)
    if value is None:
        if required:
            raise KeyError(f"{key}: missing from the step input (expected shape {expected})")
        return None
    if list(value.shape) != expected:
        raise ValueError(f"{key}: expected shape {expected}, got {list(value.shape)}")
    return value


def select_rows(keep: torch.Tensor, td: TensorDictBase, other: TensorDictBase) -> TensorDict:
    """``td.where(keep, other)`` for flat TensorDicts of tensors, one ``torch.where`` per leaf.

    Args:
        keep: ``[B]`` bool, rows taken from ``td`` (the others from ``other``).
        td: flat ``[B]`` TensorDict.
        other: flat ``[B]`` TensorDict with (at least) ``td``'s keys.
    """
    rows = keep.view(-1)
    out = {}
    for name, value in td.items():
        out[name] = torch.where(rows.view((-1,) + (1,) * (value.dim() - 1)), value, other.get(name))
    return TensorDict._new_unsafe(out, batch_size=td.batch_size, device=td.device)


__all__ = [
    "check_batch_size",
    "check_nonnegative",
    "check_positive",
    "resolve_morphologies",
    "select_rows",
    "step_entry",
]
