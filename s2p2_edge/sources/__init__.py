"""Frame sources, chosen by one ``--camera`` argument.

======================  =====================================================
``realsense``           the first RealSense camera found
``realsense:SERIAL``    the RealSense camera with that serial number
``file:PATH.db3|.bag``  a RealSense recording, played back through pyrealsense2
``dir:PATH``            a folder in the GMRPD layout (rgb/, depth_u16/, ...)
``synthetic[:SEED]``    the seeded synthetic world (endless)
======================  =====================================================

Each scheme is a backend in the registry (:mod:`s2p2_edge.sources.registry`); the built-in ones are in
:mod:`s2p2_edge.sources.builtin`, and another package adds its own with :func:`register_backend`.
Backends are imported only when asked for, so pyrealsense2 is needed only for RealSense sources and files.
"""

from __future__ import annotations

from typing import Iterator, cast

from ..errors import UsageError
from ..frame import Frame
from .base import (
    END_OF_STREAM,
    EndOfStream,
    FrameSource,
    SourceError,
    SourceInfo,
    SourceNotOpenError,
    SourceUnavailable,
)
from .registry import (
    Backend,
    SourceOptions,
    SourceSpec,
    backends,
    camera_help,
    get_backend,
    register_backend,
    unregister_backend,
)
from . import builtin  # noqa: F401,E402 - registers realsense, file, dir and synthetic

__all__ = [
    "Backend",
    "END_OF_STREAM",
    "EndOfStream",
    "FrameSource",
    "SourceError",
    "SourceInfo",
    "SourceNotOpenError",
    "SourceOptions",
    "SourceSpec",
    "SourceUnavailable",
    "backends",
    "camera_help",
    "get_backend",
    "make_source",
    "parse_camera",
    "read_frames",
    "register_backend",
    "unregister_backend",
]


def parse_camera(text: str) -> SourceSpec:
    """Parse a ``--camera`` argument, or raise a UsageError that lists the accepted forms."""
    text = (text or "").strip()
    scheme, sep, argument = text.partition(":")
    backend = get_backend(scheme)
    if backend is None:
        raise UsageError(f"unknown camera '{text}'; use {camera_help()}")
    if not sep:
        if backend.argument == "required":
            raise UsageError(
                f"camera '{scheme}' needs a {backend.argument_name.lower()}, e.g. {scheme}:{backend.argument_name}"
            )
        return SourceSpec(scheme)
    if backend.argument == "none":
        raise UsageError(f"camera '{scheme}' takes nothing after the colon; use {camera_help()}")
    if not argument:
        raise UsageError(f"camera '{text}' has nothing after the colon; use {camera_help()}")
    if backend.check_argument is not None:
        problem = backend.check_argument(argument)
        if problem:
            raise UsageError(f"camera '{text}': {problem}")
    return SourceSpec(scheme, argument)


def make_source(camera: str | SourceSpec, options: SourceOptions | None = None) -> FrameSource:
    """The (not yet opened) source a ``--camera`` argument names, built by its registered backend."""
    spec = camera if isinstance(camera, SourceSpec) else parse_camera(camera)
    backend = get_backend(spec.scheme)
    if backend is None:
        raise UsageError(f"unknown camera '{spec}'; use {camera_help()}")
    return backend.build(spec.argument, options or SourceOptions())


def read_frames(source: FrameSource, max_frames: int | None = None) -> Iterator[Frame]:
    """Frames of an open source until its end or ``max_frames``, whichever comes first."""
    count = 0
    while max_frames is None or count < max_frames:
        item = source.read()
        if item is END_OF_STREAM:
            return
        count += 1
        yield cast(Frame, item)  # not END_OF_STREAM (a singleton): a frame
