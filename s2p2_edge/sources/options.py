"""The frame-source options every command that reads frames offers (``--camera``, ``--frames``, ...), as a
table (:mod:`s2p2_edge.options`), and the source they make."""

from __future__ import annotations

from typing import Any, Mapping

from ..options import FLAG, Option, bounded_float, positive_int
from .realsense.config import FILTER_ORDER
from .registry import camera_help

GROUP = "frame source"


def filter_list(text: str) -> tuple[str, ...]:
    """``spatial,temporal``: RealSense depth filters; a ValueError naming the unknown ones."""
    names = tuple(n.strip() for n in text.split(",") if n.strip())
    unknown = [n for n in names if n not in FILTER_ORDER]
    if unknown:
        raise ValueError(f"unknown filter(s) {', '.join(unknown)}; choose from {', '.join(FILTER_ORDER)}")
    return names


def source_options(frames_default: int | None, camera_default: str | None = "synthetic") -> list[Option]:
    return [
        Option(
            "camera",
            f"where frames come from: {camera_help()} (default: %(default)s)",
            default=camera_default,
            required=camera_default is None,
            group=GROUP,
        ),
        Option(
            "frames",
            "stop after this many frames (a synthetic or live source never ends by itself)"
            + (" (default: %(default)s)" if frames_default else ""),
            positive_int,
            frames_default,
            group=GROUP,
        ),
        Option("width", "colour/depth width for live cameras and synthetic frames", positive_int, group=GROUP),
        Option("height", "colour/depth height for live cameras and synthetic frames", positive_int, group=GROUP),
        Option("fps", "frame rate for live cameras (and nominal rate elsewhere)", positive_int, group=GROUP),
        Option(
            "realtime",
            "recordings: play at the recorded pace and drop frames like a live camera",
            default=False,
            kind=FLAG,
            group=GROUP,
        ),
        Option("loop", "recordings and folders: start again at the end", default=False, kind=FLAG, group=GROUP),
        Option(
            "scene-frames",
            "synthetic frames: frames per scene (default 150, five seconds of driving); fewer "
            "gives a dataset more scenes",
            positive_int,
            group=GROUP,
        ),
        Option(
            "objects-ahead",
            "synthetic frames: this fraction of the scenes puts one to three small objects "
            "(cones, bottles, bags, boxes, people) 1.6-3.2 m straight ahead of the robot, which stops short of "
            "them (default 0)",
            bounded_float(0.0, 1.0),
            group=GROUP,
        ),
        Option(
            "filters",
            f"RealSense depth filters, comma-separated, from {', '.join(FILTER_ORDER)} (run in the SDK's order)",
            filter_list,
            (),
            group=GROUP,
        ),
    ]


def seg_model_option() -> Option:
    return Option(
        "seg-model",
        "the camera's learned RGB-D segmentation (an exported segnet model, or 'segnet' for "
        "the embedded one): what it calls an obstacle is added to the depth segmentation on unlabelled "
        "frames, in the planners' costmaps and the safety check (default: depth alone)",
        metavar="SEGNET.onnx",
    )


def source_options_from(values: Mapping[str, Any]):
    """The :class:`~s2p2_edge.sources.SourceOptions` the values of :func:`source_options` give."""
    from . import SourceOptions

    return SourceOptions(
        width=values.get("width"),
        height=values.get("height"),
        fps=values.get("fps"),
        realtime=bool(values.get("realtime")),
        loop=bool(values.get("loop")),
        filters=values.get("filters") or (),
        scene_frames=values.get("scene_frames"),
        objects_ahead=values.get("objects_ahead"),
    )


def make_source_from(values: Mapping[str, Any]):
    """The (unopened) frame source the values of :func:`source_options` name."""
    from . import make_source

    return make_source(values["camera"], source_options_from(values))
