"""``key=value`` command lines of the example scripts that are not Hydra apps, with ``--help``.

A script declares its arguments once, as ``key -> (default, one-line help)``;
:func:`parse_key_values` reads ``argv`` over the defaults and :func:`help_text` lists
every key with its default and help (the scripts print it for ``-h`` / ``--help``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

#: ``key -> (default, one-line help)``.
Arguments = Mapping[str, tuple[str, str]]
HELP_FLAGS: frozenset[str] = frozenset({"-h", "--help", "help"})


def wants_help(argv: Sequence[str]) -> bool:
    """Whether ``argv`` asks for the help (``-h``, ``--help`` or ``help``)."""
    return any(a in HELP_FLAGS for a in argv)


def help_text(usage: str, arguments: Arguments, epilog: str = "") -> str:
    """The usage line, then one line per key: ``key=<default>  help``.

    Args:
        usage: the usage line.
        arguments: ``key -> (default, help)``.
        epilog: text after the keys.

    Returns:
        The help text.
    """
    width = max((len(f"{k}={d!s}") for k, (d, _) in arguments.items()), default=0)
    lines = [usage, "", "keys (key=value; shown with the default):"]
    lines += [f"  {f'{k}={d}':<{width}}  {h}" for k, (d, h) in arguments.items()]
    return "\n".join([*lines, *(["", epilog] if epilog else [])])


def parse_key_values(argv: Sequence[str], arguments: Arguments, script: str) -> dict[str, str]:
    """``key=value`` items over the declared defaults.

    Args:
        argv: the command-line items.
        arguments: ``key -> (default, help)``.
        script: the script's name, for the error.

    Returns:
        key -> value (a string, the default where not given).

    Raises:
        SystemExit: naming the item, on an unknown key or an item without ``=``.
    """
    args = {k: d for k, (d, _) in arguments.items()}
    for item in argv:
        key, sep, value = item.partition("=")
        if not sep or key not in arguments:
            raise SystemExit(
                f"{script}: unknown argument {item!r}; expected key=value with key in {sorted(arguments)}"
                " (--help lists them)"
            )
        args[key] = value
    return args
