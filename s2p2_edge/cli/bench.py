"""``s2p2-edge bench``: per-stage and end-to-end latency, bare inference and pipelined throughput."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from ..bench import BenchConfig, format_table, run_benchmark
from ..bench_options import BENCH_OPTIONS
from ..errors import UsageError
from .options import add_options, resolve


def add_parser(sub):
    p = sub.add_parser(
        "bench",
        help="benchmark a planner's latency and throughput on a frame source",
        description="MLPerf-style single-stream benchmark: frames are read first (timed as capture), then an "
        "untimed warm-up, then N plans one after another as serve makes them (planner, safety check on the "
        "frame's own costmap, fallback) with every stage timed; then the bare "
        "InferenceSession.run on the same tensors, and a pipelined run (preprocess and inference on "
        "two threads). Prints a table; --json keeps everything, --plot draws it.",
    )
    add_options(p, BENCH_OPTIONS, config=True)
    p.add_argument("--json", dest="json_out", metavar="OUT.json", help="write the full result as JSON")
    p.add_argument(
        "--plot",
        metavar="OUT.png",
        help="draw the per-frame stage breakdown, the latency histogram (p50, p99) and the timeline "
        "(needs matplotlib: the plot extra)",
    )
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
    return BenchConfig.from_options(resolve(args, BENCH_OPTIONS))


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
