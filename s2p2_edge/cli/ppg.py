"""``s2p2-edge ppg``: self-supervised path and goal labels from any RGB-D source (S2P2's PPG)."""

from __future__ import annotations

import concurrent.futures as cf
import dataclasses
import multiprocessing
import os
from pathlib import Path

import cv2
import numpy as np

from ..errors import UsageError
from ..geometry import GeometryError
from ..ppg import dataset as ds
from ..ppg.build import CostmapConfig
from ..ppg.pipeline import GoalSampling, PPGConfig, parse_shard, run_ppg
from ..ppg.planners import PLANNERS
from ..ppg.segmentation import SegmentationConfig
from ..progress import Progress
from ..sources import read_frames
from ..viz import costmap_image, draw_path_on_costmap, write_png
from .common import add_seg_model_argument, add_source_arguments, positive_int, seg_model_path, source_from_args


def add_parser(sub):
    p = sub.add_parser("ppg", help="generate self-supervised path labels (PPG) from a source",
                       description="Plan paths to random goals on costmaps built from RGB-D frames (S2P2 Algorithm 1) "
                                   "and write the path and goal labels, costmaps and 25-node paths as a dataset.")
    add_source_arguments(p, frames_default=None)
    p.add_argument("--out", required=True, help="dataset folder (created; an existing one is resumed)")
    p.add_argument("--planner", choices=sorted(PLANNERS), default="astar", help="planner (default: %(default)s)")
    p.add_argument("--goals-per-frame", type=positive_int, default=4, help="random goals per frame (default: 4)")
    p.add_argument("--detour-goals", type=float, default=0.0, metavar="FRACTION",
                   help="share of feasible goals drawn behind or beside obstacles, where a straight line from the "
                        "robot is blocked and the path must bend: data that needs the image (0..1, default: 0)")
    p.add_argument("--safe-labels", action="store_true",
                   help="plan on the runtime safety check's traversable cells (ground seen free in the frame, the "
                        "robot's footprint on it, the blind zone ahead) instead of Algorithm 1's free cells: every "
                        "label is then a path serve's check accepts on the frame as PPG saw it (others are dropped)")
    p.add_argument("--label-margin", type=float, default=0.2, metavar="M",
                   help="with --safe-labels: plan first M metres inside the traversable cells (beyond the blind "
                        "zone), then, where that finds no path the check accepts, on all of them: labels with room "
                        "to the check's limits (default: %(default)s; 0: none)")
    p.add_argument("--split-group", type=positive_int, default=1, metavar="N",
                   help="every N consecutive frames share a split: a synthetic source's --scene-frames, or about 150 "
                        "(five seconds) for a recording, so that near-duplicate frames are never both trained on "
                        "and tested on (default: 1, by frame)")
    p.add_argument("--segmentation", default="label",
                   help="drivable/obstacle pixels from: label (the source's), depth (depth only, as SSLG: what a "
                        "camera uses), fused (depth plus --seg-model's obstacles), geometric (the first depth "
                        "heuristic, for comparison) or folder:PATH (label PNGs NNNNNN.png by frame number) "
                        "(default: %(default)s)")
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
    seg = SegmentationConfig(origin=origin, folder=Path(folder) if folder else None, noise=args.noise,
                             noise_seed=args.seed, net=net)
    return PPGConfig(width=w, height=h, planner=args.planner, planner_options={"seed": args.seed}
                     if args.planner in ("prm", "rrtstar") else {}, goals_per_frame=args.goals_per_frame,
                     seed=args.seed, costmap=CostmapConfig(), segmentation=seg, goals=_goals(args),
                     safe_labels=args.safe_labels, label_margin_m=_margin(args), split_group=args.split_group)


def _margin(args) -> float:
    if not 0.0 <= args.label_margin <= 1.0:
        raise UsageError(f"--label-margin takes 0..1 metres, got {args.label_margin}")
    return args.label_margin


def _goals(args) -> GoalSampling:
    try:
        return GoalSampling(detour_fraction=args.detour_goals)
    except ValueError as err:
        raise UsageError(f"--detour-goals: {err}") from None


def _work(item):
    """In a worker: PPG on one frame, files written; returns (ok plans, plans, timings)."""
    root, index, frame, truth, config = item
    try:
        result = run_ppg(frame, config, truth_occupancy=truth, index=index)
    except GeometryError as err:
        return index, 0, 0, {}, str(err)
    ds.write_frame(root, index, result)
    return index, sum(s.ok for s in result.samples), len(result.samples), result.timings, ""


def run(args) -> int:
    out = Path(args.out)
    if args.merge:
        manifest = ds.merge(out, [Path(p) for p in args.merge])
        print(f"merged {len(args.merge)} folders into {out}: {manifest['total_samples']} samples")
        return 0
    config = _config(args)
    shard_i, shard_n = parse_shard(args.shard)
    source_name = str(args.camera) + (f" (scene frames {args.scene_frames})" if args.scene_frames else "")
    config_dict = config.to_dict()
    ds.check_compatible(out, config_dict, source_name)
    out.mkdir(parents=True, exist_ok=True)
    ok = planned = skipped = failed = 0
    stage: dict = {}
    with source_from_args(args) as source:
        info = source.info()
        if args.frames is None and info.endless:
            raise UsageError(f"camera {args.camera} does not end by itself; say how many frames with --frames N")
        total = args.frames if args.frames is not None else info.frames
        context = multiprocessing.get_context("fork") if args.workers > 1 else None
        pool = cf.ProcessPoolExecutor(args.workers, mp_context=context) if args.workers > 1 else None
        pending: set = set()

        def collect(results):
            nonlocal ok, planned, failed
            for _index, n_ok, n, timings, error in results:
                if error:
                    failed += 1
                ok, planned = ok + n_ok, planned + n
                for k, v in timings.items():
                    stage[k] = stage.get(k, 0.0) + v
                progress.update()

        with Progress("ppg", total) as progress:
            for index, frame in enumerate(read_frames(source, args.frames)):
                if index % shard_n != shard_i or ds.is_complete(out, index, config.goals_per_frame):
                    skipped += 1
                    progress.update()
                    continue
                truth = frame.truth.occupancy(config.costmap.grid) if frame.truth is not None else None
                item = (out, index, dataclasses.replace(frame, truth=None), truth, config)
                if pool is None:
                    collect([_work(item)])
                    continue
                pending.add(pool.submit(_work, item))
                if len(pending) >= 2 * args.workers:  # bounded: frames wait in the source, not in memory
                    done, pending = cf.wait(pending, return_when=cf.FIRST_COMPLETED)
                    collect(f.result() for f in done)
            if pool is not None:
                collect(f.result() for f in cf.wait(pending)[0])
                pool.shutdown()
    manifest = ds.write_manifest(out, config_dict, source_name, config.seed)
    _preview(out, manifest)
    share = " ".join(f"{k} {100 * v / max(sum(stage.values()), 1e-9):.0f}%" for k, v in stage.items())
    print(f"wrote {out}: {planned} goals on {planned // max(config.goals_per_frame, 1)} new frames, "
          f"{ok} planned, {skipped} frames skipped (other shards or done before), {failed} frames without a ground "
          f"plane; dataset now {manifest['total_samples']} samples {manifest['samples']}")
    if share:
        print(f"time per stage: {share}")
    if manifest["total_samples"]:
        print(ds.format_mix(ds.path_mix(out)))
    return 0


def _preview(root: Path, manifest: dict, count: int = 4) -> None:
    """preview.png: for a few samples, the costmap with the path | L_P (green) and L_G (blue) over RGB."""
    rows = []
    for entry in manifest["frames"][:count]:
        if not entry["samples"]:
            continue
        frame = ds.read_frame(root, entry["index"])
        sample = ds.read_sample(root, entry["index"], 0)
        top = costmap_image(frame.costmap.cells, scale=2)
        if sample.ok:
            draw_path_on_costmap(top, frame.costmap.grid, np.vstack([[0.0, 0.0], sample.nodes]), scale=2)
        img = frame.image.copy()
        img[sample.path_label > 0] = (0.5 * img[sample.path_label > 0] + [0, 127, 0]).astype(np.uint8)
        img[sample.goal_label > 0] = (0.5 * img[sample.goal_label > 0] + [127, 0, 0]).astype(np.uint8)
        img = cv2.resize(img, (int(img.shape[1] * top.shape[0] / img.shape[0]), top.shape[0]))
        rows.append(np.hstack([top, img]))
    if rows:
        width = max(r.shape[1] for r in rows)
        write_png(root / "preview.png", np.vstack([np.pad(r, ((0, 0), (0, width - r.shape[1]), (0, 0))) for r in rows]))
