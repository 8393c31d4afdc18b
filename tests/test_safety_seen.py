"""Valid means seen: the safety check refuses paths off the grid, behind the robot, over ground the camera did
not see free this frame (no depth, occluded, a drop, out of view), and allows only the blind zone ahead."""

import math
from dataclasses import replace

import cv2
import numpy as np
import pytest

from s2p2_edge.frame import LABEL_DRIVABLE, LABEL_OBSTACLE, Frame
from s2p2_edge.geometry import Extrinsics, Intrinsics, Pose2D, ground_under_pixels, project_body_points
from s2p2_edge.planner import ClassicalPlanner
from s2p2_edge.safety import (
    MAX_BLIND_ZONE_M,
    SAFETY_COSTMAP,
    GuardedPlanner,
    blind_zone_m,
    build_safety_map,
    check_path,
)
from s2p2_edge.sources import make_source

from test_safety import Fixed

MOUNT = Extrinsics(height=0.5, pitch=math.radians(10.0))
INTR = Intrinsics.from_fov(320, 224, math.radians(69.0))


def flat_ground(mount=MOUNT, intr=INTR) -> Frame:
    """A frame of an endless flat floor, every pixel that sees it labelled drivable."""
    _, depth = ground_under_pixels(intr, mount)
    label = np.where(depth > 0, LABEL_DRIVABLE, 0).astype(np.uint8)
    image = np.full((intr.height, intr.width, 3), 128, np.uint8)
    return Frame(
        image=image,
        depth=depth.astype(np.float32),
        intrinsics=intr,
        timestamp_ns=0,
        seq=0,
        label=label,
        extrinsics=mount,
    )


def straight(x_end, y_end=0.0, n=25):
    t = np.linspace(1.0 / n, 1.0, n)[:, None]
    return np.hstack([t * x_end, t * y_end, np.zeros((n, 1))])


def pixels_of(frame, x0, x1, y0, y1):
    """The image mask of the ground patch x0..x1, y0..y1 (projected body frame, metres)."""
    xs, ys = np.meshgrid(np.linspace(x0, x1, 40), np.linspace(y0, y1, 40))
    pts = np.stack([xs.ravel(), ys.ravel(), np.zeros(xs.size)], axis=1)
    u, v, _ = project_body_points(pts, frame.extrinsics, frame.intrinsics)
    mask = np.zeros(frame.depth.shape, bool)
    ok = np.isfinite(u) & (u >= 0) & (u < frame.width) & (v >= 0) & (v < frame.height)
    rows = np.rint(v[ok]).astype(int).clip(0, frame.height - 1)
    mask[rows, np.rint(u[ok]).astype(int).clip(0, frame.width - 1)] = True
    return cv2.dilate(mask.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0


def test_flat_floor_straight_ahead_is_valid_and_uses_only_the_blind_zone():
    frame = flat_ground()
    safety = build_safety_map(frame, MOUNT)
    assert 0.5 < blind_zone_m(INTR, MOUNT) < 1.5 and safety.blind_m <= MAX_BLIND_ZONE_M
    assert check_path(safety, straight(4.0)) == (True, "")


@pytest.mark.parametrize(
    "path, why",
    [
        (straight(-2.0), "behind the robot"),
        (straight(12.0), "outside the camera's planning window"),
        # beside the robot, out of view (its first stretch is seen ground, then it turns back into the blind zone)
        (np.array([[1.0, 0.0, 0.0], [1.0, 4.5, 0.0]]), "blind zone"),
        (straight(4.0, 3.5), "unseen"),  # out of the field of view
    ],
)
def test_paths_over_ground_not_in_view_are_refused(path, why):
    safety = build_safety_map(flat_ground(), MOUNT)
    ok, reason = check_path(safety, path)
    assert not ok and why in reason, reason


def test_a_path_entirely_behind_the_robot_is_refused_even_with_a_bare_costmap():
    """The old check let off-grid cells pass: a path 2.5 m behind the robot went out valid."""
    from s2p2_edge.geometry import FREE, GridSpec
    from s2p2_edge.ppg.costmap import Costmap
    from s2p2_edge.safety import SafetyMap

    grid = GridSpec.ahead()
    costmap = SafetyMap.from_costmap(Costmap(grid, np.full(grid.shape, FREE, np.int8)))
    ok, reason = check_path(costmap, straight(-2.53, -0.55))
    assert not ok and "behind the robot" in reason


def test_missing_depth_on_the_path_makes_it_unseen():
    frame = flat_ground()
    hole = pixels_of(frame, 2.5, 3.5, -0.6, 0.6)
    frame = replace(frame, depth=np.where(hole, 0.0, frame.depth).astype(np.float32))
    ok, reason = check_path(build_safety_map(frame, MOUNT), straight(4.0))
    assert not ok and "unseen" in reason


def test_a_drop_is_not_free_ground():
    """Stairs down or a kerb: the depth there lies beyond the ground plane; drivable-looking, but not ground."""
    frame = flat_ground()
    pit = pixels_of(frame, 2.5, 3.5, -0.6, 0.6)
    lower = ground_under_pixels(INTR, replace(MOUNT, height=MOUNT.height + 0.3))[1]  # the floor 30 cm lower
    frame = replace(frame, depth=np.where(pit, lower, frame.depth).astype(np.float32))
    ok, reason = check_path(build_safety_map(frame, MOUNT), straight(4.0))
    assert not ok and "unseen" in reason


def test_a_surface_the_segmentation_called_drivable_still_blocks_the_path():
    """Defence in depth: a box 3 m ahead that the label missed (drivable) is a surface above the ground."""
    frame = flat_ground()
    box = pixels_of(frame, 2.8, 3.0, -0.4, 0.4)
    rows = np.flatnonzero(box.any(axis=1))
    cols = np.flatnonzero(box.any(axis=0))
    depth = frame.depth.copy()
    top = max(0, rows.min() - 25)  # the box's front face, 25 px tall above its foot
    face = (slice(top, rows.max() + 1), slice(cols.min(), cols.max() + 1))
    depth[face] = np.minimum(depth[face], 2.8)
    frame = replace(frame, depth=depth)  # the label still says drivable everywhere
    ok, reason = check_path(build_safety_map(frame, MOUNT), straight(4.0))
    assert not ok, "a path through a box the segmentation missed went out valid"


def test_the_fallback_plans_on_what_the_check_accepts():
    """A fixed learned path through an obstacle is replaced by A* planned on the check's own traversable
    cells; whatever is published passes the same check."""
    frame = flat_ground()
    label = frame.label.copy()
    depth = frame.depth.copy()
    wall = pixels_of(frame, 3.0, 3.3, -0.5, 0.5)
    label[wall] = LABEL_OBSTACLE
    frame = replace(frame, label=label, depth=depth)
    guard = GuardedPlanner(Fixed(straight(5.0)), ClassicalPlanner("astar"), overlap=False)
    try:
        plan = guard.plan(frame, Pose2D(5.0, 0.0, 0.0))
    finally:
        guard.close()
    safety = build_safety_map(frame, MOUNT)
    assert not check_path(safety, straight(5.0))[0]
    if plan.valid:
        assert "fallback astar" in plan.reason and check_path(safety, plan.path.points)[0]
    else:
        assert "fallback astar:" in plan.reason


@pytest.mark.parametrize("spec", ["synthetic:3", "gmrpd"])
def test_valid_plans_on_camera_frames_lie_on_seen_ground(spec, request):
    """On synthetic and real D415 frames, every path the guarded planner returns as valid stays on ground
    seen free in that frame (the check itself), and none goes off the grid."""
    if spec == "gmrpd":
        spec = f"dir:{request.getfixturevalue('gmrpd')}"
    guard = GuardedPlanner(ClassicalPlanner("astar"), ClassicalPlanner("astar"), overlap=False)
    checked = 0
    try:
        with make_source(spec) as src:
            for _ in range(3):
                frame = src.read()
                for goal in (Pose2D(3.0, 0.0, 0.0), Pose2D(5.0, 1.5, 0.0), Pose2D(6.0, -2.0, 0.0)):
                    plan = guard.plan(frame, goal)
                    assert plan.reason or plan.valid
                    if plan.valid:
                        safety = build_safety_map(frame, plan.extrinsics)
                        assert check_path(safety, plan.path.points) == (True, "")
                        assert (plan.path.points[:, 0] >= 0).all()
                        checked += 1
    finally:
        guard.close()
    assert checked or spec.startswith("dir:")  # real frames: obstacles close ahead may block every goal


@pytest.mark.parametrize(
    "nodes",
    [
        [(1.5, 0.0), (0.6, 0.6)],  # forward onto seen ground, then back into the blind zone
        [(1.5, 0.0), (0.6, -0.6), (0.6, 0.6), (1.5, 0.0)],  # forward, then sideways across the blind zone
        [(1.0, 0.0), (0.3, 0.0), (1.0, 0.0), (0.3, 0.0)],  # back and forth
    ],
)
def test_a_path_may_not_return_into_the_blind_zone(nodes):
    safety = build_safety_map(flat_ground(), MOUNT)
    pts = np.array([[x, y, 0.0] for x, y in nodes])
    ok, reason = check_path(safety, pts)
    assert not ok and ("blind zone" in reason or "unseen" in reason), reason


def test_the_blind_zone_lies_ahead_of_the_robot_not_beside_it():
    safety = build_safety_map(flat_ground(), MOUNT)
    centres = safety.grid.all_centres()[safety.blind]
    assert len(centres)
    half_fov = INTR.horizontal_fov / 2
    body = max(SAFETY_COSTMAP.constrict_m, safety.footprint.reach_m) + SAFETY_COSTMAP.resolution_m
    wedge = body + centres[:, 0] * math.tan(half_fov)
    near = np.hypot(centres[:, 0], centres[:, 1]) <= body + SAFETY_COSTMAP.resolution_m  # what turning sweeps
    assert (near | (np.abs(centres[:, 1]) <= wedge + 1e-9)).all()
    assert body < 0.8 and not (np.abs(centres[:, 1]) > 3.0).any()
    assert centres[:, 0].max() <= safety.blind_m and centres[:, 0].min() >= 0.0


# ----------------------------------------------------------------- D415 dropouts: small holes, the bottom band


def _cell_hole(frame, x0, x1, y0, y1, label=None):
    """Frame with no depth on the ground patch (and ``label`` there, when given)."""
    hole = pixels_of(frame, x0, x1, y0, y1)
    out = replace(frame, depth=np.where(hole, 0.0, frame.depth).astype(np.float32))
    if label is not None:
        out = replace(out, label=np.where(hole, label, out.label).astype(np.uint8))
    return out


def test_a_one_cell_dropout_on_drivable_ground_is_filled_and_nothing_more():
    from s2p2_edge.safety import SeenConfig

    # one 0.1 m cell (2.0-2.1 m ahead, 0-0.1 m left: under the path) without depth, its pixels segmented drivable
    frame = _cell_hole(flat_ground(), 2.025, 2.075, 0.025, 0.075)
    assert check_path(build_safety_map(frame, MOUNT), straight(4.0)) == (True, "")
    off = build_safety_map(frame, MOUNT, seen_config=SeenConfig(fill_hole_cells=0))
    assert not check_path(off, straight(4.0))[0]
    # the same hole segmented as an obstacle (colour saw something, depth did not): never filled
    marked = _cell_hole(flat_ground(), 2.025, 2.075, 0.025, 0.075, label=LABEL_OBSTACLE)
    ok, reason = check_path(build_safety_map(marked, MOUNT), straight(4.0))
    assert not ok and "unseen" in reason
    # nor segmented as anything but drivable ground (depth-only segmentation calls pixels without depth 'other')
    other = _cell_hole(flat_ground(), 2.025, 2.075, 0.025, 0.075, label=0)
    assert not check_path(build_safety_map(other, MOUNT), straight(4.0))[0]
    # three cells in a row are more than a dropout
    wide = _cell_hole(flat_ground(), 2.025, 2.075, -0.075, 0.175)
    assert not check_path(build_safety_map(wide, MOUNT), straight(4.0))[0]


def test_the_depths_empty_bottom_rows_are_blind_zone_but_only_where_there_is_no_depth():
    from s2p2_edge.safety import SeenConfig, bottom_band_rows

    frame = flat_ground()
    assert bottom_band_rows(frame.depth) == 0
    rows = 7  # 3.1 % of 224, as a registered D415 stream lacks
    banded = replace(frame, depth=np.concatenate([frame.depth[:-rows], np.zeros((rows, frame.width), np.float32)]))
    assert bottom_band_rows(banded.depth) == rows
    deep = build_safety_map(banded, MOUNT)
    assert deep.blind_m > build_safety_map(frame, MOUNT).blind_m + 0.02  # 7 rows: about 4 cm of ground
    assert check_path(deep, straight(4.0)) == (True, "")
    # an empty band taller than a D415's is not blind zone beyond the cap: the rows above it are unseen
    tall = replace(frame, depth=np.concatenate([frame.depth[:-30], np.zeros((30, frame.width), np.float32)]))
    assert bottom_band_rows(tall.depth) == int(SeenConfig().depth_bottom_band * frame.height)
    assert not check_path(build_safety_map(tall, MOUNT), straight(4.0))[0]


D415_MOUNT = Extrinsics(height=0.52, pitch=math.radians(10.0))
D415_INTR = Intrinsics.from_fov(320, 180, math.radians(69.0))  # a D415's 16:9 colour view at processing width


def _side_banded(frame, top, cols=16):
    """``frame`` without depth in its ``cols`` leftmost and rightmost columns from row ``top`` down (5 % of 320
    each: a D415's depth registered to its colour image lacks 5-9 % there on the real frames)."""
    depth = frame.depth.copy()
    depth[top:, :cols] = 0
    depth[top:, -cols:] = 0
    return replace(frame, depth=depth)


def _detour(y, x_turn=0.9):
    from s2p2_edge.ppg.path import resample_path

    return resample_path(np.array([[0.0, 0.0], [x_turn, y], [3.5, y]]))


def test_the_depths_empty_side_columns_are_blind_zone_where_the_blind_zone_reaches():
    from s2p2_edge.safety import SeenConfig, ground_row, side_band_cols

    frame = flat_ground(D415_MOUNT, D415_INTR)
    whole = build_safety_map(frame, D415_MOUNT)
    top = ground_row(D415_INTR, D415_MOUNT, whole.blind_m)
    banded = _side_banded(frame, top - 10)
    assert side_band_cols(frame.depth, top, 0) == (0, 0)
    assert side_band_cols(banded.depth, top, 0) == (16, 16)
    with_band = build_safety_map(banded, D415_MOUNT)
    without = build_safety_map(banded, D415_MOUNT, seen_config=SeenConfig(depth_side_band=0.0))
    # paths that turn aside 1 m ahead (round an obstacle 2 m ahead) pass on the whole floor and with the band;
    # read as ground the camera looked at and did not see, the band closed the blind zone's corridor
    for y in (0.5, -0.5, 0.6):
        for x_turn in (0.9, 1.2):
            path = _detour(y, x_turn)
            assert check_path(whole, path)[0]
            assert check_path(with_band, path) == (True, "")
            ok, reason = check_path(without, path)
            assert not ok and "did not see" in reason, reason
    # beyond the blind zone's reach the band is not assumed: the cells there stay unseen
    beyond = whole.grid.all_centres()[..., 0] > whole.blind_m
    assert not (with_band.blind & beyond).any()
    assert (with_band.seen & beyond).sum() < (whole.seen & beyond).sum()


def test_an_obstacle_the_side_band_shows_still_blocks_and_the_band_is_capped():
    from s2p2_edge.safety import SeenConfig, ground_row, side_band_cols

    frame = flat_ground(D415_MOUNT, D415_INTR)
    top = ground_row(D415_INTR, D415_MOUNT, build_safety_map(frame, D415_MOUNT).blind_m)
    banded = _side_banded(frame, top - 10)
    # a few of the band's pixels see something standing 1 m ahead on the left: the band is still a band, and
    # what it shows is an obstacle
    patch = (slice(top + 5, top + 25), slice(2, 12))
    depth, label = banded.depth.copy(), banded.label.copy()
    depth[patch] = 0.8 * frame.depth[patch]
    label[patch] = LABEL_OBSTACLE
    seen_object = replace(banded, depth=depth, label=label)
    assert side_band_cols(seen_object.depth, top, 0) == (16, 16)
    safety = build_safety_map(seen_object, D415_MOUNT)
    ok, reason = check_path(safety, _detour(0.5))
    assert not ok and "obstacle" in reason, reason
    assert check_path(safety, _detour(-0.5)) == (True, "")
    # an empty region wider than a D415's band counts only up to the cap; the rest is ground not seen
    wide = frame.depth.copy()
    wide[:, : int(0.3 * frame.width)] = 0
    cap = int(SeenConfig().depth_side_band * frame.width)
    assert side_band_cols(wide, top, 0) == (cap, 0)


def test_the_label_margin_keeps_planned_paths_inside_the_traversable_cells():
    safety = build_safety_map(flat_ground(), MOUNT)
    plain, inner = safety.planning_costmap(), safety.planning_costmap(0.2)
    centres = safety.grid.all_centres()
    beyond = centres[..., 0] > safety.blind_m
    assert (inner.cells == 0).sum() < (plain.cells == 0).sum()
    assert not ((inner.cells == 0) & ~(plain.cells == 0)).any()
    # beyond the blind zone, every margin cell lies 0.2 m inside the traversable area
    dist = cv2.distanceTransform(np.pad(safety.traversable.astype(np.uint8), 1), cv2.DIST_L2, 5)[1:-1, 1:-1]
    assert (dist[(inner.cells == 0) & beyond] * safety.grid.resolution >= 0.2 - 1e-6).all()


def test_safe_labels_are_paths_the_check_accepts():
    from s2p2_edge.geometry import projected_to_body
    from s2p2_edge.ppg.pipeline import PPGConfig, run_ppg
    from s2p2_edge.sources.synthetic import SyntheticConfig, SyntheticSource

    checked = 0
    with SyntheticSource(SyntheticConfig(seed=12, frames_per_scene=1)) as source:
        for k in range(4):
            result = run_ppg(source.frame_at(k), PPGConfig(width=192, height=128, safe_labels=True, goals_per_frame=4))
            safety = build_safety_map(replace(result.frame, label=result.label), result.extrinsics)
            for sample in result.samples:
                if sample.ok:
                    assert check_path(safety, projected_to_body(sample.nodes))[0]
                    checked += 1
                else:
                    assert sample.reason
    assert checked >= 4


def test_on_a_real_d415_frame_the_guarded_path_passes_beside_an_object_2_m_ahead(gmrpd):
    """The first real frame (a bottle 2 m straight ahead on open paving), segmented from depth as a camera is,
    and a planner that drives straight at the bottle: the fallback's path goes past the bottle, which it could
    not while the depth's empty side columns counted as ground the camera looked at and did not see (it
    stopped 1.25 m ahead, short of the bottle)."""
    from s2p2_edge.planner import frame_mounting
    from s2p2_edge.safety import SeenConfig

    with make_source(f"dir:{gmrpd}") as src:
        frame = replace(src.read(), label=None)
    mount = frame_mounting(frame)
    planner = Fixed(straight(4.0))
    guard = GuardedPlanner(planner, ClassicalPlanner("astar"), overlap=False)
    try:
        ends = []
        for config in (SeenConfig(), SeenConfig(depth_side_band=0.0)):
            safety = build_safety_map(frame, mount, seen_config=config)
            goal = Pose2D(4.0, 0.0, 0.0)
            plan = guard.check(frame, goal, mount, safety, planner.plan_mounted(frame, goal, mount))
            assert plan.valid and plan.source == "fallback", plan.reason
            assert check_path(safety, plan.path.points)[0]
            ends.append(float(plan.path.points[-1, 0]))
    finally:
        guard.close()
    assert ends[0] > 2.3 and ends[1] < 1.5, ends  # past the bottle (2.0-2.4 m ahead) / short of it
