"""SR and TC of any planner behind the one planning call (learned ONNX models or PPG's own planners)
on a PPG dataset, next to the PPG planner that labelled it — without torch."""

from __future__ import annotations

import time
from pathlib import Path
from typing import TYPE_CHECKING, cast

import numpy as np

from .errors import UsageError
from .frame import Frame
from .geometry import Pose2D
from .planner import ClassicalPlanner, LearnedPlanner, PathPlanner, frame_mounting
from .ppg import dataset as ds
from .ppg.metrics import Tally, costmap_distance, score_path
from .ppg.path import resample_path
from .ppg.planners import make_planner, seed_options
from .ppg.rcm import RCMConfig, rcm_costmap
from .preprocess import image_tensors
from .progress import Progress
from .safety import GuardedPlanner, build_safety_map

if TYPE_CHECKING:
    from .decode import DecodedPath
    from .ppg.costmap import Costmap

TITLES = {"astar": "A*", "jps": "JPS", "rrtstar": "RRT*", "prm": "PRM"}
#: The paper's column order of planners in Table II.
PAPER_ORDER = ("astar", "jps", "rrtstar", "prm")


def _runtime_frame(stored, index: int) -> Frame:
    """The frame as PPG saw it, with the segmentation PPG used: a classical planner then plans on
    exactly the teacher's costmap."""
    return Frame(
        image=stored.image,
        depth=stored.depth,
        intrinsics=stored.intrinsics,
        timestamp_ns=1,
        seq=index,
        label=stored.label,
        extrinsics=stored.extrinsics,
    )


def compare_on_dataset(
    root: str | Path,
    split: str,
    planners: list[str],
    deltas: list[float],
    learned: dict[tuple[str, str], PathPlanner] | None = None,
    max_samples: int | None = None,
    tolerance_m: float = 0.5,
    job: str = "eval-ppg",
) -> dict:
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
    instances = {name: make_planner(name, max_start_snap_m=snap, **seed_options(name, seed)) for name in planners}
    columns = (
        [("PPG", name, None) for name in planners]
        + [(g, n, None) for g, n in learned]
        + [(f"RCM ({d:g})", name, d) for d in deltas for name in planners]
    )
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
                raise UsageError(
                    f"{root} has no ground-truth costmaps (make it from a synthetic source, or from "
                    "labelled frames with --segmentation depth or --noise)"
                )
            maps: dict[float | None, Costmap] = {None: frame.costmap}  # None: the stored costmap
            for d in deltas:
                maps[d] = rcm_costmap(
                    frame.costmap.grid, frame.free_raw, frame.occupied_raw, frame.obstacle_counts, RCMConfig(delta=d)
                )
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
                        assert runtime is not None  # made for every frame when there are learned planners
                        plan = learned[(group, name)].plan(runtime, Pose2D(*sample.goal))
                        score = (
                            score_path(plan.path.nodes, sample.goal, frame.truth, tolerance_m) if plan.path.ok else None
                        )
                    else:
                        result = instances[name].plan(maps[delta], (0.0, 0.0), sample.goal)
                        score = (
                            score_path(resample_path(result.path), sample.goal, frame.truth, tolerance_m)
                            if result.ok
                            else None
                        )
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
    lines = [
        "SR by costmap distance D (Birk; larger = worse perception):",
        "D range (m)      n  " + " ".join(f"{c[0][:4]}-{TITLES.get(c[1], c[1]):<5}" for c in columns),
    ]
    data = []
    for b in range(len(edges) - 1):
        idx = np.flatnonzero(which == b)
        if not len(idx):
            continue
        rates = [float(np.mean([per_sample[i][1][c] for i in idx])) for c in columns]
        data.append({"d_min": float(edges[b]), "d_max": float(edges[b + 1]), "n": int(len(idx)), "sr": rates})
        lines.append(
            f"{edges[b]:6.2f}-{edges[b + 1]:<6.2f} {len(idx):5d}  " + " ".join(f"{100 * r:9.1f}%" for r in rates)
        )
    return {"text": "\n".join(lines), "data": data}


#: At most this many distinct frames (evenly spaced) make the mean images.
MEAN_FRAMES = 128


def split_frames(manifest: dict, split: str) -> list[dict]:
    return [f for f in manifest["frames"] if split == "all" or f["split"] == split]


def mean_inputs(planner, root: str | Path, split: str, max_frames: int = MEAN_FRAMES) -> dict[str, np.ndarray]:
    """Per-pixel mean of a learned planner's image inputs (its preprocessing, its input size) over up to
    ``max_frames`` evenly spaced frames of ``split``: {"rgb": (1, 3, H, W)} for E3RS, plus "depth" or "geometry"
    for I3RS (the geometry through the mount the planner plans with)."""
    root = Path(root)
    meta = planner.engine.meta
    names = [n for n in meta.spec.image_inputs if n in meta.inputs]
    entries = split_frames(ds.read_manifest(root), split)
    if not entries:
        raise UsageError(f"the {split} split of {root} holds no frames to average for the image-blind ablation")
    picked = entries[:: max(1, len(entries) // max_frames)][:max_frames]
    sums: dict[str, np.ndarray] = {}
    for entry in picked:
        small = _runtime_frame(ds.read_frame(root, entry["index"]), entry["index"]).resized(
            meta.input_width, meta.input_height
        )
        for name, tensor in image_tensors(names, small, frame_mounting(small, planner.extrinsics)).items():
            sums[name] = sums.get(name, 0.0) + tensor[None].astype(np.float64)
    return {n: (s / len(picked)).astype(np.float32) for n, s in sums.items()}


def oracle_on_samples(
    root: str | Path, items: list[tuple[int, int]], planner: str | None = None, tolerance_m: float = 0.5
) -> dict:
    """The oracle: the PPG planner that made the labels (the manifest's, unless ``planner``) planning on the
    ground-truth costmap, scored on it, over the samples ``items`` ((frame index, k) pairs).

    Returns ``oracle_sr``, ``oracle_tc``, ``oracle_samples``, or ``{"oracle_unavailable": reason}``
    when a frame has no ground truth.
    """
    root = Path(root)
    manifest = ds.read_manifest(root)
    name = planner or manifest["config"]["planner"]
    instance = make_planner(
        name,
        max_start_snap_m=manifest["config"].get("start_snap_m", 3.0),
        **seed_options(name, manifest["seed"]),
    )
    tally, truth, current = Tally(), None, None
    for index, k in items:
        if index != current:
            current, truth = index, ds.read_frame(root, index).truth
            if truth is None:
                return {
                    "oracle_unavailable": "no ground-truth costmaps (make the dataset from a synthetic source, "
                    "or from labelled frames with --segmentation depth or --noise)"
                }
        assert truth is not None  # read (and checked) at the first item of every frame
        goal = ds.read_sample(root, index, k).goal
        result = instance.plan(truth, (0.0, 0.0), goal)
        tally.add(score_path(resample_path(result.path), goal, truth, tolerance_m) if result.ok else None)
    return {"oracle_sr": tally.success_rate, "oracle_tc": tally.mean_turning_cost, "oracle_samples": tally.total}


#: The samples :func:`evaluate_planner` splits its SR by: whether the straight line to the goal collides.
LINE_GROUPS = ("blocked", "clear")


def straight_line_blocked(goal, truth, tolerance_m: float = 0.5) -> bool:
    """Whether the straight line from the start to ``goal`` collides on the costmap ``truth`` (a planner must
    bend there: the samples that show whether a learned planner sees obstacles or draws a line to the goal)."""
    line = np.linspace((0.0, 0.0), np.asarray(goal, dtype=np.float64)[:2], 26)[1:]
    return score_path(line, goal, truth, tolerance_m).collision


def evaluate_planner(
    planner: PathPlanner,
    root: str | Path,
    split: str = "test",
    max_samples: int | None = None,
    tolerance_m: float = 0.5,
    ablation: bool = True,
    oracle: bool = True,
    guarded: bool = True,
) -> dict:
    """SR/TC of ``planner`` and of the PPG teacher (its stored labels) on the samples of ``split``.

    For a learned planner, on the same samples: with ``oracle``, the labelling PPG planner on the ground
    truth (:func:`oracle_on_samples`); with ``ablation``, the image-blind ablation (the model with its
    image inputs, its kind's ``image_inputs``, replaced by :func:`mean_inputs`): ``blind_sr``, ``blind_tc``,
    ``blind_samples`` and ``blind_node_diff_m`` (I3RS: mean distance between the model's and the
    ablation's raw nodes, metres) or ``blind_mask_iou`` (E3RS: IoU of the two masks, pooled), and
    ``ablation_s`` (seconds it took, the mean images included). With ``guarded``, the model as serve
    runs it: its path checked against the frame's safety map (the dataset's segmentation, as PPG saw
    the frame) and replaced by the A* fallback when it fails: ``guarded_sr``, ``guarded_tc`` and
    ``learned_published`` (the share of samples whose learned path passed the check and would be
    published). ``by_line`` splits the model's, the teacher's and the ablation's SR by
    :func:`straight_line_blocked`: ``{"blocked": {"samples", "sr", "teacher_sr"[, "blind_sr"]}, "clear": ...}``.
    ``ground_truth`` says whether SR was scored on ground truth (else on the stored
    reference costmap, and SR says little).
    """
    root = Path(root)
    manifest = ds.read_manifest(root)
    learned, teacher, blind, latency = Tally(), Tally(), Tally(), []
    by_line = {group: {"model": Tally(), "teacher": Tally(), "blind": Tally()} for group in LINE_GROUPS}
    shielded, published = Tally(), 0
    frames = split_frames(manifest, split)
    total = sum(f["samples"] for f in frames)
    total = min(total, max_samples) if max_samples else total
    is_learned = isinstance(planner, LearnedPlanner)
    ablation = ablation and is_learned
    guard = GuardedPlanner(planner, ClassicalPlanner("astar"), overlap=False) if guarded and is_learned else None
    blind_cost, apart, apart_of = 0.0, 0.0, 0.0  # the kind's measure of how far the blind outputs are
    mean = None
    if ablation and total:
        t = time.perf_counter()
        mean = mean_inputs(planner, root, split)
        blind_cost += time.perf_counter() - t
    items, has_truth = [], True
    with Progress("eval", total, unit="samples") as progress:
        for entry in frames:
            if learned.total >= total:
                break
            stored = ds.read_frame(root, entry["index"])
            has_truth = has_truth and stored.truth is not None
            truth = stored.truth if stored.truth is not None else stored.reference
            frame = _runtime_frame(stored, entry["index"])
            safety = None
            for k in range(entry["samples"]):
                if learned.total >= total:
                    break
                sample = ds.read_sample(root, entry["index"], k)
                items.append((entry["index"], k))
                goal = Pose2D(*sample.goal)
                t = time.perf_counter()
                plan = planner.plan(frame, goal)
                latency.append(time.perf_counter() - t)
                group = by_line["blocked" if straight_line_blocked(sample.goal, truth, tolerance_m) else "clear"]
                for tally in (learned, group["model"]):
                    tally.add(score_path(plan.path.nodes, sample.goal, truth, tolerance_m) if plan.path.ok else None)
                for tally in (teacher, group["teacher"]):
                    tally.add(score_path(sample.nodes, sample.goal, truth, tolerance_m) if sample.ok else None)
                if guard is not None:
                    if plan.extrinsics is None:
                        shielded.add(None)
                    else:
                        if safety is None:
                            safety = build_safety_map(frame, plan.extrinsics)
                        checked = guard.check(frame, goal, plan.extrinsics, safety, plan.path)
                        published += int(checked.source == "planner" and not checked.shortened)
                        shielded.add(
                            score_path(cast("DecodedPath", checked.path).nodes, sample.goal, truth, tolerance_m)
                            if checked.valid
                            else None
                        )
                if mean is not None:
                    t = time.perf_counter()
                    if plan.extrinsics is None:  # no mounting: neither the model nor the ablation plans
                        blind.add(None)
                        group["blind"].add(None)
                    else:
                        assert isinstance(planner, LearnedPlanner)  # the ablation runs for learned planners only
                        small, feeds = planner.preprocess(frame, goal, plan.extrinsics)
                        out = planner.engine.run(feeds)[0]
                        out_blind = planner.engine.run({**feeds, **mean})[0]
                        # a planning ModelKind is assumed to set ablation (not enforced: without, this fails as before)
                        num, den = planner.engine.meta.spec.ablation[1](out, out_blind)  # type: ignore[index]
                        apart, apart_of = apart + num, apart_of + den
                        path = planner.decode(out_blind, small, plan.extrinsics, goal)
                        for tally in (blind, group["blind"]):
                            tally.add(score_path(path.nodes, sample.goal, truth, tolerance_m) if path.ok else None)
                    blind_cost += time.perf_counter() - t
                progress.update()
    result = {
        "samples": learned.total,
        "sr": learned.success_rate,
        "tc": learned.mean_turning_cost,
        "teacher_sr": teacher.success_rate,
        "teacher_tc": teacher.mean_turning_cost,
        "latency_ms_median": 1000 * float(np.median(latency)) if latency else float("nan"),
        "ground_truth": has_truth,
        "by_line": {
            name: {
                "samples": g["model"].total,
                "sr": g["model"].success_rate,
                "teacher_sr": g["teacher"].success_rate,
                **({"blind_sr": g["blind"].success_rate} if mean is not None else {}),
            }
            for name, g in by_line.items()
        },
    }
    if is_learned and oracle and items:
        t = time.perf_counter()
        result.update(oracle_on_samples(root, items, tolerance_m=tolerance_m))
        result["oracle_s"] = time.perf_counter() - t
    if guard is not None:
        guard.close()
        result.update(
            {
                "guarded_sr": shielded.success_rate,
                "guarded_tc": shielded.mean_turning_cost,
                "learned_published": published / shielded.total if shielded.total else float("nan"),
            }
        )
    if mean is not None:
        result.update(
            {
                "blind_sr": blind.success_rate,
                "blind_tc": blind.mean_turning_cost,
                "blind_samples": blind.total,
                "blind_inputs": list(mean),
                "ablation_s": blind_cost,
                "model_s": float(np.sum(latency)),
            }
        )
        assert isinstance(planner, LearnedPlanner)  # the ablation runs for learned planners only
        # a ModelKind that plans is assumed to set ablation (not enforced: one without fails here, as before)
        key, _, empty = planner.engine.meta.spec.ablation  # type: ignore[misc]
        result[key] = apart / apart_of if apart_of else empty
    return result


def result_rows(result: dict) -> list[dict]:
    """The rows of :func:`table` for JSON: oracle, teacher, model, ablation (those present), each with
    SR (None without ground truth), TC and samples."""
    truth = result.get("ground_truth", True)
    rows = []
    if "oracle_sr" in result:
        rows.append(
            {"row": "oracle", "sr": result["oracle_sr"], "tc": result["oracle_tc"], "samples": result["oracle_samples"]}
        )
    elif "oracle_unavailable" in result:
        rows.append({"row": "oracle", "sr": None, "tc": None, "samples": 0, "note": result["oracle_unavailable"]})
    rows.append(
        {
            "row": "teacher",
            "sr": result["teacher_sr"] if truth else None,
            "tc": result["teacher_tc"],
            "samples": result["samples"],
        }
    )
    rows.append(
        {"row": "model", "sr": result["sr"] if truth else None, "tc": result["tc"], "samples": result["samples"]}
    )
    if "blind_sr" in result:
        row = {
            "row": "ablation",
            "sr": result["blind_sr"] if truth else None,
            "tc": result["blind_tc"],
            "samples": result["blind_samples"],
        }
        for key in ("blind_node_diff_m", "blind_mask_iou"):
            if key in result:
                row[key[len("blind_") :]] = result[key]
        rows.append(row)
    if "guarded_sr" in result:
        rows.append(
            {
                "row": "guarded",
                "sr": result["guarded_sr"] if truth else None,
                "tc": result["guarded_tc"],
                "samples": result["samples"],
                "learned_published": result["learned_published"],
            }
        )
    return rows


def line_split(by_line: dict) -> str:
    """One line: SR of the model, the teacher and the ablation where the straight line to the goal is blocked
    and where it is clear."""
    parts = []
    for name in LINE_GROUPS:
        g = by_line[name]
        if not g["samples"]:
            continue
        text = f"{name} {g['samples']}: model {100 * g['sr']:.1f}%, teacher {100 * g['teacher_sr']:.1f}%"
        if "blind_sr" in g:
            text += f", ablation {100 * g['blind_sr']:.1f}%"
        parts.append(text)
    return "straight line to the goal " + "; ".join(parts)


def _rate(value: float, truth: bool) -> str:
    return f"{100 * value:8.1f}%" if truth else f"{'n/a':>9}"


def table(name: str, planner: str, result: dict) -> str:
    """The Table II columns for one planner: 'Traditional (PPG)' next to the evaluated one; for a learned
    model (a result with an oracle or an ablation), four rows on the same samples: oracle, teacher, model
    and the image-blind ablation."""
    title = TITLES.get(planner, planner)
    if not any(k in result for k in ("oracle_sr", "oracle_unavailable", "blind_sr")):
        lines = [
            f"{'':8}{'PPG ' + title:>14}{name + ' ' + title:>14}   ({result['samples']} samples)",
            f"{'SR':8}{100 * result['teacher_sr']:13.1f}%{100 * result['sr']:13.1f}%",
            f"{'TC':8}{result['teacher_tc']:14.3f}{result['tc']:14.3f}",
        ]
    else:
        truth = result.get("ground_truth", True)
        lines = [f"{'':9}{'':26}{'SR':>9}{'TC':>9}{'samples':>9}  vs model"]
        if "oracle_sr" in result:
            lines.append(
                f"{'oracle':9}{'PPG ' + title + ' on ground truth':26}{_rate(result['oracle_sr'], True)}"
                f"{result['oracle_tc']:9.3f}{result['oracle_samples']:9d}"
            )
        elif "oracle_unavailable" in result:
            lines.append(
                f"{'oracle':9}{'PPG ' + title + ' on ground truth':26}{'n/a':>9}{'n/a':>9}{'':9}  "
                "cannot be computed without ground truth"
            )
        lines += [
            f"{'teacher':9}{'PPG ' + title + ' (its labels)':26}{_rate(result['teacher_sr'], truth)}"
            f"{result['teacher_tc']:9.3f}{result['samples']:9d}",
            f"{'model':9}{name + ' ' + title:26}{_rate(result['sr'], truth)}{result['tc']:9.3f}{result['samples']:9d}",
        ]
        if "blind_sr" in result:
            diff = (
                f"nodes move {result['blind_node_diff_m']:.3f} m"
                if "blind_node_diff_m" in result
                else f"mask IoU {result['blind_mask_iou']:.3f}"
            )
            means = "+".join("RGB" if n == "rgb" else n for n in result.get("blind_inputs", ["image"]))
            lines.append(
                f"{'ablation':9}{name + ' ' + title + ', mean ' + means:26}{_rate(result['blind_sr'], truth)}"
                f"{result['blind_tc']:9.3f}{result['blind_samples']:9d}  {diff}"
            )
        if "guarded_sr" in result:
            published = result["learned_published"]
            lines.append(
                f"{'guarded':9}{name + ' as serve runs it':26}{_rate(result['guarded_sr'], truth)}"
                f"{result['guarded_tc']:9.3f}{result['samples']:9d}  learned path published on "
                + (f"{100 * published:.0f}%" if published == published else "n/a")
                + " (the rest: A* fallback or stop)"
            )
        if truth and "by_line" in result:
            lines.append(line_split(result["by_line"]))
        if not truth:
            lines.append(
                "SR cannot be computed: the dataset has no ground-truth costmaps (make it from a synthetic "
                "source, or from labelled frames with --segmentation depth or --noise)"
            )
    if "decoder_only_sr" in result:
        lines.append(
            f"E3RS path-mask IoU against the PPG labels {result['mask_iou']:.3f}; the depth decoder alone "
            f"(whole image as mask) reaches SR {100 * result['decoder_only_sr']:.1f}%, "
            f"TC {result['decoder_only_tc']:.3f}"
        )
    if "latency_ms_median" in result:
        lines.append(f"median planning time {result['latency_ms_median']:.1f} ms per sample")
    if "ablation_s" in result:
        lines.append(
            f"the image-blind ablation took {result['ablation_s']:.1f} s (the model "
            f"{result['model_s']:.1f} s; --no-ablation skips it)"
        )
    return "\n".join(lines)


def evaluate_model(
    model: str, dataset: str | Path, split: str = "test", max_samples: int | None = None, ablation: bool = True
) -> tuple[str, str, dict]:
    """``s2p2-edge eval`` of an exported ONNX model (a file, or an embedded model by name) or a planner on the
    frame's costmap, through the runtime's one planning call (no torch): its Table II name, the teacher's
    planner and :func:`evaluate_planner`'s result on ``split``."""
    from .planner import make_path_planner

    manifest = ds.read_manifest(Path(dataset))
    if model.endswith(".onnx") and not Path(model).is_file():
        raise UsageError(f"{model} does not exist")
    planner = make_path_planner(model)
    result = evaluate_planner(planner, dataset, split, max_samples, ablation=ablation)
    if result["samples"] == 0:
        raise UsageError(f"the {split} split of {dataset} holds no samples")
    name = planner.engine.meta.kind.upper() if isinstance(planner, LearnedPlanner) else model
    return name, manifest["config"]["planner"], result


def result_json(model: str, dataset: str | Path, split: str, teacher: str, result: dict) -> dict:
    """What ``eval --json`` writes: the run's names, the result, and with the oracle its Table II rows."""
    rows = {"rows": result_rows(result)} if any(k in result for k in ("oracle_sr", "oracle_unavailable")) else {}
    return {"model": model, "dataset": str(dataset), "split": split, "planner": teacher, **result, **rows}
