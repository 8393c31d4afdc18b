"""``s2p2-edge record``: write any source into a RealSense recording (or a folder)."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import TYPE_CHECKING

from ..errors import UsageError
from ..progress import Progress
from ..sources import read_frames
from .common import add_source_arguments, source_from_args

if TYPE_CHECKING:
    from ..sources.directory import DirectoryWriter
    from ..sources.realsense import RealSenseRecorder


def add_parser(sub):
    p = sub.add_parser(
        "record",
        help="record a source into a RealSense .db3 file (or a frame folder)",
        description="Write frames of any source into a genuine RealSense recording through "
        "pyrealsense2's software device and recorder (OUT ending in .db3), or into a "
        "folder in the GMRPD layout (any other OUT).",
    )
    add_source_arguments(p, frames_default=None)
    p.add_argument("--out", required=True, help="x.db3 for a RealSense recording, or a folder")
    return p


def run(args) -> int:
    out = Path(args.out)
    with source_from_args(args) as source:
        info = source.info()
        if args.frames is None and info.endless:
            raise UsageError(f"camera {args.camera} does not end by itself; say how many frames with --frames N")
        writer: RealSenseRecorder | DirectoryWriter
        if out.suffix.lower() == ".db3":
            from ..sources.realsense import RealSenseRecorder

            writer = RealSenseRecorder(out, fps=int(round(info.fps or 30)))
        elif out.suffix:
            raise UsageError(f"{out}: write a RealSense recording (.db3) or a folder (no extension)")
        else:
            from ..sources.directory import DirectoryWriter

            writer = DirectoryWriter(out)
        total = args.frames if args.frames is not None else info.frames
        dropped_labels = False
        with writer, Progress("record", total) as progress:
            for frame in read_frames(source, args.frames):
                writer.write(frame)
                dropped_labels |= frame.label is not None and out.suffix.lower() == ".db3"
                progress.update()
    if dropped_labels:
        print(
            "note: a RealSense recording holds colour and depth only; the source's labels were not kept",
            file=sys.stderr,
        )
    print(f"wrote {writer.frames_written} frames to {out}")
    return 0
