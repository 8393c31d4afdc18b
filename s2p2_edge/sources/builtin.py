"""The built-in frame-source backends, registered when :mod:`s2p2_edge.sources` is imported. Each factory
imports its backend only when a source is built, so pyrealsense2 is needed only for RealSense sources and
files."""

from __future__ import annotations

from pathlib import Path
from typing import TypedDict, cast

from ..errors import UsageError
from .registry import Backend, SourceOptions, register_backend


class _SyntheticSize(TypedDict, total=False):
    """The SyntheticConfig fields a synthetic source takes from the command line's options."""

    width: int
    height: int
    fps: float
    frames_per_scene: int
    objects_ahead: float


def _realsense(serial: str | None, file: str | None, opts: SourceOptions):
    from .realsense import RealSenseConfig, RealSenseSource

    sized = {
        k: v
        for k, v in (
            ("width", opts.width),
            ("height", opts.height),
            ("fps", None if opts.fps is None else int(opts.fps)),
        )
        if v is not None
    }
    try:
        config = RealSenseConfig(
            serial=serial,
            file=None if file is None else Path(file),
            realtime=opts.realtime,
            loop=opts.loop,
            filters=tuple(opts.filters),
            **sized,
        )
    except ValueError as err:
        raise UsageError(str(err)) from None
    return RealSenseSource(config)


def _directory(path: str | None, opts: SourceOptions):
    from .directory import DirectoryConfig, DirectorySource

    return DirectorySource(
        DirectoryConfig(path=Path(path or "."), loop=opts.loop, **({"fps": opts.fps} if opts.fps else {}))
    )


def _synthetic(seed: str | None, opts: SourceOptions):
    from .synthetic import SyntheticConfig, SyntheticSource

    sized = cast(
        _SyntheticSize,
        {
            k: v
            for k, v in (
                ("width", opts.width),
                ("height", opts.height),
                ("fps", opts.fps),
                ("frames_per_scene", opts.scene_frames),
                ("objects_ahead", opts.objects_ahead),
            )
            if v is not None
        },
    )
    return SyntheticSource(SyntheticConfig(seed=int(seed or 0), **sized))


def _seed(text: str) -> str | None:
    return None if text.isdigit() else f"synthetic seed must be a non-negative integer, got '{text}'"


BUILTIN = (
    Backend(
        "realsense",
        lambda serial, opts: _realsense(serial, None, opts),
        usage="realsense, realsense:SERIAL",
        argument_name="SERIAL",
    ),
    Backend(
        "file",
        lambda path, opts: _realsense(None, path, opts),
        usage="file:PATH.db3 (or .bag)",
        argument="required",
        argument_name="PATH",
    ),
    Backend("dir", _directory, usage="dir:PATH", argument="required", argument_name="PATH"),
    Backend("synthetic", _synthetic, usage="synthetic or synthetic:SEED", argument_name="SEED", check_argument=_seed),
)

for _backend in BUILTIN:
    register_backend(_backend)
