"""Latency and throughput of a path planner, after MLPerf's single-stream scenario.

:func:`run_benchmark` reads frames from the source first (timed on their own, as ``capture``),
runs an untimed warm-up, then plans N frames one after another through
:class:`~s2p2_edge.safety.GuardedPlanner` (the planner, the safety check on the frame's own costmap
and the fallback: serve's pipeline minus serialising and publishing), timing every stage and the
whole call (``end_to_end``). For a learned planner it then
times the bare ``InferenceSession.run`` on the very tensors the planner's own ``preprocess``
made from the same frames, so the pipeline's overhead shows as the ratio of the two p50s.
Last, a pipelined run overlaps calibration, preprocessing and the safety costmap (one thread) with
inference, decoding and the safety check (another), through a queue of depth 1 or 2, and reports
its frame rate beside the ceiling 1 / bare inference time.

The result is a JSON-ready dict (see :func:`run_benchmark`); :func:`format_table` prints it
and :func:`s2p2_edge.plots.bench_figure` draws it. Timings are reported, never judged.
"""

from __future__ import annotations

import os
import platform
import queue
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import IO

import numpy as np

from . import __version__
from .engine import EngineConfig
from .errors import S2P2Error, UsageError
from .geometry import GeometryError, Pose2D
from .calibration import MountTracker
from .planner import FRAME_PLANNERS, ClassicalPlanner, LearnedPlanner, PathPlanner, frame_mounting, make_path_planner
from .profiling import FrameProfiler
from .progress import Progress
from .safety import GuardedPlanner, build_safety_map
from .sources import SourceOptions, make_source, read_frames
from .weights import DEFAULT_MODEL, EMBEDDED, model_file

#: Distinct frames held in memory; longer runs cycle through them (MLPerf's performance sample set).
DEFAULT_POOL = 64


@dataclass
class BenchConfig:
    """Everything a benchmark run depends on; recorded in full in its result."""

    model: str = DEFAULT_MODEL
    camera: str = "synthetic"
    frames: int = 100
    warmup: int = 10
    providers: tuple[str, ...] = ("tensorrt", "cuda", "cpu")
    threads: int | None = None
    ort_spin: bool = False  # onnxruntime's threads spin between runs (its default; EngineConfig.spin)
    goal: Pose2D = field(default_factory=lambda: Pose2D(4.0, 0.0, 0.0))
    queue_depth: int = 2
    pool: int = DEFAULT_POOL
    fallback: str = "astar"  # as serve's --fallback: a PPG planner, or 'blocked'
    seg_model: str | None = None  # as serve's --seg-model: the camera's segmentation network
    overlap: bool = True  # build the safety costmap while the planner runs, as serve does
    source: SourceOptions = field(default_factory=SourceOptions)

    @classmethod
    def from_options(cls, values) -> "BenchConfig":
        """The configuration of bench's option values (:data:`s2p2_edge.bench_options.BENCH_OPTIONS`, by target
        name); a one-line UsageError naming the option for a value bench refuses."""
        from .bench_options import bench_config

        return bench_config(values)

    @classmethod
    def from_toml(cls, path, overrides=None) -> "BenchConfig":
        """The configuration a bench TOML file gives (its keys: bench's option names with underscores), with
        ``overrides`` (option values by target name) on top."""
        from .bench_options import BENCH_OPTIONS

        return cls.from_options(BENCH_OPTIONS.resolve(path, overrides))

    def to_dict(self) -> dict:
        data = asdict(self)
        data["goal"] = [self.goal.x, self.goal.y, self.goal.theta]
        data["providers"] = list(self.providers)
        return data


def load_planner(config: BenchConfig) -> PathPlanner:
    """The planner ``config.model`` names, with a one-line error for a model that is not there."""
    if FRAME_PLANNERS.get(config.model) is None and not Path(model_file(config.model)).is_file():
        raise UsageError(
            f"model {config.model} does not exist; give an .onnx file, an embedded model "
            f"({', '.join(EMBEDDED)}) or one of {', '.join(FRAME_PLANNERS.names())}"
        )
    engine = EngineConfig(providers=config.providers, threads=config.threads, spin=config.ort_spin, warmup_runs=0)
    return make_path_planner(
        config.model, engine=engine, seg_net=None if config.seg_model is None else Path(config.seg_model)
    )


# -- machine and model ---------------------------------------------------------


def _read_text(path: str) -> str | None:
    try:
        return Path(path).read_text(errors="replace")
    except OSError:
        return None


def cpu_model() -> str:
    """The CPU's name from /proc/cpuinfo (x86 ``model name``, ARM ``Model``/``Hardware``), else platform's."""
    text = _read_text("/proc/cpuinfo") or ""
    for key in ("model name", "Model", "Hardware", "cpu model"):
        for line in text.splitlines():
            name, sep, value = line.partition(":")
            if sep and name.strip() == key and value.strip():
                return value.strip()
    return platform.processor() or platform.machine()


def machine_info() -> dict:
    """Platform, CPU, cores and, when onnxruntime reports a GPU, what the driver calls it."""
    import onnxruntime as ort

    gpu = None
    if ort.get_device() == "GPU":
        names = []
        for info in sorted(Path("/proc/driver/nvidia/gpus").glob("*/information")):
            for line in (_read_text(str(info)) or "").splitlines():
                if line.startswith("Model:"):
                    names.append(line.split(":", 1)[1].strip())
        board = (_read_text("/proc/device-tree/model") or "").strip("\x00\n ")  # Jetson: the module's name
        gpu = {"onnxruntime_device": "GPU", "names": names or ([board] if board else [])}
    affinity = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None
    return {
        "platform": platform.platform(),
        "machine": platform.machine(),
        "python": platform.python_version(),
        "cpu_model": cpu_model(),
        "cpu_count": os.cpu_count(),
        "cpus_usable": affinity,
        "onnxruntime_providers": list(ort.get_available_providers()),
        "gpu": gpu,
    }


def versions() -> dict:
    import cv2
    import onnxruntime as ort

    return {
        "s2p2_edge": __version__,
        "onnxruntime": ort.__version__,
        "numpy": np.__version__,
        "opencv": cv2.__version__,
        "python": platform.python_version(),
    }


def model_info(planner: PathPlanner, model: str) -> dict:
    if isinstance(planner, LearnedPlanner):
        engine = planner.engine
        return {
            "name": engine.path.name,
            "path": str(engine.path),
            "kind": engine.meta.kind,
            "sha256": engine.digest,
            "size_mb": engine.path.stat().st_size / 1e6,
            "provider": engine.provider,
            "session_providers": list(engine.session.get_providers()),
            "input_size": [engine.meta.input_height, engine.meta.input_width],
            "metadata": engine.meta.raw,
        }
    return {
        "name": model,
        "path": None,
        "kind": "classical",
        "sha256": None,
        "size_mb": None,
        "provider": "python",
        "session_providers": [],
        "input_size": None,
        "metadata": {},
    }


# -- the runs ------------------------------------------------------------------


def capture_frames(config: BenchConfig, stream: IO[str] | None) -> tuple[list, FrameProfiler, dict]:
    """Read the frames the run will use, timing each read; returns (frames, profiler, source info)."""
    count = max(1, min(config.pool, config.warmup + config.frames))
    prof = FrameProfiler(capacity=count)
    frames = []
    with make_source(config.camera, config.source) as source, Progress("bench: capture", count, stream=stream) as bar:
        info = source.info()
        reader = read_frames(source, count)
        while True:
            t = time.perf_counter()
            frame = next(reader, None)
            if frame is None:
                break
            prof.record({"capture": time.perf_counter() - t})
            frames.append(frame)
            bar.update()
    if not frames:
        raise S2P2Error(f"camera {config.camera} delivered no frame")
    described = {
        "camera": config.camera,
        "description": info.description,
        "width": info.width,
        "height": info.height,
        "distinct_frames": len(frames),
    }
    return frames, prof, described


def guarded(planner: PathPlanner, config: BenchConfig) -> GuardedPlanner:
    """The planner as serve runs it: safety check and fallback included."""
    fallback = ClassicalPlanner(config.fallback) if config.fallback != "blocked" else None
    return GuardedPlanner(planner, fallback, overlap=config.overlap, mounts=MountTracker())


def single_stream(
    planner: GuardedPlanner, frames: list, config: BenchConfig, jsonl: IO[str] | None, stream: IO[str] | None
) -> tuple[FrameProfiler, int, int, float]:
    """Untimed warm-up, then ``config.frames`` plans one after another; returns (profiler, valid paths, the
    planner's own valid paths (not the fallback's), wall s)."""
    for i in range(config.warmup):
        planner.plan(frames[i % len(frames)], config.goal)
    prof = FrameProfiler(capacity=config.frames, jsonl_stream=jsonl, extra={"run": "single_stream"})
    valid = own = 0
    with Progress("bench: single-stream", config.frames, stream=stream) as bar:
        start = time.perf_counter()
        for i in range(config.frames):
            t = time.perf_counter()
            plan = planner.plan(frames[i % len(frames)], config.goal)
            elapsed = time.perf_counter() - t
            valid += plan.valid
            own += plan.valid and plan.source == "planner" and not plan.shortened
            prof.record({**plan.timings, "end_to_end": elapsed}, valid=plan.valid)
            bar.update()
        wall = time.perf_counter() - start
    return prof, valid, own, wall


def bare_feeds(planner: LearnedPlanner, frames: list, goal: Pose2D) -> list[dict]:
    """The input tensors the planner's own preprocess makes from each frame it can calibrate."""
    feeds = []
    for frame in frames:
        try:
            mount = frame_mounting(frame, planner.extrinsics)
        except GeometryError:
            continue
        _, f = planner.preprocess(frame, goal, mount)
        feeds.append({k: f[k] for k in planner.engine.meta.inputs})
    return feeds


def bare_inference(
    planner: LearnedPlanner, feeds: list[dict], config: BenchConfig, jsonl: IO[str] | None, stream: IO[str] | None
) -> FrameProfiler:
    """``InferenceSession.run`` alone on ``feeds``, after the same untimed warm-up."""
    session, outputs = planner.engine.session, [planner.engine.meta.output]
    for i in range(config.warmup):
        session.run(outputs, feeds[i % len(feeds)])
    prof = FrameProfiler(capacity=config.frames, jsonl_stream=jsonl, extra={"run": "bare_inference"})
    with Progress("bench: bare inference", config.frames, stream=stream) as bar:
        for i in range(config.frames):
            f = feeds[i % len(feeds)]
            t = time.perf_counter()
            session.run(outputs, f)
            prof.record({"inference": time.perf_counter() - t})
            bar.update()
    return prof


_DONE = object()


def _prepare(guard: GuardedPlanner, frame, goal: Pose2D):
    """Producer half of a guarded plan: calibration, (learned) preprocessing and the safety costmap."""
    planner = guard.planner
    try:
        mount = guard.mounting(frame)
    except GeometryError:
        return None
    costmap = build_safety_map(frame, mount, guard.costmap_config, seg_net=guard.planner.seg_net)
    if isinstance(planner, LearnedPlanner):
        small, feeds = planner.preprocess(frame, goal, mount)
        return frame, small, feeds, mount, costmap
    return frame, None, None, mount, costmap


def _finish(guard: GuardedPlanner, item, goal: Pose2D) -> bool:
    """Consumer half: inference, decoding and the safety check (and the fallback), as
    :meth:`GuardedPlanner.plan` does; True for a valid path."""
    if item is None:
        return False
    frame, small, feeds, mount, costmap = item
    planner = guard.planner
    if isinstance(planner, LearnedPlanner):
        path = planner.decode(planner.engine.run(feeds)[0], small, mount, goal)
    else:
        path = planner.plan_mounted(frame, goal, mount)
    return guard.check(frame, goal, mount, costmap, path).valid


def pipelined(planner: GuardedPlanner, frames: list, config: BenchConfig, stream: IO[str] | None) -> dict:
    """Preprocess + safety costmap on one thread, infer + decode + check on this one, through a queue of
    ``config.queue_depth``."""
    items: queue.Queue = queue.Queue(maxsize=config.queue_depth)
    stop = threading.Event()
    failure: list[BaseException] = []

    def produce() -> None:
        try:
            for i in range(config.frames):
                if stop.is_set():
                    return
                items.put(_prepare(planner, frames[i % len(frames)], config.goal))
        except Exception as err:  # noqa: BLE001 - handed to the consumer, which raises it
            failure.append(err)
        finally:
            items.put(_DONE)

    for i in range(config.warmup):
        _finish(planner, _prepare(planner, frames[i % len(frames)], config.goal), config.goal)
    done = 0
    producer = threading.Thread(target=produce, name="bench-preprocess", daemon=True)
    with Progress("bench: pipelined", config.frames, stream=stream) as bar:
        start = time.perf_counter()
        producer.start()
        try:
            while (item := items.get()) is not _DONE:
                _finish(planner, item, config.goal)
                done += 1
                bar.update()
        finally:
            stop.set()
            while producer.is_alive():  # unblock a producer waiting on a full queue
                try:
                    items.get(timeout=0.05)
                except queue.Empty:
                    pass
            producer.join()
        wall = time.perf_counter() - start
    if failure:
        raise failure[0]
    return {"frames": done, "queue_depth": config.queue_depth, "wall_s": wall, "fps": done / wall if wall > 0 else None}


def run_benchmark(config: BenchConfig, stream: IO[str] | None = None, jsonl: IO[str] | None = None) -> dict:
    """Run every phase and return the result.

    Keys: ``status``, ``model`` (name, kind, sha256, size, provider, metadata), ``config``,
    ``machine``, ``versions``, ``source`` (with its ``capture`` summary), ``stages`` (a summary per
    stage of :meth:`PathPlanner.plan`, plus ``end_to_end``), ``single_stream_fps``,
    ``bare_inference`` (a summary, or None for classical planners), ``overhead_ratio``,
    ``pipelined``, ``paths`` and ``per_frame`` (milliseconds, for plots). ``stream`` takes the
    progress lines (stderr by default); ``jsonl`` every timed frame as a JSON line.
    """
    planner = load_planner(config)
    guard = guarded(planner, config)
    try:  # closed after every run: the pipelined one uses its mounting tracker too
        return _measure(planner, guard, config, stream, jsonl)
    finally:
        guard.close()


def _measure(
    planner: PathPlanner, guard: GuardedPlanner, config: BenchConfig, stream: IO[str] | None, jsonl: IO[str] | None
) -> dict:
    frames, capture, source = capture_frames(config, stream)
    source["capture"] = capture.summary()["capture"]
    prof, valid, own, wall = single_stream(guard, frames, config, jsonl, stream)
    stages = prof.summary()
    # the safety work every frame needs whatever the planner: its costmap and the check (NaN-free frames only)
    safety = np.nan_to_num(prof.values("safety_costmap")) + np.nan_to_num(prof.values("safety_check"))
    safety_ms = float(np.median(safety)) * 1e3 if safety.size else None
    bare, bare_ms, ratio, ideal = None, [], None, None
    if isinstance(planner, LearnedPlanner):
        feeds = bare_feeds(planner, frames, config.goal)
        if feeds:
            bare_prof = bare_inference(planner, feeds, config, jsonl, stream)
            bare = bare_prof.summary()["inference"]
            bare_ms = (bare_prof.values("inference") * 1e3).round(4).tolist()
            ratio = stages["end_to_end"]["p50_ms"] / bare["p50_ms"]
            ideal = 1e3 / bare["p50_ms"]
    floor_ms = max((v for v in (bare["p50_ms"] if bare else None, safety_ms) if v), default=None)
    floor_ratio = stages["end_to_end"]["p50_ms"] / floor_ms if floor_ms else None
    piped = pipelined(guard, frames, config, stream)
    piped["ideal_fps"] = ideal  # 1 / bare inference p50: what perfect overlap would reach
    piped["efficiency"] = piped["fps"] / ideal if ideal and piped["fps"] else None
    piped["speedup_vs_single_stream"] = piped["fps"] * wall / config.frames if piped["fps"] else None
    return {
        "status": "ok",
        "model": model_info(planner, config.model),
        "config": config.to_dict(),
        "machine": machine_info(),
        "versions": versions(),
        "source": source,
        "stages": stages,
        "single_stream_fps": config.frames / wall if wall > 0 else None,
        "bare_inference": bare,
        "overhead_ratio": ratio,
        "tail_ratio": stages["end_to_end"]["p99_ms"] / stages["end_to_end"]["p50_ms"],
        "safety_p50_ms": safety_ms,
        "floor_ms": floor_ms,
        "floor_ratio": floor_ratio,
        "pipelined": piped,
        "paths": {"valid": valid, "planner": own, "frames": config.frames},
        "per_frame": {
            "end_to_end_ms": (prof.values("end_to_end") * 1e3).round(4).tolist(),
            "bare_inference_ms": bare_ms,
            # 0 where a frame did not pass the stage (the fallback on a frame whose path passed)
            "stages_ms": {
                name: (np.nan_to_num(prof.values(name)) * 1e3).round(4).tolist()
                for name in stages
                if name != "end_to_end"
            },
        },
    }


# -- presenting ---------------------------------------------------------------


def _ms(value) -> str:
    return "-" if value is None else f"{value:.2f}"


def format_table(result: dict) -> str:
    """An ultralytics-style table (one row per run) and the per-stage breakdown, as text."""
    model, stages, bare, piped = result["model"], result["stages"], result["bare_inference"], result["pipelined"]
    provider = model["provider"].replace("ExecutionProvider", "").lower() if model["provider"] else "-"
    size = "-" if model["size_mb"] is None else f"{model['size_mb']:.2f}"
    e2e = stages["end_to_end"]
    rows = [
        (
            "end-to-end",
            e2e["p50_ms"],
            e2e["p90_ms"],
            e2e["p99_ms"],
            result["single_stream_fps"],
            result["overhead_ratio"],
        )
    ]
    if bare is not None:
        rows.append(("bare inference", bare["p50_ms"], bare["p90_ms"], bare["p99_ms"], bare["fps"], 1.0))
    rows.append((f"pipelined (q={piped['queue_depth']})", None, None, None, piped["fps"], piped["efficiency"]))
    head = ["Status", "Model", "Provider", "Size (MB)", "Run", "p50 (ms)", "p90 (ms)", "p99 (ms)", "FPS", "Ratio"]
    body = [
        [
            result["status"],
            model["name"],
            provider,
            size,
            run,
            _ms(p50),
            _ms(p90),
            _ms(p99),
            "-" if fps is None else f"{fps:.1f}",
            "-" if r is None else f"{r:.2f}",
        ]
        for run, p50, p90, p99, fps, r in rows
    ]
    lines = _columns(head, body)
    cfg, src = result["config"], result["source"]
    floor = (
        f"end-to-end p50 / max(bare inference p50, safety costmap + check p50 {_ms(result['safety_p50_ms'])} ms) "
        f"= {result['floor_ratio']:.2f}; "
        if result.get("floor_ratio")
        else ""
    )
    lines.append(
        f"Ratio: end-to-end p50 / bare inference p50; pipelined FPS / (1 / bare inference p50); {floor}"
        f"end-to-end p99 / p50 = {result['tail_ratio']:.2f}. "
        f"{cfg['frames']} frames after {cfg['warmup']} warm-up, camera {src['camera']} "
        f"{src['width']}x{src['height']}, valid paths {result['paths']['valid']}/{result['paths']['frames']} "
        f"({result['paths'].get('planner', 0)} the planner's own, the rest the fallback's)"
    )
    lines.append("")
    head = ["Stage", "p50 (ms)", "p90 (ms)", "p95 (ms)", "p99 (ms)", "max (ms)", "mean (ms)", "FPS"]
    named = [("capture", src["capture"])] + list(stages.items())
    body = [
        [name]
        + [_ms(s[k]) for k in ("p50_ms", "p90_ms", "p95_ms", "p99_ms", "max_ms", "mean_ms")]
        + ["-" if s["fps"] is None else f"{s['fps']:.1f}"]
        for name, s in named
    ]
    lines += _columns(head, body)
    return "\n".join(lines)


def _columns(head: list[str], body: list[list[str]]) -> list[str]:
    """Rows padded to aligned columns: words left, numbers right."""
    widths = [max(len(str(row[i])) for row in [head] + body) for i in range(len(head))]
    numeric = [any(t in h for t in ("(ms)", "(MB)", "FPS", "Ratio")) for h in head]
    return [
        "  ".join(str(c).rjust(w) if num else str(c).ljust(w) for c, w, num in zip(row, widths, numeric)).rstrip()
        for row in [head] + body
    ]
