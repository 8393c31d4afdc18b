"""``s2p2-edge ppg``: self-supervised path and goal labels from any RGB-D source (S2P2's PPG)."""

from __future__ import annotations

import os
from pathlib import Path

from ..errors import UsageError
from ..ppg import dataset as ds
from ..ppg.builder import build_dataset
from ..ppg.build import CostmapConfig
from ..ppg.pipeline import GoalSampling, PPGConfig, parse_shard
from ..ppg.planners import PLANNERS
from ..ppg.segmentation import SegmentationConfig
from .common import add_seg_model_argument, add_source_arguments, positive_int, seg_model_path, source_from_args


def add_parser(sub):
    p = sub.add_parser(
        "ppg",
        help="generate self-supervised path labels (PPG) from a source",
        description="Plan paths to random goals on costmaps built from RGB-D frames (S2P2 Algorithm 1) "
        "and write the path and goal labels, costmaps and 25-node paths as a dataset.",
    )
    add_source_arguments(p, frames_default=None)
    p.add_argument("--out", required=True, help="dataset folder (created; an existing one is resumed)")
    p.add_argument("--planner", choices=sorted(PLANNERS), default="astar", help="planner (default: %(default)s)")
    p.add_argument("--goals-per-frame", type=positive_int, default=4, help="random goals per frame (default: 4)")
    p.add_argument(
        "--detour-goals",
        type=float,
        default=0.0,
        metavar="FRACTION",
        help="share of feasible goals drawn behind or beside obstacles, where a straight line from the "
        "robot is blocked and the path must bend: data that needs the image (0..1, default: 0)",
    )
    p.add_argument(
        "--safe-labels",
        action="store_true",
        help="plan on the runtime safety check's traversable cells (ground seen free in the frame, the "
        "robot's footprint on it, the blind zone ahead) instead of Algorithm 1's free cells: every "
        "label is then a path serve's check accepts on the frame as PPG saw it (others are dropped)",
    )
    p.add_argument(
        "--label-margin",
        type=float,
        default=0.2,
        metavar="M",
        help="plan first with M metres of room to the inflated obstacles (with --safe-labels: M metres "
        "inside the traversable cells), then, where that finds no path to the goal itself (or none the check "
        "accepts), without: labels a model can deviate from a little and stay clear (default: "
        "%(default)s; 0: the paper's shortest paths, along the obstacles' edge)",
    )
    p.add_argument(
        "--split-group",
        type=positive_int,
        default=1,
        metavar="N",
        help="every N consecutive frames share a split: a synthetic source's --scene-frames, or about 150 "
        "(five seconds) for a recording, so that near-duplicate frames are never both trained on "
        "and tested on (default: 1, by frame)",
    )
    p.add_argument(
        "--segmentation",
        default="label",
        help="drivable/obstacle pixels from: label (the source's), depth (depth only, as SSLG: what a "
        "camera uses), fused (depth plus --seg-model's obstacles), geometric (the first depth "
        "heuristic, for comparison) or folder:PATH (label PNGs NNNNNN.png by frame number) "
        "(default: %(default)s)",
    )
    add_seg_model_argument(p)
    p.add_argument("--noise", type=float, default=0.0, help="perception-noise strength in [0, 1] on the segmentation")
    p.add_argument("--input-size", default="224x320", help="HxW the labels are made at (the model's input)")
    p.add_argument("--seed", type=int, default=0, help="seed of goals, planners, noise and split (default: 0)")
    p.add_argument("--workers", type=positive_int, default=os.cpu_count() or 1, help="processes (default: all cores)")
    p.add_argument("--shard", default="0/1", help="i/n: this machine's share, every n-th frame from the i-th")
    p.add_argument("--merge", nargs="+", metavar="DIR", help="instead of generating: merge shard folders into --out")
    return p


def _config(args) -> PPGConfig:
    try:
        h, w = (int(v) for v in args.input_size.lower().split("x"))
    except ValueError:
        raise UsageError(f"--input-size takes HxW, e.g. 224x320, got '{args.input_size}'") from None
    origin, _, folder = args.segmentation.partition(":")
    net = seg_model_path(args)
    if net is not None and origin != "fused":
        raise UsageError("--seg-model is used by --segmentation fused only")
    seg = SegmentationConfig(
        origin=origin, folder=Path(folder) if folder else None, noise=args.noise, noise_seed=args.seed, net=net
    )
    return PPGConfig(
        width=w,
        height=h,
        planner=args.planner,
        planner_options={"seed": args.seed} if args.planner in ("prm", "rrtstar") else {},
        goals_per_frame=args.goals_per_frame,
        seed=args.seed,
        costmap=CostmapConfig(),
        segmentation=seg,
        goals=_goals(args),
        safe_labels=args.safe_labels,
        label_margin_m=_margin(args),
        split_group=args.split_group,
    )


def _margin(args) -> float:
    if not 0.0 <= args.label_margin <= 1.0:
        raise UsageError(f"--label-margin takes 0..1 metres, got {args.label_margin}")
    return args.label_margin


def _goals(args) -> GoalSampling:
    try:
        return GoalSampling(detour_fraction=args.detour_goals)
    except ValueError as err:
        raise UsageError(f"--detour-goals: {err}") from None


def run(args) -> int:
    out = Path(args.out)
    if args.merge:
        manifest = ds.merge(out, [Path(p) for p in args.merge])
        print(f"merged {len(args.merge)} folders into {out}: {manifest['total_samples']} samples")
        return 0
    config = _config(args)
    shard = parse_shard(args.shard)
    source_name = str(args.camera) + (f" (scene frames {args.scene_frames})" if args.scene_frames else "")
    with source_from_args(args) as source:
        done = build_dataset(source, out, config, source_name, frames=args.frames, workers=args.workers, shard=shard)
    manifest = done.manifest
    print(
        f"wrote {out}: {done.planned} goals on {done.planned // max(config.goals_per_frame, 1)} new frames, "
        f"{done.ok} planned, {done.skipped} frames skipped (other shards or done before), {done.failed} frames "
        f"without a ground plane; dataset now {manifest['total_samples']} samples {manifest['samples']}"
    )
    if done.stages:
        print(f"time per stage: {done.stage_shares()}")
    if manifest["total_samples"]:
        print(ds.format_mix(ds.path_mix(out)))
    return 0
