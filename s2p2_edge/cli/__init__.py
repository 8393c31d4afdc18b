"""The ``s2p2-edge`` command: one module per subcommand, each with ``add_parser`` and ``run``."""

from __future__ import annotations

import argparse
import sys

from .. import __version__
from ..errors import S2P2Error
from . import bench, doctor, echo, eval_model, eval_paper, eval_ppg, export, info, ppg, preview, record, serve, sim, train

#: Subcommand modules, in the order ``--help`` lists them.
COMMANDS = (info, preview, record, ppg, eval_ppg, train, eval_model, export, serve, echo, bench, sim, eval_paper, doctor)

#: Exit codes: 0 success, 1 the job ran but failed its goal, 2 a user or input error, 130 interrupted.
EXIT_USAGE = 2
EXIT_INTERRUPTED = 130


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line and exit 2, as argparse does, but in our format
        command = self.prog.split()[-1]
        where = "s2p2-edge --help" if command == "s2p2-edge" else f"s2p2-edge {command} --help"
        self.exit(EXIT_USAGE, f"s2p2-edge: error: {message} (see {where})\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="s2p2-edge", description="Self-supervised goal-directed path planning for robotic wheelchairs.")
    parser.add_argument("--version", action="version", version=f"s2p2-edge {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    for module in COMMANDS:
        module.add_parser(sub).set_defaults(run=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.run(args) or 0)
    except S2P2Error as err:
        print(f"s2p2-edge {args.command}: error: {err}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"s2p2-edge {args.command}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
