"""SR and TC of any planner behind the one planning call (learned ONNX models or PPG's own planners)
on a PPG dataset, next to the PPG planner that labelled it — without torch."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from .frame import Frame
from .geometry import Pose2D
from .planner import PathPlanner
from .ppg import dataset as ds
from .ppg.metrics import Tally, score_path
from .progress import Progress

TITLES = {"astar": "A*", "jps": "JPS", "rrtstar": "RRT*", "prm": "PRM"}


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
            # the frame as PPG saw it, with the segmentation PPG used: a classical planner then plans on
            # exactly the teacher's costmap
            frame = Frame(image=stored.image, depth=stored.depth, intrinsics=stored.intrinsics, timestamp_ns=1,
                          seq=entry["index"], label=stored.label, extrinsics=stored.extrinsics)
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
