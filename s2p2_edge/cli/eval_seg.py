"""``s2p2-edge eval-seg``: how well the depth segmentations see obstacles and ground, against a labelled source.

Every frame (at processing width, without its label) is segmented by each of ``--segmentation`` and
scored against its label: every labelled obstacle object within 5 m is *detected* when at least 70 % of
its footprint on the ground lies within 0.2 m of an obstacle cell of the safety check's costmap;
obstacle pixel recall; drivable precision and recall; the time per frame (see
:mod:`s2p2_edge.ppg.seg_eval`). ``--png DIR`` writes, per frame and segmentation, image | truth |
prediction | misses (labelled obstacle pixels missed in red, pixels called drivable that the label does not
call drivable in magenta).
"""

from __future__ import annotations

import json
from pathlib import Path

from ..errors import S2P2Error, UsageError
from ..planner import processing_frame
from ..ppg.pipeline import frame_extrinsics
from ..ppg.seg_eval import FrameScore, format_scores, score_frame, score_picture, summary
from ..ppg.segmentation import ORIGINS, SegmentationConfig
from ..progress import Progress
from ..sources import read_frames
from ..viz import write_png
from .common import (
    add_seg_model_argument,
    add_source_arguments,
    check_output_file,
    positive_int,
    seg_model_path,
    source_from_args,
)


def add_parser(sub):
    p = sub.add_parser(
        "eval-seg",
        help="obstacle and ground detection of the depth segmentations on labelled frames",
        description=__doc__,
    )
    add_source_arguments(p, frames_default=None, camera_default=None)
    p.add_argument(
        "--segmentation",
        default=None,
        help="comma-separated origins to compare (default: depth,geometric, and fused first when --seg-model is given)",
    )
    add_seg_model_argument(p)
    p.add_argument("--every", type=positive_int, default=1, help="score every N-th frame (default: 1)")
    p.add_argument("--png", metavar="DIR", help="write a picture per frame and segmentation into this folder")
    p.add_argument("--json", help="also write the results to this JSON file")
    return p


def run(args) -> int:
    net = seg_model_path(args)
    text = args.segmentation or ("fused,depth,geometric" if net is not None else "depth,geometric")
    origins = [o.strip() for o in text.split(",") if o.strip()]
    bad = [o for o in origins if o not in ORIGINS or o == "folder"]
    if bad or not origins:
        raise UsageError(
            f"--segmentation takes origins from {', '.join(o for o in ORIGINS if o != 'folder')}, got '{text}'"
        )
    if "fused" in origins and net is None:
        raise UsageError("--segmentation fused needs --seg-model SEGNET.onnx")
    if net is not None:
        from ..ppg.learned_segmentation import load_segnet

        load_segnet(net)  # a wrong model fails now, with one line
    if args.png and not Path(args.png).is_dir():
        raise UsageError(f"--png: folder {args.png} does not exist")
    check_output_file(args.json, "--json")
    scores: dict[str, list[FrameScore]] = {o: [] for o in origins}
    with source_from_args(args) as source, Progress("eval-seg", args.frames) as progress:
        for i, frame in enumerate(read_frames(source, args.frames)):
            progress.update()
            if i % args.every:
                continue
            if frame.label is None:
                raise UsageError(f"camera {args.camera} has no labels to score against (frame {frame.seq})")
            small = processing_frame(frame)
            truth_mount = frame.extrinsics or frame_extrinsics(small)
            name = f"{frame.seq:06d}"
            for origin in origins:
                seg = SegmentationConfig(origin=origin, net=net if origin == "fused" else None)
                score = score_frame(small, truth_mount, seg, name=name)
                scores[origin].append(score)
                if args.png:
                    write_png(Path(args.png) / f"{name}_{origin}.png", score_picture(small, score))
    if not any(scores.values()):
        raise S2P2Error(f"camera {args.camera} delivered no frame")
    for origin in origins:
        print(format_scores(scores[origin], origin))
        print()
    if args.json:
        Path(args.json).write_text(
            json.dumps(
                {
                    origin: {
                        "summary": summary(s),
                        "frames": [
                            {
                                "name": f.name,
                                "obstacle_recall": f.obstacle_recall,
                                "drivable_precision": f.drivable_precision,
                                "drivable_recall": f.drivable_recall,
                                "seconds": f.seconds,
                                "objects": [
                                    {"range_m": o.range_m, "coverage": o.coverage, "footprint_cells": o.footprint_cells}
                                    for o in f.objects
                                ],
                            }
                            for f in s
                        ],
                    }
                    for origin, s in scores.items()
                },
                indent=2,
                default=float,
            )
            + "\n"
        )
    return 0
