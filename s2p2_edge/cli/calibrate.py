"""``s2p2-edge calibrate``: the camera's mounting (height, pitch, roll) from many frames, once, for serve."""

from __future__ import annotations

import math
import sys

from ..calibration import SPREAD_DEG, SPREAD_M, calibrate, format_mount, write_mount
from ..geometry import GeometryError
from ..errors import UsageError
from ..progress import Progress
from ..sources import read_frames
from .common import add_source_arguments, check_output_file, source_from_args


def add_parser(sub):
    p = sub.add_parser(
        "calibrate",
        help="measure the camera's mounting once (for serve's --mount)",
        description="Fit the ground plane to each of --frames frames and take the median of the "
        "camera's height, pitch and roll, with their spread. Point the camera as "
        "mounted on the chair at open floor. serve with that --mount (or its TOML "
        "file's mount key, --write) fits nothing per frame.",
    )
    add_source_arguments(p, frames_default=60, camera_default="realsense")
    p.add_argument(
        "--write",
        metavar="SERVE.toml",
        help='set mount = "HEIGHT,PITCH,ROLL" in this serve configuration file (the line replaced, '
        "or added; the file made if missing)",
    )
    return p


def run(args) -> int:
    check_output_file(args.write, "--write")
    with source_from_args(args) as source:
        info = source.info()
        total = min((n for n in (args.frames, info.frames) if n is not None), default=None)
        with Progress("calibrate", total) as progress:
            try:
                result = calibrate(read_frames(source, args.frames), progress=progress)
            except GeometryError as err:
                raise UsageError(str(err)) from None
    print(
        f"mounting: {format_mount(result.extrinsics)} (median of {result.frames} frames"
        + (f", {result.failed} without enough ground" if result.failed else "")
        + ")"
    )
    print(
        f"spread (standard deviation): height {100 * result.height_sd_m:.1f} cm, pitch "
        f"{math.degrees(result.pitch_sd):.2f} deg, roll {math.degrees(result.roll_sd):.2f} deg"
    )
    if result.frames < 10:
        print(f"note: {result.frames} frames; 30 or more give a steadier median")
    spread = not result.consistent()
    if spread:
        print(
            f"warning: a spread above {100 * SPREAD_M:.0f} cm or {SPREAD_DEG:g} deg: these frames do not share one "
            "mounting, or some show little flat ground; check the camera and calibrate again before using this"
        )
    print(f'serve --mount {result.mount_text()}   (TOML: mount = "{result.mount_text()}")')
    if args.write:
        if spread:
            print(f"{args.write} left as it was: a mounting this uncertain is not written", file=sys.stderr)
            return 1
        print(write_mount(args.write, result.mount_text()))
    return 0
