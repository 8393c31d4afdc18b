"""An option table (:class:`s2p2_edge.options.Options`) as argparse arguments, and back: the values the
command line gave, merged with a ``--config`` TOML file and the defaults by the table itself."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any, Callable

from ..options import FLAG, LIST, OPTIONAL, Option, Options


def argument_type(parse: Callable[[str], Any]) -> Callable[[str], Any]:
    """A library parser (its ValueError says why) as an argparse type: the ValueError becomes argparse's
    one-line error with the parser's own message (argparse would say only 'invalid value')."""

    def convert(text: str) -> Any:
        try:
            return parse(text)
        except ValueError as err:
            raise argparse.ArgumentTypeError(str(err)) from None

    convert.__name__ = getattr(parse, "__name__", "value")
    return convert


def _help(option: Option) -> str:
    default = option.default
    shown = ",".join(map(str, default)) if isinstance(default, (list, tuple)) else str(default)
    return option.help.replace("%(default)s", shown).replace("%", "%%")


def add_options(
    parser: argparse.ArgumentParser,
    options: Options | list[Option],
    groups: dict[str, str] | None = None,
    config: bool = False,
    defaults: bool = False,
) -> argparse.ArgumentParser:
    """Every option of ``options`` as an argument of ``parser`` (under its group's heading, described by
    ``groups``), and with ``config`` a ``--config FILE`` option. Without ``defaults`` no argument has an
    argparse default: the namespace holds what the command line gave, and :func:`resolve` adds the file's and
    the defaults; with it (a command without --config) the namespace holds every option's value, and an option
    the table requires is required on the command line."""
    headings: dict[str, Any] = {}
    for option in options:
        where: Any = parser
        if option.group is not None:
            if option.group not in headings:
                headings[option.group] = parser.add_argument_group(option.group, (groups or {}).get(option.group))
            where = headings[option.group]
        kwargs: dict[str, Any] = {
            "dest": option.target,
            "help": _help(option),
            "default": (list(option.default or []) if option.kind == LIST else option.default)
            if defaults
            else argparse.SUPPRESS,
        }
        if defaults and option.required:
            kwargs["required"] = True
        if option.metavar is not None:
            kwargs["metavar"] = option.metavar
        if option.kind == FLAG:
            kwargs["action"] = "store_true"
        else:
            kwargs["type"] = argument_type(option.parse) if option.parse is not None else None
            if option.kind == LIST:
                kwargs["action"] = "append"
            elif option.kind == OPTIONAL:
                kwargs.update(nargs="?", const=option.const)
            allowed = option.allowed()
            if allowed is not None:
                kwargs["choices"] = list(allowed)
        where.add_argument(option.flag, *option.aliases, **kwargs)
    if config:
        parser.add_argument(
            "--config",
            metavar="FILE",
            type=Path,
            default=None,
            help="read options from this TOML file (keys: the long option names with dashes as "
            "underscores); flags on the command line override it",
        )
    return parser


def given(args: argparse.Namespace, options: Options) -> dict[str, Any]:
    """The options the command line gave, by target name."""
    return {o.target: getattr(args, o.target) for o in options if hasattr(args, o.target)}


def resolve(args: argparse.Namespace, options: Options) -> dict[str, Any]:
    """Every option's value: the command line's over ``--config``'s file over the defaults (a UsageError for a
    file serve cannot read, naming the key)."""
    return options.resolve(getattr(args, "config", None), given(args, options))
