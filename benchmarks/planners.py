"""Plans per second of each PPG planner on realistic 100x100 costmaps (10 m ahead, +-5 m, 0.1 m cells).

The costmaps come from the synthetic worlds (rooms, corridors, plazas, sidewalks)
seen from a random free robot pose (the most open of six), made to look like the PPG's: cells outside a
D415-like field of view (69 degrees), closer than the camera's blind range
(0.6 m) or hidden behind obstacles are UNKNOWN; obstacles are inflated and the
free area constricted by the robot radius (0.35 m). So the robot's own cell is
UNKNOWN (start snapping happens on every plan), as in the PPG. Goals are uniform
over the grid (some lie in obstacles or unknown space: goal fallback) for one
half of the plans, uniform over the free cells for the other. ``--family clutter``
uses open grids with random discs instead (the grid planners' worst case).

    python benchmarks/planners.py [--maps 12] [--goals 16] [--family world|clutter] [--check]
                                  [--planners astar,jps,prm,rrtstar] [--seed 0]
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections import Counter
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from s2p2_edge.geometry import FREE, OCCUPIED, UNKNOWN, GridSpec  # noqa: E402
from s2p2_edge.ppg.costmap import Costmap  # noqa: E402
from s2p2_edge.ppg.path import path_collision_free  # noqa: E402
from s2p2_edge.ppg.planners import PLANNERS, make_planner  # noqa: E402
from s2p2_edge.progress import Progress  # noqa: E402
from s2p2_edge.world import SCENE_KINDS, make_scene  # noqa: E402

FOV_RAD = math.radians(69.0)
BLIND_M = 0.6
ROBOT_RADIUS_M = 0.35


def disk(radius_cells: float) -> np.ndarray:
    r = int(math.ceil(radius_cells))
    yy, xx = np.mgrid[-r : r + 1, -r : r + 1]
    return (xx * xx + yy * yy <= radius_cells * radius_cells).astype(np.uint8)


def camera_view(truth: np.ndarray, objects: np.ndarray, grid: GridSpec) -> np.ndarray:
    """FREE / OCCUPIED / UNKNOWN as a camera at the origin facing +x would see ``truth``.

    Only ``objects`` (OCCUPIED where an object stands) hide what lies behind them;
    undrivable ground (grass, road) is OCCUPIED in ``truth`` but hides nothing.
    """
    centres = grid.all_centres()
    x, y = centres[..., 0], centres[..., 1]
    seen = (np.abs(np.arctan2(y, x)) <= FOV_RAD / 2) & (np.hypot(x, y) >= BLIND_M)
    # occlusion: a cell is hidden when an occupied cell lies on the ray before it
    rng = np.hypot(x, y)
    fractions = np.linspace(0.0, 1.0, 120, endpoint=False)[1:]
    px = x[..., None] * fractions
    py = y[..., None] * fractions
    rows, cols = grid.to_cells(np.stack([px, py], axis=-1))
    inside = grid.contains(rows, cols)
    blocked = np.zeros(px.shape, dtype=bool)
    blocked[inside] = objects[rows[inside], cols[inside]] == OCCUPIED
    # ignore samples in the cell itself so the front faces of obstacles stay visible
    own = np.hypot(x[..., None] - px, y[..., None] - py) < grid.resolution
    seen &= ~np.any(blocked & ~own, axis=-1) | (rng < BLIND_M)
    return np.where(seen, truth, UNKNOWN).astype(np.int8)


def make_costmap(kind: str, seed: int, grid: GridSpec) -> Costmap:
    """A PPG-like costmap ahead of a random free robot pose in a synthetic world."""
    rng = np.random.default_rng(seed)
    world = make_scene(kind, rng)
    best = None
    for _ in range(6):  # a driving wheelchair faces along its way: keep the most open of a few poses
        pose = world.sample_free_pose(rng, clearance=0.5)
        view = camera_view(world.occupancy(grid, pose), world.occupancy(grid, pose, ground=False), grid)
        if best is None or (view == FREE).sum() > (best == FREE).sum():
            best = view
    view = best
    kernel = disk(ROBOT_RADIUS_M / grid.resolution)
    occupied = cv2.dilate((view == OCCUPIED).astype(np.uint8), kernel) > 0
    free = cv2.erode((view == FREE).astype(np.uint8), kernel, borderValue=1) > 0
    cells = np.full(grid.shape, UNKNOWN, dtype=np.int8)
    cells[free] = FREE
    cells[occupied] = OCCUPIED
    return Costmap(grid, cells)


def clutter_costmap(seed: int, grid: GridSpec) -> Costmap:
    """A worst case for the grid planners: all free but for random inflated discs and the blind zone."""
    rng = np.random.default_rng(seed)
    cells = np.full(grid.shape, FREE, dtype=np.int8)
    centres = grid.all_centres()
    for _ in range(int(rng.integers(10, 30))):
        x, y, r = rng.uniform(1.0, 10.0), rng.uniform(-5.0, 5.0), rng.uniform(0.1, 0.6) + ROBOT_RADIUS_M
        cells[np.hypot(centres[..., 0] - x, centres[..., 1] - y) <= r] = OCCUPIED
    cells[np.hypot(centres[..., 0], centres[..., 1]) < BLIND_M + ROBOT_RADIUS_M] = UNKNOWN
    return Costmap(grid, cells)


def goals_for(costmap: Costmap, rng: np.random.Generator, count: int) -> np.ndarray:
    """Half uniform over the grid (some need the goal fallback), half uniform over the free cells."""
    grid = costmap.grid
    anywhere = np.stack(
        [rng.uniform(0.5, grid.x_max, count - count // 2), rng.uniform(grid.y_min, grid.y_max, count - count // 2)],
        axis=1,
    )
    rows, cols = np.nonzero(costmap.traversable)
    pick = rng.integers(len(rows), size=count // 2)
    return np.vstack([anywhere, grid.cell_centres(rows[pick], cols[pick])])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--maps", type=int, default=12, help="costmaps (cycling through the scene kinds)")
    parser.add_argument("--goals", type=int, default=16, help="goals per costmap")
    parser.add_argument("--planners", default=",".join(PLANNERS))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--family",
        choices=("world", "clutter"),
        default="world",
        help="world: synthetic scenes seen by the camera; clutter: open grid with random discs",
    )
    parser.add_argument("--check", action="store_true", help="also check every path is collision-free")
    args = parser.parse_args(argv)
    grid = GridSpec.ahead()
    rng = np.random.default_rng(args.seed)

    cases = []
    with Progress("costmaps", total=args.maps, unit="maps") as progress:
        for m in range(args.maps):
            if args.family == "world":
                costmap = make_costmap(SCENE_KINDS[m % len(SCENE_KINDS)], args.seed * 1000 + m, grid)
            else:
                costmap = clutter_costmap(args.seed * 1000 + m, grid)
            goals = goals_for(costmap, rng, args.goals)
            cases.extend((costmap, goal) for goal in goals)
            progress.update()
    free = np.mean([c.free_fraction() for c, _ in cases[:: args.goals]])
    print(
        f"{len(cases)} plans per planner on {args.maps} {args.family} costmaps {grid.rows}x{grid.cols} "
        f"({100 * free:.0f}% free on average)",
        flush=True,
    )

    rows = []
    for name in args.planners.split(","):
        planner = make_planner(name)
        times, oks, snapped, replaced, expansions, bad, reasons = [], 0, 0, 0, [], 0, Counter()
        start_all = time.perf_counter()
        with Progress(name, total=len(cases), unit="plans") as progress:
            for costmap, goal in cases:
                result = planner.plan(costmap, (0.0, 0.0), goal)
                times.append(result.time_s)
                oks += result.ok
                reasons[result.reason.split(" (")[0]] += not result.ok
                snapped += result.start_snapped
                replaced += result.goal_replaced
                expansions.append(result.expansions)
                if (
                    args.check
                    and result.ok
                    and not path_collision_free(costmap, result.path, allow_unknown_first_segment=result.start_snapped)
                ):
                    bad += 1
                progress.update()
        wall = time.perf_counter() - start_all
        ms = np.array(times) * 1000.0
        rows.append(
            (
                name,
                len(cases) / wall,
                np.median(ms),
                np.percentile(ms, 90),
                ms.max(),
                oks / len(cases),
                np.median(expansions),
                bad,
                snapped,
                replaced,
                reasons,
            )
        )

    print(
        f"\n{'planner':8s} {'plans/s':>8s} {'median ms':>10s} {'p90 ms':>8s} {'max ms':>8s} {'ok':>6s} "
        f"{'expansions':>10s}" + ("  collisions" if args.check else "")
    )
    for name, rate, med, p90, mx, ok, exp, bad, *_ in rows:
        print(
            f"{name:8s} {rate:8.1f} {med:10.2f} {p90:8.2f} {mx:8.1f} {100 * ok:5.0f}% {exp:10.0f}"
            + (f"  {bad:10d}" if args.check else "")
        )
    print()
    for name, *_, snapped, replaced, reasons in rows:
        fails = ", ".join(f"{count} {reason!r}" for reason, count in reasons.most_common() if count)
        print(f"{name}: start snapped {snapped}, goal replaced {replaced}; failures: {fails or 'none'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
