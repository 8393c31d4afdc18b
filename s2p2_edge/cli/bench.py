"""``s2p2-edge bench``: per-stage and end-to-end latency, bare inference and pipelined throughput."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from ..bench import DEFAULT_MODEL, BenchConfig, format_table, run_benchmark
from ..engine import parse_providers
from ..goals import check_local_goal, parse_goal_text
from ..errors import UsageError
from ..planner import FRAME_PLANNERS
from ..safety import SAFETY_COSTMAP
from .common import add_seg_model_argument, add_source_arguments, positive_int, seg_model_path, source_options


def add_parser(sub):
    p = sub.add_parser(
        "bench", help="benchmark a planner's latency and throughput on a frame source",
        description="MLPerf-style single-stream benchmark: frames are read first (timed as capture), then an "
                    "untimed warm-up, then N plans one after another as serve makes them (planner, safety check on the "
                    "frame's own costmap, fallback) with every stage timed; then the bare "
                    "InferenceSession.run on the same tensors, and a pipelined run (preprocess and inference on "
                    "two threads). Prints a table; --json keeps everything, --plot draws it.")
    p.add_argument("--model", default=DEFAULT_MODEL,
                   help="an exported .onnx model, an embedded model (i3rs, e3rs) or a planner on the frame's "
                        f"costmap ({', '.join(FRAME_PLANNERS.names())}) (default: %(default)s, the embedded I3RS)")
    add_source_arguments(p, frames_default=100)
    p.add_argument("--warmup", type=int, default=10, help="untimed plans before each timed run (default: %(default)s)")
    p.add_argument("--provider", default="tensorrt,cuda,cpu",
                   help="execution providers in order of preference, comma-separated (default: %(default)s)")
    p.add_argument("--threads", type=positive_int, help="intra-op threads for the CPU provider")
    p.add_argument("--ort-spin", action="store_true",
                   help="let onnxruntime's CPU threads spin-wait between runs (its own default; off, they sleep and "
                        "leave the cores to the rest of the pipeline)")
    p.add_argument("--goal", default="4,0,0", help="goal x,y[,theta] in the projected body frame, metres and radians, "
                                                   "inside the planning window as serve's (default: %(default)s)")
    p.add_argument("--fallback", default="astar", help="as serve's: the PPG planner run when a path fails the "
                                                       "safety check, or 'blocked' (default: %(default)s)")
    add_seg_model_argument(p)
    p.add_argument("--no-overlap", action="store_true", help="build the safety costmap after the planner instead "
                                                             "of beside it on a worker thread")
    p.add_argument("--queue-depth", type=int, choices=(1, 2), default=2,
                   help="queue between the pipelined run's two threads (default: %(default)s)")
    p.add_argument("--pool", type=positive_int, default=64,
                   help="distinct frames held in memory; longer runs cycle through them (default: %(default)s)")
    p.add_argument("--json", dest="json_out", metavar="OUT.json", help="write the full result as JSON")
    p.add_argument("--plot", metavar="OUT.png",
                   help="draw the per-frame stage breakdown, the latency histogram (p50, p99) and the timeline "
                        "(needs matplotlib: the plot extra)")
    p.add_argument("--profile-out", metavar="OUT.jsonl", help="write every timed frame's stages as a JSON line")
    return p


def _check_output(path: str | None, suffix: str) -> Path | None:
    """Fail before benchmarking, not after, on an output that cannot be written."""
    if path is None:
        return None
    out = Path(path)
    if out.suffix.lower() != suffix:
        raise UsageError(f"{out}: expected a {suffix} file")
    if not out.parent.is_dir():
        raise UsageError(f"folder {out.parent} does not exist (for {out})")
    return out


def config_from_args(args) -> BenchConfig:
    if args.warmup < 0:
        raise UsageError(f"--warmup must be 0 or more, got {args.warmup}")
    options = source_options(args)
    try:
        providers = parse_providers(args.provider)
        goal = parse_goal_text(args.goal)
        check_local_goal(goal, SAFETY_COSTMAP.grid)  # as serve's --goal: the grid the path is checked on
    except ValueError as err:
        raise UsageError(str(err)) from None
    return BenchConfig(model=args.model, camera=args.camera, frames=args.frames, warmup=args.warmup,
                       providers=providers, threads=args.threads, ort_spin=args.ort_spin, goal=goal,
                       queue_depth=args.queue_depth, pool=args.pool, source=options, fallback=args.fallback,
                       overlap=not args.no_overlap,
                       seg_model=None if seg_model_path(args) is None else str(seg_model_path(args)))


def run(args) -> int:
    config = config_from_args(args)
    json_out = _check_output(args.json_out, ".json")
    plot_out = _check_output(args.plot, ".png")
    if plot_out is not None:
        from ..plots import pyplot

        pyplot()  # matplotlib missing: say so now, not after the run
    profile_out = _check_output(args.profile_out, ".jsonl")
    if profile_out is not None:
        with open(profile_out, "w", encoding="utf-8") as jsonl:
            result = run_benchmark(config, stream=sys.stderr, jsonl=jsonl)
    else:
        result = run_benchmark(config, stream=sys.stderr)
    print(format_table(result))
    if json_out is not None:
        json_out.write_text(json.dumps(result, indent=2, default=str) + "\n")
        print(f"wrote {json_out}")
    if plot_out is not None:
        from ..plots import bench_figure

        print(f"wrote {bench_figure(result, plot_out)}")
    return 0
