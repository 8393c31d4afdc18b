"""A command's options as one typed table: what the command line offers, what a TOML file may set, their
types, choices and defaults, in one place.

An :class:`Option` is one setting: its name (``goal-world``: the flag ``--goal-world`` and the TOML key
``goal_world``), how text becomes its value, its default and its help. An :class:`Options` table reads a
TOML file into values (:meth:`Options.from_toml`) and merges the layers (:meth:`Options.resolve`: the
defaults, then the file, then what was given on the command line). The library builds a command's typed
configuration from those values (``ServeConfig.from_options``, ``ServeConfig.from_toml``); the command line
only turns the table into argparse arguments (:mod:`s2p2_edge.cli.options`).

A TOML file's keys are the options' names with dashes as underscores, each at the top level, with the value
as it would be typed, in its natural TOML type::

    model = "/opt/s2p2-edge/models/i3rs.onnx"
    deadline = 0.3                   # an option that takes a number: a TOML integer or float
    multicast_scouting = false       # an on/off flag: a TOML boolean
    connect = ["tcp/10.0.0.2:7447"]  # an option that may be repeated: a TOML array

Every value is checked the way the command line checks it (the option's own parser and choices); an unknown
key or a value of the wrong type is a :class:`~s2p2_edge.errors.UsageError` naming it. A repeated option
given on the command line replaces the file's list. An on/off flag set to true in the file cannot be
switched off on the command line (the flags have no --no-... form).

TOML is read with :mod:`tomllib` (Python >= 3.11) or, on Python 3.10, the ``tomli`` package.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

from .errors import UsageError

#: Kinds of option: a value (``--deadline 0.3``), an on/off flag (``--realtime``), a repeated value
#: (``--connect A --connect B``), a value that may be left out after its flag (``--foxglove [PORT]``).
VALUE, FLAG, LIST, OPTIONAL = "value", "flag", "list", "optional"


class NotAChoice(ValueError):
    """A value that is not one of an option's choices."""


@dataclass(frozen=True)
class Option:
    """One setting. ``parse`` turns the text the command line gives into the value (None: the text itself);
    it raises ValueError (or argparse.ArgumentTypeError) for text it refuses. ``choices``: the values it may
    take (a callable: taken when asked, e.g. from a registry). ``dest``: the name the value goes by (default:
    the name with underscores). ``const``: the value of an OPTIONAL option given without one. ``aliases``:
    other flags for it. ``group``: the heading it is listed under in --help."""

    name: str
    help: str = ""
    parse: Callable[[str], Any] | None = None
    default: Any = None
    kind: str = VALUE
    choices: Sequence | Callable[[], Sequence] | None = None
    metavar: str | None = None
    dest: str | None = None
    const: Any = None
    aliases: tuple[str, ...] = ()
    required: bool = False
    group: str | None = None

    @property
    def key(self) -> str:
        """The TOML key."""
        return self.name.replace("-", "_")

    @property
    def target(self) -> str:
        """The name the value goes by."""
        return self.dest or self.key

    @property
    def flag(self) -> str:
        return f"--{self.name}"

    def allowed(self) -> Sequence | None:
        return self.choices() if callable(self.choices) else self.choices

    def convert_text(self, text: str) -> Any:
        """The value of ``text`` as the command line gives it; a ValueError saying why not (a
        :class:`NotAChoice` when it is not one of ``choices``)."""
        value = self.parse(text) if self.parse is not None else text
        allowed = self.allowed()
        if allowed is not None and value not in allowed:
            raise NotAChoice(f"{text!r} is not one of {', '.join(map(str, allowed))}")
        return value

    def expected(self) -> str:
        if self.kind == FLAG:
            return "a boolean"
        if self.kind == LIST:
            return "an array"
        if self.parse in (int, float) or getattr(self.parse, "numeric", False):
            return "a number"
        return "a string"


def _kind(value: Any) -> str:
    return {
        bool: "a boolean",
        int: "an integer",
        float: "a number",
        str: "a string",
        list: "an array",
        dict: "a table",
    }.get(type(value), type(value).__name__)


def numeric(parse: Callable[[str], Any]) -> Callable[[str], Any]:
    """Marks ``parse`` as taking a number: a TOML number is accepted for it (and a string of one)."""
    parse.numeric = True  # type: ignore[attr-defined]  # a marker on the function, read by Option.expected
    return parse


def integer(text: str) -> int:
    """A whole number."""
    try:
        return int(text)
    except ValueError:
        raise ValueError(f"expected a whole number, got '{text}'") from None


def non_negative_int(text: str) -> int:
    value = integer(text)
    if value < 0:
        raise ValueError(f"expected 0 or more, got {value}")
    return value


def positive_int(text: str) -> int:
    value = integer(text)
    if value <= 0:
        raise ValueError(f"expected a positive integer, got {value}")
    return value


def positive_float(text: str) -> float:
    """A finite number > 0 (``nan``, ``inf``, 0 and negatives are refused)."""
    try:
        value = float(text)
    except ValueError:
        raise ValueError(f"expected a positive number, got '{text}'") from None
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"expected a finite positive number, got {text.strip()}")
    return value


def finite_float(text: str) -> float:
    """A finite number (``nan`` and ``inf`` are refused)."""
    try:
        value = float(text)
    except ValueError:
        raise ValueError(f"expected a number, got '{text}'") from None
    if not math.isfinite(value):
        raise ValueError(f"expected a finite number, got {text.strip()}")
    return value


def bounded_float(low: float, high: float) -> Callable[[str], float]:
    """A finite number in ``low..high`` (``nan``, ``inf`` and values outside refused)."""

    def parse(text: str) -> float:
        value = positive_float(text) if low > 0 else float(text)
        if not low <= value <= high:
            raise ValueError(f"expected a number in {low:g}..{high:g}, got {text.strip()}")
        return value

    parse.__name__ = f"number in {low:g}..{high:g}"
    return numeric(parse)


def port_number(text: str) -> int:
    """A TCP port, 1..65535."""
    try:
        port = int(text)
    except ValueError:
        port = -1
    if not 1 <= port <= 65535:
        raise ValueError(f"a port is 1..65535, got {text!r}")
    return port


for _parse in (integer, non_negative_int, positive_int, positive_float, finite_float, port_number, int, float):
    if _parse not in (int, float):
        numeric(_parse)


def check_output_file(path: str | os.PathLike | None, flag: str, prefix: bool = False) -> None:
    """A UsageError unless a file can be created at ``path``: its directory exists, is a directory and is
    writable, and ``path`` itself is not a directory (``prefix``: ``path`` starts file names, so only its
    directory matters). None passes."""
    if path is None:
        return
    target = Path(path)
    folder = target.parent
    if not prefix and (str(path).endswith(os.sep) or target.is_dir()):
        raise UsageError(f"{flag} {path} is a directory; give a file name")
    if not folder.exists():
        raise UsageError(f"{flag} {path}: the directory {folder} does not exist")
    if not folder.is_dir():
        raise UsageError(f"{flag} {path}: {folder} is not a directory")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise UsageError(f"{flag} {path}: the directory {folder} is not writable")


def load_toml(path: Path) -> dict:
    """The TOML file ``path`` as a dict; a one-line UsageError for a file that is missing, unreadable, not
    UTF-8 or not TOML."""
    try:
        import tomllib as toml
    except ImportError:  # Python 3.10
        try:
            import tomli as toml  # the same API under another name
        except ImportError:
            raise UsageError(
                f"cannot read {path}: TOML config files need Python >= 3.11 or the tomli package (pip install tomli)"
            ) from None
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
        raise UsageError(
            f"config file {path} is not UTF-8 text (TOML files are UTF-8): {err.reason} at byte {err.start}"
        ) from None
    except OSError as err:  # e.g. a device or a FIFO that cannot be read
        raise UsageError(f"cannot read config file {path}: {err.strerror or err}") from None


class Options:
    """A command's options, in the order its --help lists them."""

    def __init__(self, options: Iterable[Option]) -> None:
        self.options = list(options)
        keys = [o.key for o in self.options]
        if len(set(keys)) != len(keys):
            raise ValueError(f"options named twice: {sorted(k for k in keys if keys.count(k) > 1)}")
        self._by_key = {o.key: o for o in self.options}

    def __iter__(self):
        return iter(self.options)

    def __getitem__(self, key: str) -> Option:
        return self._by_key[key]

    def keys(self) -> list[str]:
        return list(self._by_key)

    def defaults(self) -> dict[str, Any]:
        """Every option's default, by target name (a repeated option's: a new list)."""
        return {o.target: list(o.default or []) if o.kind == LIST else o.default for o in self.options}

    def convert(self, key: str, value: Any, where: str) -> Any:
        """A TOML value for ``key`` as the command line would give it, checked; a UsageError naming both."""
        option = self._by_key[key]
        if option.kind == FLAG:
            if not isinstance(value, bool):
                raise UsageError(f"{where}: {key} must be a boolean (true or false), not {_kind(value)}")
            return value
        if option.kind == LIST:
            if not isinstance(value, list):
                raise UsageError(f'{where}: {key} must be an array, e.g. {key} = ["..."], not {_kind(value)}')
            return [self._one(f"{key}[{i}]", option, v, where) for i, v in enumerate(value)]
        return self._one(key, option, value, where)

    @staticmethod
    def _one(key: str, option: Option, value: Any, where: str) -> Any:
        if isinstance(value, (bool, list, dict)):
            raise UsageError(f"{where}: {key} must be {option.expected()}, not {_kind(value)}")
        numeric_ok = option.expected() == "a number"
        if not isinstance(value, str) and not numeric_ok:
            raise UsageError(f"{where}: {key} must be a string, not {_kind(value)}")
        if not isinstance(value, (str, int, float)):
            raise UsageError(f"{where}: {key} must be {option.expected()}, not {_kind(value)}")
        try:
            return option.convert_text(str(value))
        except NotAChoice:
            raise UsageError(
                f"{where}: {key} = {value!r} is not one of {', '.join(map(str, option.allowed() or ()))}"
            ) from None
        except (ValueError, TypeError) as err:
            raise UsageError(f"{where}: {key} = {value!r} is not valid: {err}") from None

    def from_toml(self, path: str | Path) -> dict[str, Any]:
        """The values TOML file ``path`` sets, by target name, each checked and converted (the module
        docstring); a UsageError for an unreadable file, invalid TOML, an unknown key (naming it and listing
        the valid ones) or a value of the wrong type."""
        path = Path(path)
        data = load_toml(path)
        unknown = sorted(k for k in data if k not in self._by_key)
        if unknown:
            raise UsageError(
                f"{path}: unknown key{'s' if len(unknown) > 1 else ''} {', '.join(unknown)}; "
                f"valid keys: {', '.join(sorted(self._by_key))}"
            )
        return {self._by_key[k].target: self.convert(k, v, str(path)) for k, v in data.items()}

    def resolve(self, config_file: str | Path | None = None, given: Mapping[str, Any] | None = None) -> dict[str, Any]:
        """Every option's value, by target name: its default, replaced by the file's (``config_file``), replaced
        by what was ``given`` (the command line's, by target name; a repeated option given replaces the file's
        list). A UsageError for a required option that nothing gives."""
        values = self.defaults()
        if config_file is not None:
            values.update(self.from_toml(config_file))
        values.update(given or {})
        missing = [o.flag for o in self.options if o.required and values.get(o.target) is None]
        if missing:
            raise UsageError(f"the following arguments are required: {', '.join(missing)}")
        return values
