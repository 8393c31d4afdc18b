"""PPG: Algorithm 1 costmaps, labels, metrics, RCM, on hand-made cases, synthetic and real frames."""

import math

import cv2
import numpy as np
import pytest

from s2p2_edge.frame import Frame
from s2p2_edge.geometry import (
    FREE,
    OCCUPIED,
    UNKNOWN,
    Extrinsics,
    GridSpec,
    Intrinsics,
    Pose2D,
    estimate_ground_plane,
    ground_under_pixels,
)
from s2p2_edge.ppg.build import (
    CostmapConfig,
    _hull_fill,
    build_costmap,
    inflate_and_constrict,
    statistical_outliers,
    truth_costmap,
)
from s2p2_edge.ppg.costmap import Costmap
from s2p2_edge.ppg.labels import LabelProjector
from s2p2_edge.ppg.metrics import costmap_distance, score_path
from s2p2_edge.ppg.path import path_collision_free, resample_path
from s2p2_edge.ppg.pipeline import GoalSampling, PPGConfig, run_ppg, sample_goals
from s2p2_edge.ppg.planners import make_planner
from s2p2_edge.ppg.rcm import RCMConfig, rcm_costmap
from s2p2_edge.ppg.segmentation import SegmentationConfig, segment
from s2p2_edge.sources import make_source, read_frames
from s2p2_edge.sources.synthetic import SyntheticConfig


def _disk_mask(shape, centre, radius):
    r, c = np.mgrid[0 : shape[0], 0 : shape[1]]
    return (r - centre[0]) ** 2 + (c - centre[1]) ** 2 <= radius**2


# --------------------------------------------------------------------------- Algorithm 1 pieces


def test_each_obstacle_cluster_gets_its_own_hull():
    mask = np.zeros((60, 60), bool)
    mask[20:40, 10] = True  # two wall-like obstacles, 2 m apart
    mask[20:40, 30] = True
    filled = _hull_fill(mask, gap_cells=2, tile_cells=10)
    assert not filled[30, 15:26].any()  # the space between them stays open
    single = np.zeros((60, 60), np.uint8)
    cv2.fillConvexPoly(single, cv2.convexHull(np.argwhere(mask)[:, ::-1].astype(np.int32)), 1)
    assert single[30, 15:26].all()  # (one hull over all obstacle points would have closed it)


def test_constriction_and_inflation_use_the_robot_radius():
    free = np.zeros((80, 80), bool)
    free[10:70, 10:70] = True
    occupied = np.zeros((80, 80), bool)
    occupied[40, 40] = True
    cells = inflate_and_constrict(free, occupied, 0.1, 0.5, 0.5)
    assert (cells[40, 35:46] == OCCUPIED).all() and cells[40, 34] == FREE and cells[40, 46] == FREE  # r = 5 cells
    assert (cells[_disk_mask(cells.shape, (40, 40), 5)] == OCCUPIED).all()
    assert (cells[_disk_mask(cells.shape, (40, 40), 5.9) & ~_disk_mask(cells.shape, (40, 40), 5.5)] != OCCUPIED).all()
    assert cells[10:15, 40].tolist() == [UNKNOWN] * 5 and cells[15, 20] == FREE  # the free square shrank by 5


def test_statistical_outlier_removal():
    rng = np.random.default_rng(0)
    cluster = rng.normal(0, 0.05, (500, 3)) + [2.0, 0.0, 0.0]
    stray = np.array([[5.0, 3.0, 1.0], [-3.0, 2.0, 4.0]])
    keep = statistical_outliers(np.vstack([cluster, stray]), k=8, alpha=1.0)
    assert not keep[-2:].any() and keep[:-2].mean() > 0.85


def test_empty_depth_gives_an_unknown_costmap_and_no_path():
    intr = Intrinsics(160, 112, 120.0, 120.0, 79.5, 55.5)
    frame = Frame(
        image=np.zeros((112, 160, 3), np.uint8),
        depth=np.zeros((112, 160), np.float32),
        intrinsics=intr,
        timestamp_ns=1,
        seq=0,
        label=np.ones((112, 160), np.uint8),
        extrinsics=Extrinsics(0.5, math.radians(10)),
    )
    build = build_costmap(frame, frame.label, frame.extrinsics)
    assert (build.costmap.cells == UNKNOWN).all()
    result = make_planner("astar").plan(build.costmap, (0.0, 0.0), Pose2D(4.0, 0.0, 0.0))
    assert not result.ok and result.reason == "no free space"
    ppg = run_ppg(frame, PPGConfig(width=160, height=112, goals_per_frame=3))
    assert all(not s.ok and s.path_label is None for s in ppg.samples)


# --------------------------------------------------------------------------- synthetic frames


def _observed_cells(frame, grid):
    """Cells whose ground the camera actually sees (depth agrees with the ground), constricted."""
    pts, d = ground_under_pixels(frame.intrinsics, frame.extrinsics)
    seen = (d > 0) & (frame.depth > 0) & (np.abs(frame.depth - d) < 0.05 * d)
    r, c = grid.to_cells(pts[seen])
    ok = grid.contains(r, c)
    vis = np.zeros(grid.shape, np.uint8)
    vis[r[ok], c[ok]] = 1
    closed = cv2.morphologyEx(vis, cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8))
    return cv2.erode(closed, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (11, 11))).astype(bool)


@pytest.fixture(scope="module")
def synthetic_frames():
    frames = []
    for seed in (11, 3):
        with make_source(f"synthetic:{seed}") as src:
            frames += [f for i, f in enumerate(read_frames(src, 400)) if i % 25 == 0]
    return frames


@pytest.mark.parametrize("fill,min_iou,min_precision", [("hull", 0.6, 0.95), ("observed", 0.38, 0.98)])
def test_costmaps_agree_with_the_true_occupancy(synthetic_frames, fill, min_iou, min_precision):
    """Free space of Algorithm 1 against the simulator's occupancy (inflated the same way).

    IoU is taken over the cells the camera sees, shrunk by the robot radius (the constriction
    removes a 0.5 m strip at the edge of the view, which no perception can avoid). Measured
    medians on 320x224 frames with the first depth model: IoU 0.72-0.80 with hulls and 0.55-0.60
    observed-only, precision 0.98-1.0; with the D415 model calibrated on real frames (7-20 % of the
    ground without depth) observed-only falls to about 0.44, as it should; the bounds leave room for
    other seeds. Precision (perceived free cells that are truly free) is what
    keeps a wheelchair out of obstacles; the hull mode loses some of it because hulls also
    declare occluded floor free, as the paper's Algorithm 1 does.
    """
    config = CostmapConfig(free_fill=fill)
    grid = config.grid
    ious, precisions = [], []
    for f in synthetic_frames:
        perceived = build_costmap(f, f.label, f.extrinsics, config).costmap
        truth = truth_costmap(f.truth.occupancy(grid), grid, config)
        t_free = truth.cells == FREE
        target = t_free & _observed_cells(f, grid)
        if target.sum() < 20:
            continue
        p = perceived.traversable
        ious.append((p & target).sum() / (p | target).sum())
        precisions.append((p & t_free).sum() / max(p.sum(), 1))
    assert len(ious) >= 10
    assert np.median(ious) >= min_iou, np.median(ious)
    assert np.median(precisions) >= min_precision, np.median(precisions)


@pytest.mark.parametrize("origin", ["depth", "geometric"])
def test_depth_segmentations_match_the_true_labels(synthetic_frames, origin):
    agree_drivable, agree_obstacle = [], []
    for f in synthetic_frames[:8]:
        seg = segment(f, SegmentationConfig(origin=origin), f.extrinsics).label
        valid = f.depth > 0
        agree_drivable.append((seg[valid & (f.label == 1)] == 1).mean())
        agree_obstacle.append((seg[valid & (f.label == 2)] == 2).mean())
    assert np.median(agree_drivable) > 0.9 and np.median(agree_obstacle) > 0.8


def test_labels_reproject_onto_the_path(synthetic_frames):
    f = synthetic_frames[0]
    proj = LabelProjector(f.intrinsics, f.extrinsics)
    path = resample_path(np.array([[0.0, 0.0], [2.0, 0.3], [4.0, -0.5]]))
    lp = proj.path_label(path)
    ground, d = ground_under_pixels(f.intrinsics, f.extrinsics)
    pts = np.vstack([[0.0, 0.0], path])

    def dist(p):
        best = np.full(len(p), np.inf)
        for a, b in zip(pts[:-1], pts[1:]):
            t = np.clip((p - a) @ (b - a) / ((b - a) @ (b - a)), 0, 1)
            best = np.minimum(best, np.linalg.norm(p - a - t[:, None] * (b - a), axis=1))
        return best

    on = lp > 0
    assert on.sum() > 500
    assert dist(ground[on]).max() <= 0.25 + 0.02  # every labelled pixel sees the band ...
    inner = (d > 0) & (dist(ground.reshape(-1, 2)).reshape(d.shape) <= 0.25 - 0.02)
    assert lp[inner].all()  # ... and every pixel well inside the band is labelled
    goal = Pose2D(4.0, -0.5, 0.3)
    lg = proj.goal_label(goal)
    local = goal.to_local(ground[lg > 0])
    assert lg.sum() > 50 and np.abs(local[:, 0]).max() <= 0.5 + 1e-9 and np.abs(local[:, 1]).max() <= 0.25 + 1e-9
    turned = proj.goal_label(Pose2D(4.0, -0.5, 0.3 + math.pi / 2))
    assert (turned != lg).sum() > 0.3 * lg.sum()  # the goal label shows the orientation


def test_ppg_on_synthetic_frames_gives_collision_free_labels(synthetic_frames):
    config = PPGConfig(goals_per_frame=4, seed=1)
    ok = 0
    for f in synthetic_frames[:6]:
        result = run_ppg(f, config, truth_occupancy=f.truth.occupancy(config.costmap.grid))
        for s in result.samples:
            assert s.goal_label.shape == (224, 320)
            if s.ok:
                ok += 1
                assert s.nodes.shape == (25, 2) and np.isfinite(s.nodes).all()
                assert path_collision_free(result.build.costmap, s.path, allow_unknown_first_segment=True)
                np.testing.assert_allclose(s.nodes[-1], s.goal_used, atol=1e-9)
                # resampling at equal arc length stays within half a node spacing of the planned path
                spacing = np.linalg.norm(np.diff(np.vstack([[0, 0], s.nodes]), axis=0), axis=1).max()
                assert _distance_to(s.nodes, s.path).max() <= spacing / 2 + 1e-6
                assert s.path_label.sum() > 0
    assert ok >= 12


def _distance_to(points, polyline):
    best = np.full(len(points), np.inf)
    for a, b in zip(polyline[:-1], polyline[1:]):
        ab = b - a
        t = np.clip((points - a) @ ab / max(ab @ ab, 1e-12), 0, 1)
        best = np.minimum(best, np.linalg.norm(points - a - t[:, None] * ab, axis=1))
    return best


# --------------------------------------------------------------------------- real frames


def test_real_frames_give_free_space_and_valid_paths(gmrpd):
    """On the three D415 frames, with their hand labels and with depth alone: free space, and paths.

    Frame 2's three cones stand about 1 m apart, and Algorithm 1's 0.5 m inflation closes the
    gaps between them, so goals beyond them have no path there; every frame must still give
    paths with at least one segmentation, and every path must be collision-free.
    """
    with make_source(f"dir:{gmrpd}") as src:
        frames = list(read_frames(src))
    planner = make_planner("astar", max_start_snap_m=PPGConfig().start_snap_m)
    for f in frames:
        small = f.resized(320, 180)
        extr = estimate_ground_plane(small.depth, small.intrinsics, mask=small.label == 1).to_extrinsics()
        planned = {}
        for origin in ("label", "depth", "geometric"):
            seg = segment(small, SegmentationConfig(origin=origin), extr)
            costmap = build_costmap(small, seg.label, extr, depth=seg.depth).costmap
            assert costmap.traversable.sum() > 50, (origin, f.seq)
            goals = sample_goals(
                costmap, small.intrinsics, extr, 6, GoalSampling(infeasible_fraction=0.0), np.random.default_rng(0)
            )
            results = [planner.plan(costmap, (0.0, 0.0), g) for g in goals]
            planned[origin] = sum(r.ok for r in results)
            for r in results:
                if r.ok:
                    assert path_collision_free(costmap, r.path, allow_unknown_first_segment=r.start_snapped)
        assert max(planned.values()) >= 3, (f.seq, planned)


# --------------------------------------------------------------------------- metrics and RCM


def test_score_path_detects_collisions_and_missed_goals():
    grid = GridSpec.ahead()
    occ = np.full(grid.shape, FREE, np.int8)
    occ[40:45, 45:55] = OCCUPIED  # an obstacle 4 m ahead, across the centre line
    truth = truth_costmap(occ, grid)
    straight = resample_path(np.array([[0.0, 0.0], [6.0, 0.0]]))
    around = resample_path(np.array([[0.0, 0.0], [3.0, 1.5], [5.0, 1.5], [6.0, 0.0]]))
    assert score_path(straight, (6.0, 0.0), truth).collision
    s = score_path(around, (6.0, 0.0, 0.0), truth)
    assert s.success and s.reached and not s.collision and s.turning_cost > 0
    assert not score_path(around, (8.0, 0.0), truth).reached


def test_costmap_distance_grows_with_perception_error():
    grid = GridSpec.ahead()
    base = np.full(grid.shape, FREE, np.int8)
    base[40:45, 45:55] = OCCUPIED
    truth = Costmap(grid, base)
    assert costmap_distance(truth, truth) == 0.0
    distances = []
    for shift in (1, 3, 6):
        moved = np.full(grid.shape, FREE, np.int8)
        moved[40 + shift : 45 + shift, 45:55] = OCCUPIED
        distances.append(costmap_distance(Costmap(grid, moved), truth))
    assert distances == sorted(distances) and distances[0] > 0


def test_rcm_keeps_more_distance_for_a_smaller_risk_bound():
    grid = GridSpec.ahead()
    free_raw = np.zeros(grid.shape, bool)
    free_raw[5:95, 5:95] = True
    counts = np.zeros(grid.shape, np.int32)
    counts[50, 50] = 20
    occupied_raw = counts > 0
    strict = rcm_costmap(grid, free_raw & ~occupied_raw, occupied_raw, counts, RCMConfig(delta=0.01))
    loose = rcm_costmap(grid, free_raw & ~occupied_raw, occupied_raw, counts, RCMConfig(delta=0.1))
    assert strict.traversable.sum() < loose.traversable.sum()
    assert not (strict.traversable & ~loose.traversable).any()
    deterministic = inflate_and_constrict(free_raw & ~occupied_raw, occupied_raw, 0.1, 0.5, 0.5) == FREE
    assert not (strict.traversable & ~deterministic).any()  # never riskier than Algorithm 1's inflation


def test_detour_goals_lie_behind_obstacles_and_their_paths_bend():
    """Data that needs the image: with detour_fraction 1, every feasible goal's straight line from the robot
    is blocked, and the PPG paths to them leave that line; with 0, most goals are in plain sight."""
    from s2p2_edge.ppg.dataset import path_deviation
    from s2p2_edge.ppg.path import pad_mask, segments_free

    grid = GridSpec.ahead()
    occ = np.full(grid.shape, FREE, np.int8)
    occ[40:45, 40:60] = OCCUPIED  # a wall 4 m ahead, 2 m wide
    costmap = truth_costmap(occ, grid)
    intr = SyntheticConfig().intrinsics()
    mount = Extrinsics(height=0.5, pitch=math.radians(10.0))
    clear = pad_mask(costmap.cells != OCCUPIED, outside=True)

    def blocked(goals):
        ends = np.array([[g.x, g.y] for g in goals])
        return ~segments_free(clear, grid, np.zeros_like(ends), ends)

    hidden = sample_goals(
        costmap, intr, mount, 40, GoalSampling(infeasible_fraction=0.0, detour_fraction=1.0), np.random.default_rng(0)
    )
    plain = sample_goals(costmap, intr, mount, 40, GoalSampling(infeasible_fraction=0.0), np.random.default_rng(0))
    # (a goal is jittered within its cell, so a rare one lands where the line just clears the wall)
    assert blocked(hidden).mean() >= 0.9 and blocked(plain).mean() < 0.5
    planner = make_planner("astar")
    bends = [
        path_deviation(resample_path(r.path))
        for r in (planner.plan(costmap, (0.0, 0.0), g) for g in hidden[:10])
        if r.ok
    ]
    assert len(bends) >= 8 and min(bends) > 0.3
    with pytest.raises(ValueError, match="detour_fraction"):
        GoalSampling(detour_fraction=1.5)


# --------------------------------------------------------------------------- labels with room to the obstacles


def _min_clearance(costmap: Costmap, path: np.ndarray, skip_m: float = 0.0) -> float:
    """The least clearance (metres, :meth:`Costmap.clearance`) of the cells under ``path`` past ``skip_m``."""
    pts = np.concatenate([np.linspace(a, b, 20) for a, b in zip(path[:-1], path[1:])])
    pts = pts[np.hypot(*pts.T) > skip_m]
    rows, cols = costmap.grid.to_cells(pts)
    return float(costmap.clearance()[rows, cols].min())


def test_labels_keep_room_to_the_obstacles_but_never_move_the_goal_for_it():
    from s2p2_edge.ppg.pipeline import plan_label

    grid = GridSpec.ahead()
    cells = np.full(grid.shape, FREE, np.int8)
    cells[18:26, 45:55] = OCCUPIED  # an (inflated) obstacle 1.8-2.6 m straight ahead, 1 m wide
    costmap = Costmap(grid, cells)
    roomy = costmap.with_margin(0.2)
    assert costmap.with_margin(0.0) is costmap
    assert (roomy.cells == OCCUPIED).sum() == (cells == OCCUPIED).sum()  # obstacles stay as they are
    band = (cells == FREE) & (roomy.cells != FREE)
    assert band.any() and (costmap.clearance()[band] < 0.2).all() and (roomy.cells[band] == UNKNOWN).all()
    planner = make_planner("astar")
    behind = Pose2D(4.0, 0.0)
    shortest = plan_label(planner, [costmap], behind)
    spared = plan_label(planner, [roomy, costmap], behind)
    assert shortest.ok and spared.ok
    assert _min_clearance(costmap, shortest.path) < 0.1  # A*'s shortest path runs along the edge
    assert _min_clearance(costmap, spared.path) >= 0.2 - 1e-6
    assert spared.cost < shortest.cost + 0.5  # room, not a detour
    # a goal right behind the obstacle, inside the room it would keep: reached itself, without the room
    tight = Pose2D(2.7, 0.1)
    label = plan_label(planner, [roomy, costmap], tight)
    assert label.ok and not label.goal_replaced
    np.testing.assert_allclose(label.path[-1], [tight.x, tight.y], atol=1e-9)


def test_ppg_labels_keep_room_where_the_frame_has_it(synthetic_frames):
    """On synthetic frames, the default labels (0.2 m of room) stay clearer of the perceived obstacles than
    the paper's shortest paths (``label_margin_m`` 0), to the same goals (those with room round them)."""
    clear = {}
    for margin in (0.0, 0.2):
        clear[margin] = []
        config = PPGConfig(goals_per_frame=4, seed=1, label_margin_m=margin)
        for f in synthetic_frames[:16]:
            result = run_ppg(f, config)
            room = result.build.costmap.clearance()
            for s in result.samples:
                goal_room = room[result.build.costmap.grid.to_cells(s.goal[None, :2])][0]
                if s.ok and not s.goal_replaced and goal_room >= 0.3:
                    clear[margin].append(_min_clearance(result.build.costmap, s.path, skip_m=1.0))
    assert len(clear[0.2]) == len(clear[0.0]) >= 12
    edge, roomy = np.array(clear[0.0]), np.array(clear[0.2])
    assert (edge < 0.15).sum() >= 3, edge  # shortest paths that run along an obstacle's edge
    assert (roomy >= 0.2 - 1e-6).all(), roomy  # where the goal has room, its label keeps it all the way
    assert (roomy >= edge - 1e-6).all()
