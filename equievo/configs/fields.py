"""Declared ranges of config fields and the one function that checks them.

Every field of the config dataclasses is made with :func:`setting`, which stores its
admissible values in the field's metadata: bounds (``ge``, ``gt``, ``le``, ``lt``), a
set of ``choices``, a tuple ``length`` and an ``order`` between its two entries (and an
optional ``help`` text, which ``--help`` shows instead of the docstring's).
:func:`check_section` walks a section's fields and raises :class:`ConfigError` naming the
dotted key, the expected range and the value received. Floats are always required to be
finite, so ``task.goal_radius=nan`` is refused when the config is built.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import Any, Literal

_BOUNDS = {"ge": (">=", float.__ge__), "gt": (">", float.__gt__), "le": ("<=", float.__le__), "lt": ("<", float.__lt__)}


class ConfigError(ValueError):
    """An unknown config key, task, method or preset, or a value out of its range."""


def setting(
    default: Any,
    *,
    ge: float | None = None,
    gt: float | None = None,
    le: float | None = None,
    lt: float | None = None,
    choices: Sequence[Any] | None = None,
    length: int | None = None,
    order: Literal["<", "<="] | None = None,
    help: str | None = None,
) -> Any:
    """A dataclass field with its admissible values in the metadata.

    Args:
        default: the default value (a tuple for sequence fields).
        ge: least value allowed (of every entry for a tuple field).
        gt: every value must be greater than this.
        le: largest value allowed.
        lt: every value must be less than this.
        choices: the allowed values of a text field.
        length: the number of entries of a tuple field.
        order: ``"<"`` or ``"<="`` between the two entries of a ``(low, high)`` field.
        help: the field's one-line help (``--help``); default: its entry in the
            ``Attributes:`` section of its dataclass's docstring (:mod:`equievo.configs.help`).

    Returns:
        A ``dataclasses.field``.
    """
    rules = {"ge": ge, "gt": gt, "le": le, "lt": lt, "choices": choices, "length": length, "order": order, "help": help}
    return dataclasses.field(default=default, metadata={k: v for k, v in rules.items() if v is not None})


def _check_number(key: str, value: Any, rules: dict[str, Any]) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return
    limits = " and ".join(f"{_BOUNDS[name][0]} {rules[name]}" for name in _BOUNDS if name in rules)
    if isinstance(value, float) and not math.isfinite(value):
        raise ConfigError(f"{key}: expected a finite number{' ' + limits if limits else ''}, got {value}.")
    for name, (_, holds) in _BOUNDS.items():
        if name in rules and not holds(float(value), float(rules[name])):
            raise ConfigError(f"{key}: expected a number {limits}, got {value}.")


def check_value(key: str, value: Any, rules: dict[str, Any]) -> Any:
    """Checks one field's value against its rules; returns it with lists made tuples.

    Args:
        key: the dotted key, for the error message.
        value: the value (``None`` passes: ``X | None`` fields mean "unset").
        rules: the field's metadata from :func:`setting`.

    Returns:
        The value, a list converted to a tuple.

    Raises:
        ConfigError: naming ``key``, the expected range and ``value``.
    """
    if value is None:
        return None
    if "choices" in rules and value not in rules["choices"]:
        raise ConfigError(f"{key}: expected one of {list(rules['choices'])}, got {value!r}.")
    if isinstance(value, (list, tuple)):
        value = tuple(value)
        if "length" in rules and len(value) != rules["length"]:
            raise ConfigError(f"{key}: expected {rules['length']} values, got {len(value)}: {list(value)}.")
        for item in value:
            try:
                _check_number(key, item, rules)
            except ConfigError as error:
                raise ConfigError(f"{error} (in {list(value)})") from None
        if rules.get("order") == "<" and not value[0] < value[1]:
            raise ConfigError(f"{key}: expected (low, high) with low < high, got {list(value)}.")
        if rules.get("order") == "<=" and not value[0] <= value[1]:
            raise ConfigError(f"{key}: expected (low, high) with low <= high, got {list(value)}.")
        return value
    _check_number(key, value, rules)
    return value


def check_section(section: Any, prefix: str) -> None:
    """Checks every field of a config dataclass in place (lists become tuples).

    Args:
        section: a config dataclass instance (e.g. a ``TaskConfig``).
        prefix: its dotted key in the whole config (``"task"``; ``""`` for the top level).

    Raises:
        ConfigError: on the first field out of its range.
    """
    for field in dataclasses.fields(section):
        value = getattr(section, field.name)
        if dataclasses.is_dataclass(value):
            continue
        key = f"{prefix}.{field.name}" if prefix else field.name
        setattr(section, field.name, check_value(key, value, dict(field.metadata)))
