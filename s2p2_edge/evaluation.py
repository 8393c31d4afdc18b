"""SR and TC of any planner behind the one planning call (learned ONNX models or PPG's own planners)
on a PPG dataset, next to the PPG planner that labelled it — without torch."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from .errors import UsageError
from .frame import Frame
from .geometry import Pose2D
from .planner import PathPlanner
from .ppg import dataset as ds
from .ppg.metrics import Tally, costmap_distance, score_path
from .ppg.path import resample_path
from .ppg.planners import make_planner
from .ppg.rcm import RCMConfig, rcm_costmap
from .progress import Progress

TITLES = {"astar": "A*", "jps": "JPS", "rrtstar": "RRT*", "prm": "PRM"}
#: The paper's column order of planners in Table II.
PAPER_ORDER = ("astar", "jps", "rrtstar", "prm")


def _runtime_frame(stored, index: int) -> Frame:
    """The frame as PPG saw it, with the segmentation PPG used: a classical planner then plans on
    exactly the teacher's costmap."""
    return Frame(image=stored.image, depth=stored.depth, intrinsics=stored.intrinsics, timestamp_ns=1, seq=index,
                 label=stored.label, extrinsics=stored.extrinsics)


def compare_on_dataset(root: str | Path, split: str, planners: list[str], deltas: list[float],
                       learned: dict[tuple[str, str], PathPlanner] | None = None, max_samples: int | None = None,
                       tolerance_m: float = 0.5, job: str = "eval-ppg") -> dict:
    """Table II on a PPG dataset: every column plans every sample of ``split`` and is scored on the
    frame's ground truth.

    Columns, in order: ('PPG', planner, None) for each of ``planners`` (planning on the stored
    perceived costmap), then each ``learned[(group, planner)]`` (a runtime planner on the frame,
    e.g. ('E3RS', 'astar') for an E3RS trained on A* labels), then (f'RCM ({d:g})', planner, d)
    for every risk bound. Returns ``columns``, ``tallies`` (one :class:`Tally` per column),
    ``per_sample`` ((costmap distance, {column: success}) per sample, for the Fig. 5 curve) and
    ``samples``.
    """
    root = Path(root)
    manifest = ds.read_manifest(root)
    learned = learned or {}
    seed = manifest["seed"]
    snap = manifest["config"].get("start_snap_m", 3.0)
    instances = {name: make_planner(name, max_start_snap_m=snap,
                                    **({"seed": seed} if name in ("prm", "rrtstar") else {}))
                 for name in planners}
    columns = [("PPG", name, None) for name in planners] + [(g, n, None) for g, n in learned] + \
        [(f"RCM ({d:g})", name, d) for d in deltas for name in planners]
    tallies = {col: Tally() for col in columns}
    per_sample: list[tuple[float, dict]] = []
    frames = [f for f in manifest["frames"] if split == "all" or f["split"] == split]
    total = sum(f["samples"] for f in frames)
    if max_samples:
        total = min(total, max_samples)
    if total == 0:
        raise UsageError(f"the {split} split of {root} holds no samples")
    done = 0
    with Progress(job, total, unit="samples") as progress:
        for entry in frames:
            if done >= total:
                break
            frame = ds.read_frame(root, entry["index"])
            if frame.truth is None:
                raise UsageError(f"{root} has no ground-truth costmaps (make it from a synthetic source, or from "
                                 "labelled frames with --segmentation geometric or --noise)")
            maps = {None: frame.costmap}
            for d in deltas:
                maps[d] = rcm_costmap(frame.costmap.grid, frame.free_raw, frame.occupied_raw, frame.obstacle_counts,
                                      RCMConfig(delta=d))
            distance = costmap_distance(frame.costmap, frame.reference)
            runtime = _runtime_frame(frame, entry["index"]) if learned else None
            for k in range(entry["samples"]):
                if done >= total:
                    break
                sample = ds.read_sample(root, entry["index"], k)
                outcome = {}
                for col in columns:
                    group, name, delta = col
                    if (group, name) in learned and delta is None:
                        plan = learned[(group, name)].plan(runtime, Pose2D(*sample.goal))
                        score = score_path(plan.path.nodes, sample.goal, frame.truth, tolerance_m) \
                            if plan.path.ok else None
                    else:
                        result = instances[name].plan(maps[delta], (0.0, 0.0), sample.goal)
                        score = score_path(resample_path(result.path), sample.goal, frame.truth, tolerance_m) \
                            if result.ok else None
                    tallies[col].add(score)
                    outcome[col] = bool(score and score.success)
                per_sample.append((distance, outcome))
                done += 1
                progress.update()
    return {"columns": columns, "tallies": tallies, "per_sample": per_sample, "samples": done}


def format_table_ii(columns, tallies) -> str:
    """The paper's Table II layout: groups of planner columns, rows SR and TC."""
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


def quality_curve(per_sample, columns, bins: int) -> dict:
    """SR per costmap-quality bin (equal-count bins of Birk's distance D), the paper's Fig. 5."""
    if not per_sample:
        return {"text": "", "data": []}
    dist = np.array([d for d, _ in per_sample])
    edges = np.unique(np.quantile(dist, np.linspace(0, 1, bins + 1)))
    which = np.clip(np.searchsorted(edges, dist, side="right") - 1, 0, len(edges) - 2)
    lines = ["SR by costmap distance D (Birk; larger = worse perception):",
             "D range (m)      n  " + " ".join(f"{c[0][:4]}-{TITLES.get(c[1], c[1]):<5}" for c in columns)]
    data = []
    for b in range(len(edges) - 1):
        idx = np.flatnonzero(which == b)
        if not len(idx):
            continue
        rates = [float(np.mean([per_sample[i][1][c] for i in idx])) for c in columns]
        data.append({"d_min": float(edges[b]), "d_max": float(edges[b + 1]), "n": int(len(idx)), "sr": rates})
        lines.append(f"{edges[b]:6.2f}-{edges[b + 1]:<6.2f} {len(idx):5d}  " +
                     " ".join(f"{100 * r:9.1f}%" for r in rates))
    return {"text": "\n".join(lines), "data": data}


def evaluate_planner(planner: PathPlanner, root: str | Path, split: str = "test", max_samples: int | None = None,
                     tolerance_m: float = 0.5) -> dict:
    root = Path(root)
    manifest = ds.read_manifest(root)
    learned, teacher, latency = Tally(), Tally(), []
    frames = [f for f in manifest["frames"] if split == "all" or f["split"] == split]
    total = sum(f["samples"] for f in frames)
    total = min(total, max_samples) if max_samples else total
    with Progress("eval", total, unit="samples") as progress:
        for entry in frames:
            if learned.total >= total:
                break
            stored = ds.read_frame(root, entry["index"])
            truth = stored.truth if stored.truth is not None else stored.reference
            frame = _runtime_frame(stored, entry["index"])
            for k in range(entry["samples"]):
                if learned.total >= total:
                    break
                sample = ds.read_sample(root, entry["index"], k)
                t = time.perf_counter()
                plan = planner.plan(frame, Pose2D(*sample.goal))
                latency.append(time.perf_counter() - t)
                learned.add(score_path(plan.path.nodes, sample.goal, truth, tolerance_m) if plan.path.ok else None)
                teacher.add(score_path(sample.nodes, sample.goal, truth, tolerance_m) if sample.ok else None)
                progress.update()
    return {"samples": learned.total, "sr": learned.success_rate, "tc": learned.mean_turning_cost,
            "teacher_sr": teacher.success_rate, "teacher_tc": teacher.mean_turning_cost,
            "latency_ms_median": 1000 * float(np.median(latency)) if latency else float("nan")}


def table(name: str, planner: str, result: dict) -> str:
    """The Table II columns for one planner: 'Traditional (PPG)' next to the evaluated one."""
    title = TITLES.get(planner, planner)
    lines = [
        f"{'':8}{'PPG ' + title:>14}{name + ' ' + title:>14}   ({result['samples']} samples)",
        f"{'SR':8}{100 * result['teacher_sr']:13.1f}%{100 * result['sr']:13.1f}%",
        f"{'TC':8}{result['teacher_tc']:14.3f}{result['tc']:14.3f}",
    ]
    if "decoder_only_sr" in result:
        lines.append(f"E3RS path-mask IoU against the PPG labels {result['mask_iou']:.3f}; the depth decoder alone "
                     f"(whole image as mask) reaches SR {100 * result['decoder_only_sr']:.1f}%, "
                     f"TC {result['decoder_only_tc']:.3f}")
    if "latency_ms_median" in result:
        lines.append(f"median planning time {result['latency_ms_median']:.1f} ms per sample")
    return "\n".join(lines)
