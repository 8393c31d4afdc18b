"""PPG throughput: labels per second per planner at 224x320, and where the time goes.

    .venv/bin/python benchmarks/ppg_throughput.py [--frames 40] [--goals 8]

Frames are rendered once beforehand (the synthetic renderer's own speed is
benchmarks/synthetic_fps.py), then every planner runs the whole PPG on the same frames in
one process: segmentation, Algorithm 1, goal sampling, planning, resampling, labels. The
last line measures `s2p2-edge ppg` itself with all cores on the same source, rendering
included, and extrapolates to the paper's 26,429 labels.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from s2p2_edge.ppg.pipeline import PPGConfig, run_ppg  # noqa: E402
from s2p2_edge.progress import Progress  # noqa: E402
from s2p2_edge.sources import make_source, read_frames  # noqa: E402

PAPER_LABELS = 26429


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=40)
    parser.add_argument("--goals", type=int, default=8)
    parser.add_argument("--planners", default="astar,jps,prm,rrtstar")
    args = parser.parse_args()

    with make_source("synthetic:5") as src, Progress("render", args.frames) as progress:
        frames = []
        for f in read_frames(src, args.frames):
            frames.append((f, f.truth.occupancy(PPGConfig().costmap.grid)))
            progress.update()

    rows = []
    for planner in args.planners.split(","):
        config = PPGConfig(
            planner=planner,
            goals_per_frame=args.goals,
            planner_options={"seed": 0} if planner in ("prm", "rrtstar") else {},
        )
        stages: dict = {}
        labels = ok = 0
        t0 = time.perf_counter()
        with Progress(planner, len(frames)) as progress:
            for i, (frame, truth) in enumerate(frames):
                result = run_ppg(frame, config, truth_occupancy=truth, index=i)
                labels += len(result.samples)
                ok += sum(s.ok for s in result.samples)
                for k, v in result.timings.items():
                    stages[k] = stages.get(k, 0.0) + v
                progress.update()
        elapsed = time.perf_counter() - t0
        rows.append((planner, labels / elapsed, ok / labels, stages))

    print(f"\nPPG at 224x320, {args.goals} goals per frame, one process ({len(frames)} frames):")
    print(f"{'planner':<9}{'labels/s':>10}{'planned':>9}   time share per stage")
    for planner, rate, ok_share, stages in rows:
        total = sum(stages.values())
        share = ", ".join(f"{k} {100 * v / total:.0f}%" for k, v in stages.items() if v / total >= 0.005)
        print(f"{planner:<9}{rate:>10.1f}{100 * ok_share:>8.0f}%   {share}")

    workers = os.cpu_count() or 1
    with tempfile.TemporaryDirectory() as tmp:
        n = 4 * args.frames
        cmd = [
            sys.executable,
            "-m",
            "s2p2_edge",
            "ppg",
            "--camera",
            "synthetic:6",
            "--frames",
            str(n),
            "--goals-per-frame",
            str(args.goals),
            "--workers",
            str(workers),
            "--out",
            str(Path(tmp) / "ds"),
        ]
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, cwd=REPO, stdout=subprocess.DEVNULL)
        elapsed = time.perf_counter() - t0
    rate = n * args.goals / elapsed
    print(
        f"\ns2p2-edge ppg --planner astar --workers {workers}, rendering included: {rate:.0f} labels/s; "
        f"the paper's {PAPER_LABELS} labels would take {PAPER_LABELS / rate / 60:.1f} min on this machine"
    )


if __name__ == "__main__":
    main()
