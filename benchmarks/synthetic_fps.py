"""How many synthetic frames per second one process renders, at 224x320 and other sizes.

Each frame is the full product of the ``synthetic`` source: BGR image with
lighting and sensor noise, depth with RealSense-like noise, label and ground
truth object; scene changes (world generation and the drive through it) are
included, amortised over ``frames_per_scene``.

    python benchmarks/synthetic_fps.py [--frames 300] [--sizes 224x320,360x640,480x640] [--seed 0]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from s2p2_edge.sources.synthetic import SyntheticConfig, SyntheticSource  # noqa: E402


def measure(height: int, width: int, frames: int, seed: int, frames_per_scene: int) -> float:
    config = SyntheticConfig(seed=seed, width=width, height=height, frames_per_scene=frames_per_scene)
    with SyntheticSource(config) as source:
        source.read()  # warm up: first scene, caches
        start = time.perf_counter()
        step = max(frames // 5, 1)
        for i in range(1, frames + 1):
            source.read()
            if i % step == 0 or i == frames:
                elapsed = time.perf_counter() - start
                print(f"  [{height}x{width}] {i}/{frames} frames, {i / elapsed:6.1f} frames/s", flush=True)
    return frames / (time.perf_counter() - start)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=300, help="frames timed at 224x320 (fewer at larger sizes)")
    parser.add_argument("--sizes", default="224x320,240x424,360x640,480x640", help="HxW list")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--frames-per-scene", type=int, default=150)
    args = parser.parse_args(argv)
    results = []
    for size in args.sizes.split(","):
        h, w = (int(v) for v in size.lower().split("x"))
        frames = max(int(args.frames * (224 * 320) / (h * w)), 20)
        print(f"rendering {frames} frames at {h}x{w} ...", flush=True)
        results.append((h, w, measure(h, w, frames, args.seed, args.frames_per_scene)))
    print("\nsize        frames/s   ms/frame")
    for h, w, fps in results:
        print(f"{h:4d}x{w:<5d}  {fps:8.1f}   {1000.0 / fps:7.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
