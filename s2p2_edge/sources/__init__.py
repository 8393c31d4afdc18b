"""Frame sources, chosen by one ``--camera`` argument.

======================  =====================================================
``realsense``           the first RealSense camera found
``realsense:SERIAL``    the RealSense camera with that serial number
``file:PATH.db3|.bag``  a RealSense recording, played back through pyrealsense2
``dir:PATH``            a folder in the GMRPD layout (rgb/, depth_u16/, ...)
``synthetic[:SEED]``    the seeded synthetic world (endless)
======================  =====================================================

Backends are imported only when asked for, so pyrealsense2 is needed only for
RealSense sources and files.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

from ..errors import UsageError
from ..frame import Frame
from .base import END_OF_STREAM, EndOfStream, FrameSource, SourceError, SourceInfo, SourceNotOpenError, SourceUnavailable

SCHEMES = ("realsense", "file", "dir", "synthetic")
CAMERA_HELP = "realsense, realsense:SERIAL, file:PATH.db3 (or .bag), dir:PATH, synthetic or synthetic:SEED"

__all__ = [
    "CAMERA_HELP", "END_OF_STREAM", "EndOfStream", "FrameSource", "SourceError", "SourceInfo",
    "SourceNotOpenError", "SourceOptions", "SourceSpec", "SourceUnavailable", "make_source", "parse_camera",
    "read_frames",
]


@dataclass(frozen=True)
class SourceSpec:
    """A parsed ``--camera`` argument."""

    scheme: str
    argument: str | None = None

    def __str__(self) -> str:
        return self.scheme if self.argument is None else f"{self.scheme}:{self.argument}"


@dataclass
class SourceOptions:
    """Options common to the command-line tools; each backend takes those that apply to it."""

    width: int | None = None  # live camera / synthetic resolution
    height: int | None = None
    fps: float | None = None
    realtime: bool = False  # recordings: pace like a camera and drop frames
    loop: bool = False  # recordings and folders: start again at the end
    filters: tuple[str, ...] = ()  # RealSense post-processing filters
    scene_frames: int | None = None  # synthetic: frames per scene


def parse_camera(text: str) -> SourceSpec:
    """Parse a ``--camera`` argument, or raise a UsageError that lists the accepted forms."""
    text = (text or "").strip()
    scheme, sep, argument = text.partition(":")
    if scheme not in SCHEMES:
        raise UsageError(f"unknown camera '{text}'; use {CAMERA_HELP}")
    if not sep:
        if scheme in ("file", "dir"):
            raise UsageError(f"camera '{scheme}' needs a path, e.g. {scheme}:PATH")
        return SourceSpec(scheme)
    if not argument:
        raise UsageError(f"camera '{text}' has nothing after the colon; use {CAMERA_HELP}")
    if scheme == "synthetic" and not argument.isdigit():
        raise UsageError(f"synthetic seed must be a non-negative integer, got '{argument}'")
    return SourceSpec(scheme, argument)


def make_source(camera: str | SourceSpec, options: SourceOptions | None = None) -> FrameSource:
    """The (not yet opened) source a ``--camera`` argument names."""
    spec = camera if isinstance(camera, SourceSpec) else parse_camera(camera)
    opts = options or SourceOptions()
    if spec.scheme in ("realsense", "file"):
        from .realsense import RealSenseConfig, RealSenseSource

        sized = {k: v for k, v in (("width", opts.width), ("height", opts.height),
                                   ("fps", None if opts.fps is None else int(opts.fps))) if v is not None}
        try:
            config = RealSenseConfig(
                serial=spec.argument if spec.scheme == "realsense" else None,
                file=Path(spec.argument) if spec.scheme == "file" else None,
                realtime=opts.realtime, loop=opts.loop, filters=tuple(opts.filters), **sized)
        except ValueError as err:
            raise UsageError(str(err)) from None
        return RealSenseSource(config)
    if spec.scheme == "dir":
        from .directory import DirectoryConfig, DirectorySource

        return DirectorySource(DirectoryConfig(path=Path(spec.argument), loop=opts.loop,
                                               **({"fps": opts.fps} if opts.fps else {})))
    from .synthetic import SyntheticConfig, SyntheticSource

    sized = {k: v for k, v in (("width", opts.width), ("height", opts.height), ("fps", opts.fps),
                               ("frames_per_scene", opts.scene_frames)) if v is not None}
    return SyntheticSource(SyntheticConfig(seed=int(spec.argument or 0), **sized))


def read_frames(source: FrameSource, max_frames: int | None = None) -> Iterator[Frame]:
    """Frames of an open source until its end or ``max_frames``, whichever comes first."""
    count = 0
    while max_frames is None or count < max_frames:
        item = source.read()
        if item is END_OF_STREAM:
            return
        count += 1
        yield item
