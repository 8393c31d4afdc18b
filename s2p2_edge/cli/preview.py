"""``s2p2-edge preview``: a frame's RGB | depth | label side by side, as PNG."""

from __future__ import annotations

from ..errors import S2P2Error
from ..sources import read_frames
from ..viz import frame_preview, write_png
from .common import add_source_arguments, positive_int, source_from_args


def add_parser(sub):
    p = sub.add_parser(
        "preview",
        help="write RGB | depth | label of a frame as PNG",
        description="Write the RGB image, the colourised depth and the label of frames side by side.",
    )
    add_source_arguments(p, frames_default=1)
    p.add_argument("--out", required=True, help="PNG file to write")
    p.add_argument("--max-width", type=positive_int, default=640, help="widest panel in pixels (default: %(default)s)")
    return p


def run(args) -> int:
    rows = []
    with source_from_args(args) as source:
        for frame in read_frames(source, args.frames):
            rows.append(frame_preview(frame, args.max_width))
    if not rows:
        raise S2P2Error(f"camera {args.camera} delivered no frame")
    import numpy as np

    width = max(r.shape[1] for r in rows)
    grid = np.vstack([np.pad(r, ((0, 0), (0, width - r.shape[1]), (0, 0))) for r in rows])
    path = write_png(args.out, grid)
    print(f"wrote {path} ({len(rows)} frame{'s' if len(rows) != 1 else ''})")
    return 0
