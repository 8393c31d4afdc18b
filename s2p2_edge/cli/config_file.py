"""``--config FILE``: a subcommand's options from a TOML file, with the command line still in charge.

The file's keys are the subcommand's long option names with dashes as underscores (``--zenoh-config``
is ``zenoh_config``), each at the top level, with the value as it would be typed, in its natural TOML
type::

    model = "/opt/s2p2-edge/models/i3rs.onnx"
    camera = "realsense"
    deadline = 0.3                   # an option that takes a number: a TOML integer or float
    multicast_scouting = false       # an on/off flag: a TOML boolean
    connect = ["tcp/10.0.0.2:7447"]  # an option that may be repeated: a TOML array

Every value is checked the way the command line checks it (the option's own type and choices), an
unknown key or a value of the wrong type is a :class:`~s2p2_edge.errors.UsageError`, and the values
become the parser's defaults, so a flag on the command line overrides the file; a repeated option
given on the command line replaces the file's list rather than extending it. An option the parser
declares required is no longer required once the file gives it. An on/off flag set to true in the file
cannot be switched off on the command line (the flags have no --no-... form): leave such keys false or
out of the file when they should be chosen per run.

TOML is read with :mod:`tomllib` (Python >= 3.11) or, on Python 3.10, the ``tomli`` package.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from ..errors import UsageError

#: Options that make no sense in a file: they act, they do not configure.
_SKIPPED = {"help", "version", "config"}


def _load_toml(path: Path) -> dict:
    try:
        import tomllib as toml
    except ImportError:  # Python 3.10
        try:
            import tomli as toml
        except ImportError:
            raise UsageError(f"cannot read {path}: TOML config files need Python >= 3.11 or the tomli package "
                             "(pip install tomli)") from None
    try:
        with open(path, "rb") as fh:
            return toml.load(fh)
    except FileNotFoundError:
        raise UsageError(f"config file {path} does not exist") from None
    except IsADirectoryError:
        raise UsageError(f"config file {path} is a directory") from None
    except PermissionError:
        raise UsageError(f"config file {path} is not readable (permission denied)") from None
    except toml.TOMLDecodeError as err:
        raise UsageError(f"config file {path} is not valid TOML: {err}") from None
    except UnicodeDecodeError as err:  # TOML is UTF-8: random bytes, UTF-16 text
        raise UsageError(f"config file {path} is not UTF-8 text (TOML files are UTF-8): {err.reason} at byte "
                         f"{err.start}") from None
    except OSError as err:  # e.g. a device or a FIFO that cannot be read
        raise UsageError(f"cannot read config file {path}: {err.strerror or err}") from None


def config_options(parser: argparse.ArgumentParser) -> dict[str, argparse.Action]:
    """{file key: action} for every long option of ``parser`` a config file may set."""
    options: dict[str, argparse.Action] = {}
    for action in parser._actions:  # argparse offers no public way to list its actions
        longs = [s for s in action.option_strings if s.startswith("--")]
        if not longs or action.dest == argparse.SUPPRESS:
            continue
        key = longs[0][2:].replace("-", "_")
        if key in _SKIPPED or isinstance(action, (argparse._HelpAction, argparse._VersionAction)):
            continue
        options[key] = action
    return options


def _is_flag(action: argparse.Action) -> bool:
    return action.nargs == 0 and isinstance(action.const, bool)


def _takes_list(action: argparse.Action) -> bool:
    return isinstance(action, argparse._AppendAction) or action.nargs in ("*", "+") or isinstance(action.nargs, int)


def _kind(value: Any) -> str:
    return {bool: "a boolean", int: "an integer", float: "a number", str: "a string", list: "an array",
            dict: "a table"}.get(type(value), type(value).__name__)


def _convert_one(key: str, action: argparse.Action, value: Any, where: str) -> Any:
    if isinstance(value, bool) or isinstance(value, (list, dict)):
        raise UsageError(f"{where}: {key} must be {_expected(action)}, not {_kind(value)}")
    if action.type is None:
        if not isinstance(value, str):
            raise UsageError(f"{where}: {key} must be a string, not {_kind(value)}")
        converted = value
    elif isinstance(value, (str, int, float)):
        try:
            converted = action.type(str(value))
        except (argparse.ArgumentTypeError, ValueError, TypeError) as err:
            raise UsageError(f"{where}: {key} = {value!r} is not valid: {err}") from None
        if not isinstance(value, str) and not isinstance(converted, (int, float)):
            raise UsageError(f"{where}: {key} must be a string, not {_kind(value)}")
    else:
        raise UsageError(f"{where}: {key} must be {_expected(action)}, not {_kind(value)}")
    if action.choices is not None and converted not in action.choices:
        raise UsageError(f"{where}: {key} = {value!r} is not one of {', '.join(map(str, action.choices))}")
    return converted


def _expected(action: argparse.Action) -> str:
    if _is_flag(action):
        return "a boolean"
    if _takes_list(action):
        return "an array"
    if action.type in (int, float) or getattr(action.type, "__name__", "") in ("positive_int", "positive_float"):
        return "a number"
    return "a string"


def _convert(key: str, action: argparse.Action, value: Any, where: str) -> Any:
    if _is_flag(action):
        if not isinstance(value, bool):
            raise UsageError(f"{where}: {key} must be a boolean (true or false), not {_kind(value)}")
        # store_true stores const when given: a file saying `realtime = true` is the flag given.
        return value if action.const is True else not value
    if _takes_list(action):
        if not isinstance(value, list):
            raise UsageError(f"{where}: {key} must be an array, e.g. {key} = [\"...\"], not {_kind(value)}")
        items = [_convert_one(f"{key}[{i}]", action, v, where) for i, v in enumerate(value)]
        if isinstance(action.nargs, int) and len(items) != action.nargs:
            raise UsageError(f"{where}: {key} must have {action.nargs} items, it has {len(items)}")
        if action.nargs == "+" and not items:
            raise UsageError(f"{where}: {key} must not be empty")
        return items
    return _convert_one(key, action, value, where)


class _ReplacingAppend(argparse._AppendAction):
    """An append action whose first use on the command line replaces the default (the file's list)."""

    def __call__(self, parser, namespace, values, option_string=None):
        if getattr(namespace, self.dest, None) is self.default:
            setattr(namespace, self.dest, [])
        super().__call__(parser, namespace, values, option_string)


def apply_config_file(parser: argparse.ArgumentParser, path: str | Path) -> None:
    """Make the options in TOML file ``path`` the defaults of ``parser`` (see the module docstring).

    Raises :class:`UsageError` for an unreadable file, invalid TOML, an unknown key (naming the key and
    listing the valid ones) or a value of the wrong type; nothing is applied then.
    """
    path = Path(path)
    data = _load_toml(path)
    options = config_options(parser)
    unknown = sorted(k for k in data if k not in options)
    if unknown:
        raise UsageError(f"{path}: unknown key{'s' if len(unknown) > 1 else ''} {', '.join(unknown)}; "
                         f"valid keys: {', '.join(sorted(options))}")
    defaults = {}
    for key, value in data.items():
        action = options[key]
        defaults[action.dest] = _convert(key, action, value, str(path))
    for key in data:
        action = options[key]
        action.default = defaults[action.dest]
        action.required = False
        if type(action) is argparse._AppendAction:
            action.__class__ = _ReplacingAppend
    parser.set_defaults(**defaults)


class _PreParseError(Exception):
    pass


class _PreParser(argparse.ArgumentParser):
    def error(self, message):
        raise _PreParseError(message)


def add_config_argument(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Give ``parser`` a ``--config FILE`` option read before everything else on its command line.

    The file is applied (``apply_config_file``) before the command line is parsed, so any flag, before or
    after ``--config``, overrides it. A problem with the file is reported like any other usage error
    (one line, exit code 2). Works as well for a subcommand's parser as for a top-level one.
    """
    parser.add_argument("--config", metavar="FILE", type=Path,
                        help="read options from this TOML file (keys: the long option names with dashes as "
                             "underscores); flags on the command line override it")
    original = parser.parse_known_args
    pre = _PreParser(add_help=False, allow_abbrev=False)
    pre.add_argument("--config", type=Path)

    def parse_known_args(args=None, namespace=None):
        import sys

        try:
            found, _ = pre.parse_known_args(list(sys.argv[1:] if args is None else args))
        except _PreParseError:  # e.g. --config without a file: the real parse reports it in our format
            found = argparse.Namespace(config=None)
        if found.config is not None:
            try:
                apply_config_file(parser, found.config)
            except UsageError as err:
                parser.error(str(err))
        return original(args, namespace)

    parser.parse_known_args = parse_known_args  # the subparsers action calls it on the subparser, too
    return parser
