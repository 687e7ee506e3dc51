"""Per-field help of the config: every dotted key, its default, its range and its docstring line.

The help of a field is its ``help=`` in :func:`~equievo.configs.fields.setting` when given,
else its entry in the ``Attributes:`` section of its dataclass's Google-style docstring
(the one place the configs document their fields; a subclass's section adds to its
bases'). :func:`config_help` renders the whole :class:`~equievo.configs.schema.Config` as
text, the ``task`` section's fields of every task class (:data:`~equievo.configs.task.TASK_CONFIGS`)
included, each one a task alone takes marked with its tasks; the primary configs put it into Hydra's
``--help`` (``hydra.help.template``, :func:`hydra_help_template`).
"""

from __future__ import annotations

import dataclasses
import inspect
import re
import textwrap
from typing import Any

from equievo.configs.schema import Config
from equievo.configs.task import TASK_CONFIGS, TaskConfig

_ATTRIBUTE = re.compile(r"^(\w+)(?: \([^)]*\))?: ?(.*)$")
_RULE_TEXT = {"ge": ">=", "gt": ">", "le": "<=", "lt": "<"}
_ROLE = re.compile(r":\w+:`~?([^`]+)`")


def plain_text(text: str) -> str:
    """A docstring line as terminal text: reST roles and inline-literal marks dropped."""
    return _ROLE.sub(r"\1", text).replace("``", "")


def docstring_attributes(cls: type) -> dict[str, str]:
    """``{field: one-line help}`` from the ``Attributes:`` sections of the docstrings of
    ``cls`` and its bases (a subclass's entry wins).

    A description that runs over several indented lines is joined into one line.
    """
    out: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if klass is not object:
            out.update(_own_attributes(klass))
    return out


def _own_attributes(cls: type) -> dict[str, str]:
    doc = cls.__doc__ and inspect.cleandoc(cls.__doc__) or ""
    lines = doc.splitlines()
    try:
        start = next(i for i, line in enumerate(lines) if line.strip() == "Attributes:") + 1
    except StopIteration:
        return {}
    out: dict[str, str] = {}
    current, indent = None, None
    for line in lines[start:]:
        if not line.strip():
            continue
        width = len(line) - len(line.lstrip())
        if width == 0:  # the next section
            break
        indent = width if indent is None else indent
        match = _ATTRIBUTE.match(line.strip())
        if width == indent and match:
            current = match.group(1)
            out[current] = match.group(2).strip()
        elif current is not None:
            out[current] = f"{out[current]} {line.strip()}".strip()
    return out


def _rules(metadata: Any) -> str:
    parts = [f"{_RULE_TEXT[k]} {metadata[k]}" for k in _RULE_TEXT if k in metadata]
    if "choices" in metadata:
        parts.append("one of " + ", ".join(str(c) for c in metadata["choices"]))
    if "length" in metadata:
        parts.append(f"{metadata['length']} values")
    if "order" in metadata:
        parts.append(f"low {metadata['order']} high")
    return "; ".join(parts)


def _default(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, (tuple, list)):
        return "[" + ",".join(_default(v) for v in value) + "]"
    return str(value) if value != "" else "''"


def field_help(section: Any = None, prefix: str = "") -> list[tuple[str, str, str, str]]:
    """``(dotted key, default, range, help)`` of every field of ``section`` and its sub-sections.

    Args:
        section: a config dataclass instance (default: ``Config()``, every field's default),
            or a config dataclass (its fields' declared defaults; no sub-sections).
        prefix: the dotted key of ``section`` (``""`` for the top level).
    """
    section = Config() if section is None else section
    docs = docstring_attributes(section if isinstance(section, type) else type(section))
    rows: list[tuple[str, str, str, str]] = []
    nested = []
    for field in dataclasses.fields(section):
        value = field.default if isinstance(section, type) else getattr(section, field.name)
        key = f"{prefix}.{field.name}" if prefix else field.name
        if dataclasses.is_dataclass(value):
            nested.append((value, key))
            continue
        text = plain_text(field.metadata.get("help") or docs.get(field.name, ""))
        rows.append((key, _default(value), _rules(field.metadata), text))
    for value, key in nested:
        rows.extend(task_field_help(value, key) if isinstance(value, TaskConfig) else field_help(value, key))
    return rows


def task_field_help(section: TaskConfig, prefix: str) -> list[tuple[str, str, str, str]]:
    """:func:`field_help` of a task section, then the fields of the other task classes; the
    help of a field that not every task takes starts with the tasks that do."""
    rows = field_help(section, prefix)
    have = {row[0] for row in rows}
    for cls in dict.fromkeys(TASK_CONFIGS.values()):
        rows.extend(row for row in field_help(cls, prefix) if row[0] not in have)
        have = {row[0] for row in rows}
    out = []
    for key, default, rules, text in rows:
        field = key.rsplit(".", 1)[1]
        tasks = [name for name, cls in TASK_CONFIGS.items() if field in {f.name for f in dataclasses.fields(cls)}]
        out.append((key, default, rules, text if len(tasks) == len(TASK_CONFIGS) else f"({', '.join(tasks)}) {text}"))
    return out


def config_help(width: int = 100) -> str:
    """Every config field as ``key=default  (range)`` and its help below it, wrapped to ``width``."""
    lines = []
    section = None
    for key, default, rules, text in field_help():
        head = key.split(".")[0] if "." in key else ""
        if head != section:
            section = head
            lines.append(f"-- {head or 'top level'} --")
        lines.append(f"  {key}={default}" + (f"  ({rules})" if rules else ""))
        lines.extend(textwrap.wrap(text, width, initial_indent="      ", subsequent_indent="      "))
    return "\n".join(lines)


def hydra_help_template() -> str:
    """Hydra's ``--help`` page: its config groups, then every field with its help (an
    interpolation-like ``${`` in a help text is escaped: OmegaConf reads the template)."""
    fields = config_help().replace("${", "\\${")
    return (
        "${hydra.help.header}\n"
        "== Configuration groups ==\n"
        "Compose your configuration from those groups (group=option)\n\n"
        "$APP_CONFIG_GROUPS\n\n"
        "== Fields ==\n"
        "Override any of them with key=value (Hydra syntax: network.value_mlp=[128,64], ppo.clip_value=null);\n"
        "Defaults shown are the schema's: the task=, preset= and method= groups set their own\n"
        "(--cfg job prints the composed config).\n\n"
        f"{fields}\n\n"
        "${hydra.help.footer}\n"
    )


__all__ = ["config_help", "docstring_attributes", "field_help", "hydra_help_template", "plain_text"]
