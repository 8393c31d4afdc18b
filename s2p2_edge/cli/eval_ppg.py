"""``s2p2-edge eval-ppg``: SR and TC of the PPG planners and the RCM baseline on a PPG dataset.

Every planner plans, for every sample of the split, from the robot to the sample's goal on the
*perceived* costmap stored with the frame (or on the RCM costmap built from the same points),
and the 25-node path is scored against the frame's *ground-truth* costmap, as the paper's
Table II does for its 'Traditional (PPG)' and RCM columns.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..errors import UsageError
from ..evaluation import TITLES
from ..ppg import dataset as ds
from ..ppg.metrics import Tally, costmap_distance, score_path
from ..ppg.path import resample_path
from ..ppg.planners import PLANNERS, make_planner
from ..ppg.rcm import RCMConfig, rcm_costmap
from ..progress import Progress
from .common import positive_int

PAPER_ORDER = ("astar", "jps", "rrtstar", "prm")


def add_parser(sub):
    p = sub.add_parser("eval-ppg", help="SR and TC of the PPG planners and RCM on a dataset (Table II)",
                       description=__doc__)
    p.add_argument("--dataset", required=True, help="a folder written by s2p2-edge ppg")
    p.add_argument("--split", default="test", choices=["train", "val", "test", "all"])
    p.add_argument("--planners", default=",".join(PAPER_ORDER), help="comma-separated (default: all four)")
    p.add_argument("--rcm", default="0.01,0.1", help="RCM risk bounds, comma-separated ('' for none)")
    p.add_argument("--max-samples", type=positive_int, help="evaluate at most this many samples")
    p.add_argument("--tolerance", type=float, default=0.5, help="goal tolerance in metres (default: 0.5)")
    p.add_argument("--bins", type=positive_int, default=6, help="costmap-quality bins for the SR curve (Fig. 5)")
    p.add_argument("--json", help="also write the results to this JSON file")
    return p


def run(args) -> int:
    root = Path(args.dataset)
    manifest = ds.read_manifest(root)
    planners = [p.strip() for p in args.planners.split(",") if p.strip()]
    unknown = [p for p in planners if p not in PLANNERS]
    if unknown:
        raise UsageError(f"unknown planner(s) {', '.join(unknown)}; choose from {', '.join(sorted(PLANNERS))}")
    try:
        deltas = [float(d) for d in args.rcm.split(",") if d.strip()]
    except ValueError:
        raise UsageError(f"--rcm takes risk bounds like 0.01,0.1, got '{args.rcm}'") from None
    seed = manifest["seed"]
    snap = manifest["config"].get("start_snap_m", 3.0)
    instances = {name: make_planner(name, max_start_snap_m=snap,
                                    **({"seed": seed} if name in ("prm", "rrtstar") else {}))
                 for name in planners}
    columns = [("PPG", name, None) for name in planners] + [(f"RCM ({d:g})", name, d) for d in deltas
                                                             for name in planners]
    tallies = {col: Tally() for col in columns}
    per_sample: list[tuple[float, dict]] = []  # (costmap distance, success per column)

    frames = [f for f in manifest["frames"] if args.split == "all" or f["split"] == args.split]
    total = sum(f["samples"] for f in frames)
    if args.max_samples:
        total = min(total, args.max_samples)
    if total == 0:
        raise UsageError(f"the {args.split} split of {root} holds no samples")
    done = 0
    with Progress("eval-ppg", total, unit="samples") as progress:
        for entry in frames:
            frame = ds.read_frame(root, entry["index"])
            if frame.truth is None:
                raise UsageError(f"{root} has no ground-truth costmaps (make it from a synthetic source, or from "
                                 "labelled frames with --segmentation geometric or --noise)")
            maps = {None: frame.costmap}
            for d in deltas:
                maps[d] = rcm_costmap(frame.costmap.grid, frame.free_raw, frame.occupied_raw, frame.obstacle_counts,
                                      RCMConfig(delta=d))
            distance = costmap_distance(frame.costmap, frame.reference)
            for k in range(entry["samples"]):
                if done >= total:
                    break
                sample = ds.read_sample(root, entry["index"], k)
                outcome = {}
                for col in columns:
                    _, name, delta = col
                    result = instances[name].plan(maps[delta], (0.0, 0.0), sample.goal)
                    score = score_path(resample_path(result.path), sample.goal, frame.truth, args.tolerance) \
                        if result.ok else None
                    tallies[col].add(score)
                    outcome[col] = bool(score and score.success)
                per_sample.append((distance, outcome))
                done += 1
                progress.update()
            if done >= total:
                break

    print(_table(columns, tallies))
    curve = _quality_curve(per_sample, columns, args.bins)
    print()
    print(curve["text"])
    if args.json:
        Path(args.json).write_text(json.dumps({
            "dataset": str(root), "split": args.split, "samples": done,
            "results": [{"group": g, "planner": n, "delta": d, "sr": tallies[(g, n, d)].success_rate,
                         "tc": tallies[(g, n, d)].mean_turning_cost} for g, n, d in columns],
            "quality_curve": curve["data"]}, indent=2) + "\n")
    return 0


def _table(columns, tallies) -> str:
    groups = []
    for g, _, _ in columns:
        if g not in groups:
            groups.append(g)
    head1, head2, sr, tc = ["metric"], [""], ["SR"], ["TC"]
    for g in groups:
        cols = [c for c in columns if c[0] == g]
        head1.append(g.center(8 * len(cols) - 1))
        for col in cols:
            head2.append(f"{TITLES.get(col[1], col[1]):>7}")
            sr.append(f"{100 * tallies[col].success_rate:6.1f}%")
            tc.append(f"{tallies[col].mean_turning_cost:7.3f}")
    rows = [head1, head2, sr, tc]
    return "\n".join(f"{r[0]:<7}" + " ".join(r[1:]) for r in rows)


def _quality_curve(per_sample, columns, bins: int) -> dict:
    """SR per costmap-quality bin (equal-count bins of Birk's distance), the paper's Fig. 5."""
    if not per_sample:
        return {"text": "", "data": []}
    dist = np.array([d for d, _ in per_sample])
    edges = np.unique(np.quantile(dist, np.linspace(0, 1, bins + 1)))
    which = np.clip(np.searchsorted(edges, dist, side="right") - 1, 0, len(edges) - 2)
    lines = ["SR by costmap distance D (Birk; larger = worse perception):",
             "D range (m)      n  " + " ".join(f"{c[0][:3]}-{TITLES.get(c[1], c[1]):<5}" for c in columns)]
    data = []
    for b in range(len(edges) - 1):
        idx = np.flatnonzero(which == b)
        if not len(idx):
            continue
        rates = [float(np.mean([per_sample[i][1][c] for i in idx])) for c in columns]
        data.append({"d_min": float(edges[b]), "d_max": float(edges[b + 1]), "n": int(len(idx)), "sr": rates})
        lines.append(f"{edges[b]:6.2f}-{edges[b + 1]:<6.2f} {len(idx):5d}  " +
                     " ".join(f"{100 * r:8.1f}%" for r in rates))
    return {"text": "\n".join(lines), "data": data}
