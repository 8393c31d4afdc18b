"""Writing a PPG dataset: every frame of a source through PPG (:func:`s2p2_edge.ppg.pipeline.run_ppg`), on
worker processes, resumable (frames already written are skipped) and shardable across machines; then the
manifest and a preview image. ``s2p2-edge ppg`` is this, with its arguments."""

from __future__ import annotations

import concurrent.futures as cf
import dataclasses
import multiprocessing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import cv2
import numpy as np

from ..errors import UsageError
from ..geometry import GeometryError
from ..progress import Progress
from ..sources import FrameSource, read_frames
from ..viz import costmap_image, draw_path_on_costmap, write_png
from . import dataset as ds
from .pipeline import PPGConfig, run_ppg


@dataclass
class BuildSummary:
    """What one :func:`build_dataset` call did: goals labelled and planned, frames skipped (another shard's,
    or written before) and frames without a ground plane, seconds per PPG stage, and the manifest."""

    planned: int = 0
    ok: int = 0
    skipped: int = 0
    failed: int = 0
    stages: dict = field(default_factory=dict)
    manifest: dict = field(default_factory=dict)

    def stage_shares(self) -> str:
        total = max(sum(self.stages.values()), 1e-9)
        return " ".join(f"{k} {100 * v / total:.0f}%" for k, v in self.stages.items())


def _work(item):
    """In a worker: PPG on one frame, files written; returns (index, ok plans, plans, timings, error)."""
    root, index, frame, truth, config = item
    try:
        result = run_ppg(frame, config, truth_occupancy=truth, index=index)
    except GeometryError as err:
        return index, 0, 0, {}, str(err)
    ds.write_frame(root, index, result)
    return index, sum(s.ok for s in result.samples), len(result.samples), result.timings, ""


def build_dataset(
    source: FrameSource,
    out: Path,
    config: PPGConfig,
    source_name: str,
    frames: int | None = None,
    workers: int = 1,
    shard: tuple[int, int] = (0, 1),
    progress: Callable[[int | None], Progress] | None = None,
) -> BuildSummary:
    """PPG on the first ``frames`` frames of the open ``source`` (all: None) into the dataset folder ``out``
    (created; an existing one must have been made with the same ``config`` and source, and is resumed), this
    shard's frames only (``shard`` = (i, n): every n-th from the i-th), on ``workers`` processes with at most
    twice as many frames in flight. ``progress(total)`` makes the progress reporter (default: ``ppg``'s line)."""
    info = source.info()
    if frames is None and info.endless:
        raise UsageError(f"camera {source_name} does not end by itself; say how many frames (--frames N)")
    config_dict = config.to_dict()
    ds.check_compatible(out, config_dict, source_name)
    out.mkdir(parents=True, exist_ok=True)
    shard_i, shard_n = shard
    summary = BuildSummary()
    total = frames if frames is not None else info.frames
    context = multiprocessing.get_context("fork") if workers > 1 else None
    pool = cf.ProcessPoolExecutor(workers, mp_context=context) if workers > 1 else None
    pending: set = set()
    reporter = progress(total) if progress is not None else Progress("ppg", total)

    def collect(results) -> None:
        for _index, n_ok, n, timings, error in results:
            summary.failed += bool(error)
            summary.ok, summary.planned = summary.ok + n_ok, summary.planned + n
            for k, v in timings.items():
                summary.stages[k] = summary.stages.get(k, 0.0) + v
            reporter.update()

    try:
        with reporter:
            for index, frame in enumerate(read_frames(source, frames)):
                if index % shard_n != shard_i or ds.is_complete(out, index, config.goals_per_frame):
                    summary.skipped += 1
                    reporter.update()
                    continue
                truth = frame.truth.occupancy(config.costmap.grid) if frame.truth is not None else None
                item = (out, index, dataclasses.replace(frame, truth=None), truth, config)
                if pool is None:
                    collect([_work(item)])
                    continue
                pending.add(pool.submit(_work, item))
                if len(pending) >= 2 * workers:  # bounded: frames wait in the source, not in memory
                    done, pending = cf.wait(pending, return_when=cf.FIRST_COMPLETED)
                    collect(f.result() for f in done)
            if pool is not None:
                collect(f.result() for f in cf.wait(pending)[0])
    finally:
        if pool is not None:
            pool.shutdown(cancel_futures=True)
    summary.manifest = ds.write_manifest(out, config_dict, source_name, config.seed)
    write_preview(out, summary.manifest)
    return summary


def write_preview(root: Path, manifest: dict, count: int = 4) -> Path | None:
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
    if not rows:
        return None
    width = max(r.shape[1] for r in rows)
    path = root / "preview.png"
    write_png(path, np.vstack([np.pad(r, ((0, 0), (0, width - r.shape[1]), (0, 0))) for r in rows]))
    return path
