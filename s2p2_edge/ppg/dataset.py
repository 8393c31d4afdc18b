"""The PPG dataset on disk: one file per frame, one per sample, and a manifest.

::

    DIR/manifest.json                 config, camera, counts, the split of every frame
    DIR/frames/FFFFFF.npz             image (BGR uint8), depth (uint16 mm), label, costmap cells,
                                      truth and reference cells, point counts, intrinsics, extrinsics
    DIR/frames/FFFFFF.json            intrinsics, extrinsics, which samples were planned (for the manifest)
    DIR/samples/FFFFFF_KK.npz         goal (x, y, theta), nodes (25 x 2 m), ok, reason, goal_used,
                                      path_label and goal_label (bit-packed)
    DIR/preview.png

``FFFFFF`` is the frame's index in the source, so shards of one source (``--shard i/n``
takes every n-th frame from the i-th) never collide, a run that was interrupted resumes
by skipping frames whose files are complete, and shard folders merge by copying files.
Every file is written to a temporary name and renamed, so a file that exists is whole.
The split (the paper's 60/20/20) is a function of the frame index and the seed, so it
does not depend on sharding, and all samples of one frame fall into one split.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import __version__
from ..errors import UsageError
from ..geometry import Extrinsics, GridSpec, Intrinsics, depth_to_raw
from .costmap import Costmap
from .pipeline import FrameResult

SPLITS = (("train", 0.6), ("val", 0.2), ("test", 0.2))
FORMAT_VERSION = 1


def split_of(index: int, seed: int, group: int = 1) -> str:
    """The split of frame ``index``: every ``group`` consecutive frames share one (near-duplicate frames of
    one scene or a few seconds of a recording then never sit on both sides of train and test)."""
    key = f"{seed}:{index}" if group <= 1 else f"{seed}:g{group}:{index // group}"
    h = int.from_bytes(hashlib.sha256(key.encode()).digest()[:8], "little") / 2.0**64
    edge = 0.0
    for name, share in SPLITS:
        edge += share
        if h < edge:
            return name
    return SPLITS[-1][0]


def _atomic_savez(path: Path, **arrays) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as fh:
        np.savez_compressed(fh, **arrays)
    os.replace(tmp, path)


def frame_path(root: Path, index: int) -> Path:
    return root / "frames" / f"{index:06d}.npz"


def sample_path(root: Path, index: int, k: int) -> Path:
    return root / "samples" / f"{index:06d}_{k:02d}.npz"


def is_complete(root: Path, index: int, samples_per_frame: int) -> bool:
    return frame_path(root, index).is_file() and all(
        sample_path(root, index, k).is_file() for k in range(samples_per_frame)
    )


def write_frame(root: Path, index: int, result: FrameResult) -> None:
    """Write one frame's files (samples first, the frame file last: it marks the frame done)."""
    (root / "frames").mkdir(parents=True, exist_ok=True)
    (root / "samples").mkdir(parents=True, exist_ok=True)
    f = result.frame
    for k, s in enumerate(result.samples):
        _atomic_savez(
            sample_path(root, index, k),
            goal=s.goal,
            nodes=s.nodes.astype(np.float32),
            ok=s.ok,
            reason=s.reason,
            goal_used=s.goal_used,
            goal_replaced=s.goal_replaced,
            planner=s.planner,
            path_label=np.packbits(s.path_label if s.path_label is not None else np.zeros(f.depth.shape, np.uint8)),
            goal_label=np.packbits(s.goal_label),
            shape=np.array(f.depth.shape),
        )
    grid = result.build.costmap.grid
    meta = {
        "index": index,
        "seq": f.seq,
        "intrinsics": f.intrinsics.to_dict(),
        "extrinsics": result.extrinsics.to_dict(),
        "planned": [bool(s.ok) for s in result.samples],
        "has_truth": result.truth is not None,
    }
    tmp = frame_path(root, index).with_suffix(".json.tmp")
    tmp.write_text(json.dumps(meta))
    os.replace(tmp, frame_path(root, index).with_suffix(".json"))
    extra = {} if result.truth is None else {"truth_cells": result.truth.cells}
    _atomic_savez(
        frame_path(root, index),
        image=f.image,
        depth=depth_to_raw(f.depth, 0.001),
        label=result.label,
        cells=result.build.costmap.cells,
        reference_cells=result.reference.cells,
        drivable_counts=result.build.drivable_counts,
        obstacle_counts=result.build.obstacle_counts,
        free_raw=result.build.free_raw,
        occupied_raw=result.build.occupied_raw,
        intrinsics=json.dumps(f.intrinsics.to_dict()),
        extrinsics=json.dumps(result.extrinsics.to_dict()),
        grid=json.dumps(grid.__dict__),
        seq=f.seq,
        **extra,
    )


@dataclass
class StoredFrame:
    index: int
    image: np.ndarray
    depth: np.ndarray  # float32 metres
    label: np.ndarray
    costmap: Costmap
    truth: Costmap | None
    reference: Costmap  # Algorithm 1 on the true labels (the costmap-distance reference)
    drivable_counts: np.ndarray
    obstacle_counts: np.ndarray
    free_raw: np.ndarray  # free hulls before constriction
    occupied_raw: np.ndarray  # obstacle hulls before inflation
    intrinsics: Intrinsics
    extrinsics: Extrinsics


@dataclass
class StoredSample:
    index: int
    k: int
    goal: np.ndarray
    nodes: np.ndarray
    ok: bool
    reason: str
    goal_used: np.ndarray
    goal_replaced: bool
    path_label: np.ndarray
    goal_label: np.ndarray
    planner: str = ""  # who planned the label ('' in datasets made before it was recorded)


def read_frame(root: Path, index: int) -> StoredFrame:
    with np.load(frame_path(root, index)) as z:
        grid = GridSpec(**json.loads(str(z["grid"])))
        return StoredFrame(
            index=index,
            image=z["image"],
            depth=z["depth"].astype(np.float32) * np.float32(0.001),
            label=z["label"],
            costmap=Costmap(grid, z["cells"]),
            reference=Costmap(grid, z["reference_cells"]),
            truth=Costmap(grid, z["truth_cells"]) if "truth_cells" in z else None,
            drivable_counts=z["drivable_counts"],
            obstacle_counts=z["obstacle_counts"],
            free_raw=z["free_raw"],
            occupied_raw=z["occupied_raw"],
            intrinsics=Intrinsics.from_dict(json.loads(str(z["intrinsics"]))),
            extrinsics=Extrinsics.from_dict(json.loads(str(z["extrinsics"]))),
        )


def read_sample(root: Path, index: int, k: int) -> StoredSample:
    with np.load(sample_path(root, index, k)) as z:
        shape = tuple(int(v) for v in z["shape"])
        n = shape[0] * shape[1]
        return StoredSample(
            index=index,
            k=k,
            goal=z["goal"],
            nodes=z["nodes"].astype(np.float64),
            ok=bool(z["ok"]),
            reason=str(z["reason"]),
            goal_used=z["goal_used"],
            goal_replaced=bool(z["goal_replaced"]),
            path_label=np.unpackbits(z["path_label"])[:n].reshape(shape),
            goal_label=np.unpackbits(z["goal_label"])[:n].reshape(shape),
            planner=str(z["planner"]) if "planner" in z else "",
        )


def write_manifest(root: Path, config: dict, source: str, seed: int) -> dict:
    """Rebuild the manifest from the files on disk (so shards and resumed runs all count)."""
    frames, camera = [], None
    group = int(config.get("split_group", 1) or 1)
    for path in sorted((root / "frames").glob("*.npz")):
        index = int(path.stem)
        meta = json.loads(path.with_suffix(".json").read_text())
        frames.append(
            {
                "index": index,
                "split": split_of(index, seed, group),
                "samples": len(meta["planned"]),
                "planned": sum(meta["planned"]),
                "seq": meta["seq"],
                "extrinsics": meta["extrinsics"],
            }
        )
        camera = meta["intrinsics"]
    counts = {name: sum(f["samples"] for f in frames if f["split"] == name) for name, _ in SPLITS}
    manifest = {
        "format": FORMAT_VERSION,
        "package_version": __version__,
        "source": source,
        "seed": seed,
        "config": config,
        "camera": camera,
        "frames": frames,
        "samples": counts,
        "total_samples": sum(counts.values()),
    }
    tmp = root / "manifest.json.tmp"
    tmp.write_text(json.dumps(manifest, indent=1) + "\n")
    os.replace(tmp, root / "manifest.json")
    return manifest


def read_manifest(root: Path) -> dict:
    path = Path(root) / "manifest.json"
    if not path.is_file():
        raise UsageError(f"{root} is not a PPG dataset (no manifest.json); make one with s2p2-edge ppg")
    try:
        manifest = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise UsageError(f"{path} is corrupt: {err.msg}") from None
    if manifest.get("format") != FORMAT_VERSION:
        raise UsageError(f"{path} has format {manifest.get('format')}, this version reads {FORMAT_VERSION}")
    return manifest


def check_compatible(root: Path, config: dict, source: str) -> None:
    """Refuse to add to a folder made with another configuration or source."""
    path = root / "manifest.json"
    if not path.is_file():
        return
    old = read_manifest(root)
    if old["config"] != config or old["source"] != source:
        raise UsageError(
            f"{root} holds a dataset made with another configuration or source; "
            "use a new --out folder (or the same arguments to resume)"
        )


def merge(out: Path, parts: list[Path]) -> dict:
    """Copy shard folders into ``out`` (they must share config and source) and rebuild its manifest."""
    manifests = [read_manifest(p) for p in parts]
    first = manifests[0]
    for p, m in zip(parts, manifests):
        if m["config"] != first["config"] or m["source"] != first["source"] or m["seed"] != first["seed"]:
            raise UsageError(f"{p} was made with another configuration or source than {parts[0]}")
    check_compatible(out, first["config"], first["source"])
    for sub in ("frames", "samples"):
        (out / sub).mkdir(parents=True, exist_ok=True)
    for p in parts:
        for sub, pattern in (("samples", "*.npz"), ("frames", "*.json"), ("frames", "*.npz")):
            # frame .npz last: it marks the frame and its samples complete
            for f in sorted((p / sub).glob(pattern)):
                target = out / sub / f.name
                if not target.exists():
                    shutil.copy2(f, target.with_name(f.name + ".tmp"))
                    os.replace(target.with_name(f.name + ".tmp"), target)
    return write_manifest(out, first["config"], first["source"], first["seed"])


#: A PPG path whose nodes leave the straight line from the robot to the path's end by more than this
#: (metres) is a **detour**; the others are **straight**.
DETOUR_THRESHOLD_M = 0.3


def path_deviation(nodes: np.ndarray, start=(0.0, 0.0)) -> float:
    """Largest distance (metres) of the path's nodes from the straight segment start -> last node."""
    pts = np.asarray(nodes, dtype=np.float64).reshape(-1, 2)
    if len(pts) == 0 or not np.all(np.isfinite(pts)):
        return float("nan")
    a = np.asarray(start, dtype=np.float64)[:2]
    d = pts[-1] - a
    t = np.clip((pts - a) @ d / max(float(d @ d), 1e-12), 0.0, 1.0)
    return float(np.linalg.norm(pts - (a + t[:, None] * d), axis=1).max())


def path_mix(root: Path, split: str = "all", threshold_m: float = DETOUR_THRESHOLD_M) -> dict:
    """The dataset's mix of straight and detour paths, and how far a straight line gets.

    Over the planned samples of ``split`` ('train', 'val', 'test' or 'all'): how many PPG paths are
    straight or detours (:func:`path_deviation` above ``threshold_m``), and on how many the straight
    segment from the robot to the path's end crosses an occupied cell of the costmap the label was
    planned on (``straight_blocked``). With ground truth (synthetic or labelled frames), over every
    sample of the split: the SR of the straight line to the goal (25 nodes) and of the PPG teacher,
    scored as ``eval`` scores (``straight_line_sr``, ``teacher_sr``). Where the straight line does about
    as well as the teacher, a planner can do well without looking at the image.

    ``deviations`` lists (frame index, sample k, deviation m) of every planned sample, for sampling weights.
    """
    from ..geometry import OCCUPIED
    from .metrics import Tally, score_path
    from .path import pad_mask, segments_free

    root = Path(root)
    manifest = read_manifest(root)
    deviations: list[tuple[int, int, float]] = []
    samples = blocked = 0
    line, teacher = Tally(), Tally()
    has_truth = True
    for entry in manifest["frames"]:
        if split != "all" and entry["split"] != split:
            continue
        with np.load(frame_path(root, entry["index"])) as z:
            grid = GridSpec(**json.loads(str(z["grid"])))
            clear = pad_mask(z["cells"] != OCCUPIED, outside=True)
            truth = Costmap(grid, z["truth_cells"]) if "truth_cells" in z else None
        has_truth = has_truth and truth is not None
        for k in range(entry["samples"]):
            with np.load(sample_path(root, entry["index"], k)) as z:
                goal, nodes, ok = z["goal"].astype(np.float64), z["nodes"].astype(np.float64), bool(z["ok"])
            samples += 1
            if truth is not None:
                straight = np.linspace(0.0, 1.0, len(nodes) + 1)[1:, None] * goal[None, :2]
                line.add(score_path(straight, goal, truth))
                teacher.add(score_path(nodes, goal, truth) if ok else None)
            if not ok:
                continue
            deviations.append((entry["index"], k, path_deviation(nodes)))
            blocked += not bool(segments_free(clear, grid, np.zeros((1, 2)), nodes[-1:, :2]).all())
    planned = len(deviations)
    detour = sum(d > threshold_m for _, _, d in deviations)
    mix = {
        "split": split,
        "samples": samples,
        "planned": planned,
        "straight": planned - detour,
        "detour": detour,
        "detour_share": detour / planned if planned else float("nan"),
        "threshold_m": threshold_m,
        "straight_blocked": blocked,
        "straight_blocked_share": blocked / planned if planned else float("nan"),
        "deviations": deviations,
    }
    if has_truth and samples:
        mix.update({"straight_line_sr": line.success_rate, "teacher_sr": teacher.success_rate})
    return mix


def format_mix(mix: dict) -> str:
    """One line for a person: the straight/detour mix and, with ground truth, straight line vs teacher."""
    if not mix["planned"]:
        return f"mix ({mix['split']}): no planned samples"
    text = (
        f"mix ({mix['split']}): {mix['planned']} planned paths, {mix['straight']} straight, "
        f"{mix['detour']} detours ({100 * mix['detour_share']:.0f}%, > {mix['threshold_m']:g} m off the straight "
        f"line); the straight line to the goal is blocked on the labelled costmap for "
        f"{100 * mix['straight_blocked_share']:.0f}%"
    )
    if "straight_line_sr" in mix:
        text += (
            f"; SR of a straight line to the goal {100 * mix['straight_line_sr']:.1f}% vs the teacher's "
            f"{100 * mix['teacher_sr']:.1f}% over {mix['samples']} samples"
        )
    return text
