"""``s2p2-edge serve``: plan on every frame and publish paths over zenoh; ``s2p2-edge echo`` listens. Their
options are the library's tables (:data:`s2p2_edge.serve.options.SERVE_OPTIONS`, :data:`ECHO_OPTIONS`)."""

from __future__ import annotations

import os
import sys
import threading

from ..echo import Echo
from ..options import Option, Options, positive_float
from ..serve import ServeConfig, Server, install_signal_handlers
from ..serve.options import GROUPS, SERVE_OPTIONS
from ..session_options import ECHO_ROS2, ROS2, SESSION_GROUPS, ZENOH_OPTIONS, ros2_from, ros2_options, zenoh_from
from ..sources.options import make_source_from
from ..transport import Topics, open_session
from . import raise_if_interrupted
from .options import add_options, resolve

#: echo's options: how long to listen, its own deadline, and the session's.
ECHO_OPTIONS = Options(
    [
        Option("seconds", "listen this long (default: %(default)s)", positive_float, 10.0),
        Option(
            "deadline", "seconds without a valid path before STOP is shown (default: %(default)s)", positive_float, 0.5
        ),
        *ZENOH_OPTIONS,
        *ros2_options(echo=True),
    ]
)


def add_parser(sub):
    p = sub.add_parser(
        "serve",
        help="plan a path on every frame and publish it over zenoh",
        description="Source -> plan -> safety check -> publish, for every frame.",
    )
    return add_options(p, SERVE_OPTIONS, GROUPS, config=True)


def run(args) -> int:
    values = resolve(args, SERVE_OPTIONS)
    config = ServeConfig.from_options(values)  # every value checked, before the model loads
    with make_source_from(values) as source:
        server = Server(config, source)
        install_signal_handlers(server)
        raise_if_interrupted()  # a Ctrl-C while the model loaded that a library's `except:` swallowed
        code = server.run()
    failure = server.failure_message()
    if failure is not None:
        print(f"s2p2-edge serve: error: {failure}", file=sys.stderr)
    return code


def add_echo_parser(sub):
    p = sub.add_parser(
        "echo",
        help="print the paths and status a planner publishes (a reference controller side)",
        description="Subscribe to a planner's path and status topics and print them; warns when no "
        "valid path arrived within --deadline, as a real controller must enforce itself.",
    )
    return add_options(p, ECHO_OPTIONS, {**SESSION_GROUPS, ROS2: ECHO_ROS2})


def run_echo(args) -> int:
    values = resolve(args, ECHO_OPTIONS)
    topics = Topics.for_robot(values["robot"], values.get("prefix"))
    session = open_session(zenoh_from(values))
    closed = threading.Event()  # stdout went away (`echo | head`): stop quietly

    def say(line: str) -> None:
        if closed.is_set():
            return
        try:
            print(line, flush=True)
        except BrokenPipeError:
            closed.set()

    try:
        Echo(session, topics, values["deadline"], say, ros2_from(values)).run(values["seconds"], closed)
    finally:
        session.close()
    if closed.is_set():  # no "Exception ignored ... BrokenPipeError" when Python flushes stdout at exit
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    return 0
