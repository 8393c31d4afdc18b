"""Arguments shared by every subcommand that reads a frame source."""

from __future__ import annotations

import argparse
import math
import os
from pathlib import Path

from ..errors import UsageError
from ..sources import SourceOptions, camera_help, make_source
from ..sources.realsense.config import FILTER_ORDER
from ..weights import model_file


def positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got '{text}'") from None
    if value <= 0:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {value}")
    return value


def positive_float(text: str) -> float:
    """A finite number > 0 (``nan``, ``inf``, 0 and negatives are refused)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive number, got '{text}'") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"expected a finite positive number, got {text.strip()}")
    return value


def bounded_float(low: float, high: float):
    """An argparse type: a finite number in ``low..high`` (``nan``, ``inf`` and values outside refused)."""
    def parse(text: str) -> float:
        value = positive_float(text) if low > 0 else float(text)
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(f"expected a number in {low:g}..{high:g}, got {text.strip()}")
        return value
    parse.__name__ = f"number in {low:g}..{high:g}"
    return parse


def port_number(text: str) -> int:
    """A TCP port, 1..65535 (argparse type)."""
    try:
        port = int(text)
    except ValueError:
        port = -1
    if not 1 <= port <= 65535:
        raise argparse.ArgumentTypeError(f"a port is 1..65535, got {text!r}")
    return port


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


def filter_list(text: str) -> tuple[str, ...]:
    names = tuple(n.strip() for n in text.split(",") if n.strip())
    unknown = [n for n in names if n not in FILTER_ORDER]
    if unknown:
        raise argparse.ArgumentTypeError(f"unknown filter(s) {', '.join(unknown)}; "
                                         f"choose from {', '.join(FILTER_ORDER)}")
    return names


def add_source_arguments(parser: argparse.ArgumentParser, *, frames_default: int | None,
                         camera_default: str | None = "synthetic") -> None:
    group = parser.add_argument_group("frame source")
    group.add_argument("--camera", default=camera_default, required=camera_default is None,
                       help=f"where frames come from: {camera_help()} (default: %(default)s)")
    group.add_argument("--frames", type=positive_int, default=frames_default,
                       help="stop after this many frames (a synthetic or live source never ends by itself)"
                            + (" (default: %(default)s)" if frames_default else ""))
    group.add_argument("--width", type=positive_int, help="colour/depth width for live cameras and synthetic frames")
    group.add_argument("--height", type=positive_int, help="colour/depth height for live cameras and synthetic frames")
    group.add_argument("--fps", type=positive_int, help="frame rate for live cameras (and nominal rate elsewhere)")
    group.add_argument("--realtime", action="store_true",
                       help="recordings: play at the recorded pace and drop frames like a live camera")
    group.add_argument("--loop", action="store_true", help="recordings and folders: start again at the end")
    group.add_argument("--scene-frames", type=positive_int, default=None,
                       help="synthetic frames: frames per scene (default 150, five seconds of driving); "
                            "fewer gives a dataset more scenes")
    group.add_argument("--filters", type=filter_list, default=(),
                       help=f"RealSense depth filters, comma-separated, from {', '.join(FILTER_ORDER)} "
                            "(run in the SDK's order)")


def source_from_args(args: argparse.Namespace):
    return make_source(args.camera, source_options(args))


def source_options(args: argparse.Namespace) -> SourceOptions:
    """The :class:`SourceOptions` of :func:`add_source_arguments`' flags."""
    return SourceOptions(width=args.width, height=args.height, fps=args.fps, realtime=args.realtime,
                         loop=args.loop, filters=args.filters, scene_frames=getattr(args, "scene_frames", None))


def add_seg_model_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seg-model", metavar="SEGNET.onnx",
                        help="the camera's learned RGB-D segmentation (an exported segnet model, or 'segnet' for "
                             "the embedded one): what it calls an obstacle is added to the depth "
                             "segmentation on unlabelled frames, in the planners' costmaps and the safety check "
                             "(default: depth alone)")


def seg_model_path(args: argparse.Namespace):
    """``--seg-model`` as a Path, or None; a one-line UsageError for a file that is not there."""
    value = getattr(args, "seg_model", None)
    if value is None:
        return None
    path = Path(model_file(value))
    if not path.is_file():
        raise UsageError(f"--seg-model: {path} does not exist")
    return path
