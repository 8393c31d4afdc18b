"""The ``s2p2-edge`` command: one module per subcommand, each with ``add_parser`` and ``run``.

Ctrl-C at any moment ends with one line ``s2p2-edge COMMAND: interrupted`` and exit code 130, never a
traceback: the subcommand modules (and with them numpy, onnxruntime, ...) are imported by :func:`main`,
inside its handling of KeyboardInterrupt; its SIGINT handler also remembers the interrupt, for the
KeyboardInterrupt that third-party code swallows or turns into another error on its way up
(:func:`raise_if_interrupted` is the check a command makes before it runs for long, e.g. serve once its
Server has its own handlers); and once the command returned, Ctrl-C exits at once.
"""

from __future__ import annotations

import argparse
import importlib
import os
import signal
import sys
import threading

from .. import __version__
from ..errors import S2P2Error
from ..logs import ENV_LEVEL, LEVELS, parse_level
from ..logs import configure as configure_logging
from ..logs import set_level as set_log_level

#: The subcommand modules under s2p2_edge.cli, in the order ``--help`` lists them.
COMMAND_NAMES = (
    "info",
    "preview",
    "record",
    "ppg",
    "eval_ppg",
    "eval_seg",
    "train",
    "train_seg",
    "eval_model",
    "export",
    "calibrate",
    "serve",
    "echo",
    "bench",
    "sim",
    "eval_paper",
    "doctor",
)

#: Exit codes: 0 success, 1 the job ran but failed its goal, 2 a user or input error, 130 interrupted.
EXIT_USAGE = 2
EXIT_INTERRUPTED = 130


def __getattr__(name: str):
    if name == "COMMANDS":  # the modules themselves, imported on first use (and kept, or replaced by assignment)
        commands = tuple(importlib.import_module(f".{n}", __name__) for n in COMMAND_NAMES)
        globals()["COMMANDS"] = commands
        return commands
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line and exit 2, as argparse does, but in our format
        command = self.prog.split()[-1]
        where = "s2p2-edge --help" if command == "s2p2-edge" else f"s2p2-edge {command} --help"
        self.exit(EXIT_USAGE, f"s2p2-edge: error: {message} (see {where})\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="s2p2-edge", description="Self-supervised goal-directed path planning for robotic wheelchairs."
    )
    parser.add_argument("--version", action="version", version=f"s2p2-edge {__version__}")
    parser.add_argument(
        "--log-level",
        type=_log_level,
        metavar="LEVEL",
        help=f"the library's log lines on stderr from this level up: {', '.join(LEVELS)} (default: "
        f"${ENV_LEVEL}, else warning); under systemd they carry journald's priority prefix",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    for module in sys.modules[__name__].COMMANDS:
        module.add_parser(sub).set_defaults(run=module.run)
    return parser


def _log_level(text: str) -> int | None:
    try:
        return parse_level(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def _command_name(argv: list[str] | None) -> str:
    """``s2p2-edge serve`` for the messages, before the command line is parsed (best effort)."""
    args = list(sys.argv[1:] if argv is None else argv)
    words = [a for i, a in enumerate(args) if not a.startswith("-") and (i == 0 or args[i - 1] != "--log-level")]
    return f"s2p2-edge {words[0]}" if words and words[0] in COMMAND_NAMES else "s2p2-edge"


_state = {"sigint": False, "reported": False}  # a SIGINT arrived; the "interrupted" line was printed


def _on_sigint(signum, frame):
    _state["sigint"] = True
    raise KeyboardInterrupt


def _unraisable(previous):
    """A ``sys.unraisablehook`` that drops the KeyboardInterrupt our handler raised where Python cannot
    propagate it (a weakref callback, e.g. importlib's module-lock cleanup, or a ``__del__``): Python would
    print it as "Exception ignored ... Traceback". The interrupt is not lost: ``_state`` remembers it and
    :func:`raise_if_interrupted` (or main()'s checks) act on it. Anything else goes to ``previous``."""

    def hook(unraisable):
        if isinstance(unraisable.exc_value, KeyboardInterrupt) and _state["sigint"]:
            return
        previous(unraisable)

    return hook


def raise_if_interrupted() -> None:
    """KeyboardInterrupt if a SIGINT arrived since main() started (in case the first one was swallowed)."""
    if _state["sigint"]:
        raise KeyboardInterrupt


def _exit_on_sigint(prog: str, report: bool) -> None:
    """From now on Ctrl-C exits at once with 130 (after one ``interrupted`` line when ``report``): for the
    moments after a command returned, while Python shuts down (threads, atexit), where a KeyboardInterrupt
    would print a traceback. An inherited SIG_IGN (a background job) stays."""

    def exit_now(signum, frame):
        if report and not _state["reported"]:
            os.write(2, f"{prog}: interrupted\n".encode())
        os._exit(EXIT_INTERRUPTED)

    main_thread = threading.current_thread() is threading.main_thread()
    if main_thread and signal.getsignal(signal.SIGINT) is not signal.SIG_IGN:
        signal.signal(signal.SIGINT, exit_now)


def _interrupted(prog: str, program: bool) -> int:
    """Report the interrupt, once. In the program end here: returning would let Python end the process with
    SIGINT itself (exit status -2, not 130) when the KeyboardInterrupt passed through a C extension's
    PyRun_String on its way up, which sets CPython's "unhandled KeyboardInterrupt" flag."""
    _state["reported"] = True
    if program:
        _exit_on_sigint(prog, report=False)
    print(f"{prog}: interrupted", file=sys.stderr, flush=True)
    if program:
        try:
            sys.stdout.flush()
        except (OSError, ValueError):  # a closed or broken stdout: nothing more to say
            pass
        os._exit(EXIT_INTERRUPTED)
    return EXIT_INTERRUPTED


def main(argv: list[str] | None = None) -> int:
    """Run the command line ``argv`` (default: ``sys.argv[1:]``, the program itself) and return the exit
    code: 0 success, 1 the job failed, 2 a user error (one line), 130 interrupted (one line)."""
    prog, program = _command_name(argv), argv is None
    if program:  # library modules log; the program shows warnings and up (s2p2_edge.logs), the journal's way
        configure_logging()
    previous = signal.getsignal(signal.SIGINT)
    ours = threading.current_thread() is threading.main_thread() and previous is signal.default_int_handler
    previous_unraisable = sys.unraisablehook
    if ours:
        _state["sigint"] = False
        signal.signal(signal.SIGINT, _on_sigint)
        sys.unraisablehook = _unraisable(previous_unraisable)
    try:
        try:
            args = build_parser().parse_args(argv)
            if args.log_level is not None:
                set_log_level(args.log_level)
            prog = f"s2p2-edge {args.command}"
            raise_if_interrupted()  # a Ctrl-C during the imports that someone's `except:` swallowed
            code = int(args.run(args) or 0)
        except S2P2Error as err:
            if _state["sigint"]:
                return _interrupted(prog, program)
            print(f"{prog}: error: {err}", file=sys.stderr)
            return EXIT_USAGE
        except Exception:
            if _state["sigint"]:  # a KeyboardInterrupt that became another error on its way up
                return _interrupted(prog, program)
            raise
        if code == EXIT_INTERRUPTED:  # the command stopped itself on SIGINT (serve's own handler)
            return _interrupted(prog, program)
        return code
    except KeyboardInterrupt:
        return _interrupted(prog, program)
    finally:
        if program:  # Ctrl-C during shutdown must not print a traceback
            _exit_on_sigint(prog, report=True)
        elif ours:  # a caller in Python gets its own handling back
            sys.unraisablehook = previous_unraisable
            if signal.getsignal(signal.SIGINT) is _on_sigint:
                signal.signal(signal.SIGINT, previous)
