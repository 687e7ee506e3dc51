"""Typed ``key=value`` overrides and dict round trips for nested config dataclasses.

The field annotations of the dataclasses are the schema: a command-line string is
converted to the annotated type (``int``, ``float``, ``bool``, ``str``,
``Literal[...]``, ``X | None``, ``tuple[X, ...]``), and a dict read back from a
checkpoint or a JSON file is checked against it. Errors name the key, the expected
type or choices and the value received.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from collections.abc import Mapping, Sequence
from typing import Any, Literal, Union

_TRUE = ("true", "1", "yes", "on")
_FALSE = ("false", "0", "no", "off")


class ConfigError(ValueError):
    """An unknown config key, task, method or preset, or a value of the wrong type."""


def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _describe(tp: Any) -> str:
    origin = typing.get_origin(tp)
    if origin is Literal:
        return "one of " + ", ".join(repr(c) for c in typing.get_args(tp))
    if origin in (Union, types.UnionType):
        return " or ".join(_describe(a) for a in typing.get_args(tp))
    if origin is tuple:
        return f"comma-separated {_describe(typing.get_args(tp)[0])} values"
    if tp is type(None):
        return "none"
    return getattr(tp, "__name__", str(tp))


def field_names(cls: type, prefix: str = "") -> list[str]:
    """All settable dotted keys of a (nested) config dataclass.

    Args:
        cls: a dataclass type.
        prefix: prepended to every key.

    Returns:
        The dotted keys, sections expanded into their fields.
    """
    names = []
    for name, tp in _hints(cls).items():
        if dataclasses.is_dataclass(tp):
            names += field_names(tp, f"{prefix}{name}.")
        else:
            names.append(f"{prefix}{name}")
    return names


def convert_text(text: str, tp: Any, key: str) -> Any:
    """Converts a command-line string to the annotated type ``tp``.

    Args:
        text: the value as typed by the user.
        tp: the field's type annotation.
        key: the dotted key, for error messages.

    Returns:
        The typed value.

    Raises:
        ConfigError: if ``text`` is not a valid ``tp``.
    """
    origin = typing.get_origin(tp)
    bad = ConfigError(f"{key}: expected {_describe(tp)}, got {text!r}.")
    if origin in (Union, types.UnionType):
        args = typing.get_args(tp)
        if type(None) in args and text.strip().lower() in ("none", "null"):
            return None
        for arg in args:
            if arg is type(None):
                continue
            try:
                return convert_text(text, arg, key)
            except ConfigError:
                continue
        raise bad
    if origin is Literal:
        for choice in typing.get_args(tp):
            if str(choice) == text.strip():
                return choice
        raise bad
    if origin is tuple:
        item_type = typing.get_args(tp)[0]
        body = text.strip().strip("()[]").strip()
        if not body:
            return ()
        return tuple(convert_text(part.strip(), item_type, key) for part in body.split(","))
    if dataclasses.is_dataclass(tp):
        raise ConfigError(
            f"{key}: is a section, not a value; set one of its fields, e.g. "
            f"{field_names(tp, key + '.')[0]}=..."
        )
    if tp is bool:
        low = text.strip().lower()
        if low in _TRUE:
            return True
        if low in _FALSE:
            return False
        raise bad
    if tp is str:
        return text
    if tp is float:
        try:
            return float(text.strip())
        except ValueError:
            raise bad from None
    if tp is int:
        try:
            return int(text.strip())
        except ValueError:
            pass
        try:  # "5e4" is an int when it is integral
            as_float = float(text.strip())
        except ValueError:
            raise bad from None
        if as_float.is_integer():
            return int(as_float)
        raise bad
    raise TypeError(f"{key}: unsupported config annotation {tp!r}.")


def check_value(value: Any, tp: Any, key: str) -> Any:
    """Checks (and lightly coerces) an already-typed value against ``tp``.

    Lists become tuples, ints become floats where a float is expected, and mappings
    become nested dataclasses.

    Args:
        value: the value, e.g. read from a dict.
        tp: the field's type annotation.
        key: the dotted key, for error messages.

    Returns:
        The checked value.

    Raises:
        ConfigError: if ``value`` does not match ``tp``.
    """
    origin = typing.get_origin(tp)
    bad = ConfigError(f"{key}: expected {_describe(tp)}, got {value!r}.")
    if origin in (Union, types.UnionType):
        args = typing.get_args(tp)
        if value is None:
            if type(None) in args:
                return None
            raise bad
        for arg in args:
            if arg is type(None):
                continue
            try:
                return check_value(value, arg, key)
            except ConfigError:
                continue
        raise bad
    if origin is Literal:
        if value in typing.get_args(tp) and not isinstance(value, bool):
            return value
        raise bad
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise bad
        return tuple(check_value(v, typing.get_args(tp)[0], key) for v in value)
    if dataclasses.is_dataclass(tp):
        if isinstance(value, tp):
            return value
        if not isinstance(value, Mapping):
            raise bad
        return dataclass_from_dict(tp, value, key)
    if tp is bool:
        if isinstance(value, bool):
            return value
        raise bad
    if tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        raise bad
    if tp is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
        raise bad
    if tp is str:
        if isinstance(value, str):
            return value
        raise bad
    raise TypeError(f"{key}: unsupported config annotation {tp!r}.")


def dataclass_from_dict(cls: type, data: Mapping[str, Any], where: str = "config") -> Any:
    """Builds a (nested) dataclass from a dict, checking keys and types.

    Missing keys keep their defaults.

    Args:
        cls: the dataclass type.
        data: field name -> value (nested sections as dicts).
        where: the dotted path of ``data``, for error messages.

    Returns:
        An instance of ``cls``.

    Raises:
        ConfigError: on an unknown key or a badly typed value.
    """
    hints = _hints(cls)
    unknown = sorted(set(data) - set(hints))
    if unknown:
        raise ConfigError(
            f"{where}: unknown key(s) {unknown}; valid keys are {sorted(hints)}."
        )
    kwargs = {name: check_value(value, hints[name], f"{where}.{name}") for name, value in data.items()}
    return cls(**kwargs)


def _resolve(obj: Any, dotted: str) -> tuple[Any, str, Any]:
    """Walks ``a.b.c`` down nested dataclasses; returns ``(parent, field, annotation)``."""
    parts = dotted.split(".")
    target = obj
    for depth, part in enumerate(parts):
        hints = _hints(type(target))
        if part not in hints:
            section = ".".join(parts[:depth]) or "top level"
            valid = field_names(type(target), ".".join(parts[:depth]) + "." if depth else "")
            raise ConfigError(
                f"unknown config key {dotted!r} ({part!r} is not a field of the {section}); "
                f"valid keys: {', '.join(valid)}."
            )
        if depth == len(parts) - 1:
            return target, part, hints[part]
        target = getattr(target, part)
        if not dataclasses.is_dataclass(target):
            raise ConfigError(f"unknown config key {dotted!r}: {part!r} is a value, not a section.")
    raise AssertionError("unreachable")


def set_from_text(obj: Any, dotted: str, text: str) -> None:
    """Sets ``obj.<dotted>`` from a command-line string, converting its type.

    Args:
        obj: a (nested) dataclass instance, modified in place.
        dotted: e.g. ``"ppo.lr_policy"``.
        text: e.g. ``"1e-4"``.

    Raises:
        ConfigError: on an unknown key or a bad value.
    """
    parent, name, tp = _resolve(obj, dotted)
    setattr(parent, name, convert_text(text, tp, dotted))


def set_value(obj: Any, dotted: str, value: Any) -> None:
    """Sets ``obj.<dotted>`` from a typed value (presets, registries), checking it."""
    parent, name, tp = _resolve(obj, dotted)
    setattr(parent, name, check_value(value, tp, dotted))


def parse_overrides(args: Sequence[str]) -> list[tuple[str, str]]:
    """Splits ``["a=1", "b.c=x"]`` into ``[("a", "1"), ("b.c", "x")]``.

    Args:
        args: the command-line arguments.

    Returns:
        ``(key, text)`` pairs in order.

    Raises:
        ConfigError: if an argument has no ``=`` or an empty key.
    """
    pairs = []
    for arg in args:
        key, sep, text = arg.partition("=")
        key = key.strip().lstrip("-")
        if not sep or not key:
            raise ConfigError(f"expected key=value (e.g. ppo.lr_policy=1e-4), got {arg!r}.")
        pairs.append((key, text))
    return pairs
