"""How much the synthetic world looks like the wheelchair's D415: its frames' statistics beside real frames'.

    .venv/bin/python benchmarks/realism.py [--real ../shared/data/gmrpd] [--frames 18] [--kinds plaza,sidewalk,clutter]

Prints the table of :func:`s2p2_edge.world.realism.compare` (the bounds ``tests/test_realism.py``
holds) and the depth error against distance read from the ground of both. The real frames are
outdoor walkways, so the default synthetic kinds are the outdoor ones.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from s2p2_edge.progress import Progress  # noqa: E402
from s2p2_edge.sources import make_source, read_frames  # noqa: E402
from s2p2_edge.sources.synthetic import SyntheticConfig, SyntheticSource  # noqa: E402
from s2p2_edge.world.realism import RANGE_BINS, compare, format_checks, frame_stats, summarize  # noqa: E402


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument(
        "--real",
        default=str(REPO.parent / "shared" / "data" / "gmrpd"),
        help="a folder of labelled real frames (GMRPD layout)",
    )
    p.add_argument("--frames", type=int, default=18, help="synthetic frames, one per scene")
    p.add_argument("--kinds", default="plaza,sidewalk,clutter", help="synthetic scene kinds")
    p.add_argument("--seed", type=int, default=11)
    args = p.parse_args()
    if not (Path(args.real) / "camera.json").is_file():
        print(f"no real frames at {args.real} (a folder with camera.json, rgb/, depth_u16/, label/)", file=sys.stderr)
        return 2
    with make_source(f"dir:{args.real}") as source:
        real = summarize([frame_stats(f) for f in read_frames(source)])
    config = SyntheticConfig(seed=args.seed, scene_kinds=tuple(args.kinds.split(",")), frames_per_scene=30)
    stats = []
    with SyntheticSource(config) as source, Progress("realism", args.frames) as progress:
        for k in range(args.frames):
            stats.append(frame_stats(source.frame_at(k * config.frames_per_scene + 5)))
            progress.update()
    synthetic = summarize(stats)
    checks = compare(real, synthetic)
    print(f"{real['frames']} real frames from {args.real}, {synthetic['frames']} synthetic ({args.kinds})")
    print(format_checks(checks))
    print("\ndepth error implied by the ground's height spread (cm):")
    print(f"{'range (m)':>12} {'real':>8} {'synthetic':>10}")
    for (lo, hi), r, s in zip(RANGE_BINS, real["depth_sigma_m"], synthetic["depth_sigma_m"]):
        print(f"{f'{lo:g}-{hi:g}':>12} {100 * r:8.2f} {100 * s:10.2f}")
    return 0 if all(c.ok for c in checks) else 1


if __name__ == "__main__":
    raise SystemExit(main())
