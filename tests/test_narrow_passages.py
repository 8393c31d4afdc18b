"""Doorways, corridors and obstacles close ahead, as serve's guarded planner sees them from a camera (depth
segmentation, no labels): the check tests the chair's real footprint, so what it fits through is passable.

Scenes are ray-cast (test_depth_segmentation.cast): a ground plane and boxes, with the D415's depth noise.
"""

import numpy as np
import pytest

from s2p2_edge.geometry import Pose2D
from s2p2_edge.planner import ClassicalPlanner
from s2p2_edge.safety import GuardedPlanner, build_safety_map, check_path
from test_depth_segmentation import MOUNT, cast, frame_of

WALL = 1.0  # wall height (m)


def plan(boxes, goal):
    depth, _ = cast(boxes)
    frame = frame_of(depth)  # no label: segmented from depth, as a camera is
    guard = GuardedPlanner(ClassicalPlanner("astar"), ClassicalPlanner("astar"), overlap=False)
    try:
        result = guard.plan(frame, goal)
    finally:
        guard.close()
    return frame, result


def crosses(points, x0, x1):
    """The path's y where it crosses x0 <= x <= x1 (the points there)."""
    pts = np.vstack([[0.0, 0.0], points[:, :2]])
    dense = np.concatenate([np.linspace(a, b, 20) for a, b in zip(pts[:-1], pts[1:])])
    return dense[(dense[:, 0] >= x0) & (dense[:, 0] <= x1), 1]


@pytest.mark.parametrize("width", [1.0, 1.2])
def test_a_doorway_one_metre_wide_is_passable(width):
    half = width / 2.0
    boxes = [(2.0, 2.2, half, 3.0, WALL), (2.0, 2.2, -3.0, -half, WALL)]
    frame, result = plan(boxes, Pose2D(4.0, 0.0, 0.0))
    assert result.valid, result.reason
    ys = crosses(result.path.points, 2.0, 2.2)
    assert len(ys) and np.all(np.abs(ys) < half - 0.25), ys  # through the gap, the body inside it
    assert result.path.points[-1, 0] > 2.6  # and on beyond it
    ok, why = check_path(build_safety_map(frame, MOUNT), result.path.points)
    assert ok, why


def test_a_corridor_one_and_a_half_metres_wide_is_passable():
    boxes = [(0.8, 7.0, 0.75, 0.95, WALL), (0.8, 7.0, -0.95, -0.75, WALL)]
    frame, result = plan(boxes, Pose2D(5.0, 0.0, 0.0))
    assert result.valid, result.reason
    assert result.path.points[-1, 0] > 3.5, result.path.points[-1]
    assert np.all(np.abs(result.path.points[:, 1]) < 0.75 - 0.25)


def test_an_obstacle_close_ahead_with_room_beside_it_gives_a_path_that_keeps_off_it():
    """The near field is not sealed: with a box 1.5-1.8 m ahead the chair gets a path toward a goal beyond it.
    Passing the box in one frame needs a turn the grid fallback does not plan for the body (its path is cut
    where the body would come near the box); the next frames, nearer and turned, go on."""
    box = (1.5, 1.8, -0.3, 0.3, 0.4)
    assert body_meets_box(np.array([[0.0, 0.0], [4.0, 0.0]]), box)  # the straight line would hit it
    assert body_meets_box(np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 0.5]]), box)  # and so would a turn at 1 m
    for goal in (Pose2D(3.0, 0.9, 0.0), Pose2D(4.0, 0.0, 0.0)):
        frame, result = plan([box], goal)
        assert result.valid, result.reason
        pts = np.vstack([[0.0, 0.0], result.path.points[:, :2]])
        assert np.hypot(*np.diff(pts, axis=0).T).sum() >= 0.6  # it moves (at least MIN_PREFIX_M)
        assert not body_meets_box(pts, box), pts  # and keeps the body, facing the way it drives, off the box


def body_meets_box(pts, box, length=1.0, width=0.5):
    """Whether the chair's rectangle, facing each straight piece of the path (over at least 0.1 m) at points
    every 2 cm along it, covers any point of the box (x0, x1, y0, y1): the geometry itself, not the check."""
    x0, x1, y0, y1 = box[:4]
    u, v = np.meshgrid(np.linspace(-length / 2, length / 2, 41), np.linspace(-width / 2, width / 2, 21))
    body = np.stack([u.ravel(), v.ravel()], axis=1)
    kept = [pts[0]]
    for p in pts[1:]:
        if np.hypot(*(p - kept[-1])) >= 0.1 or p is pts[-1]:
            kept.append(p)
    for a, b in zip(kept[:-1], kept[1:]):
        heading = np.arctan2(b[1] - a[1], b[0] - a[0])
        c, s = np.cos(heading), np.sin(heading)
        for t in np.linspace(0.0, 1.0, max(2, int(np.hypot(*(b - a)) / 0.02))):
            at = a + t * (b - a) + body @ np.array([[c, s], [-s, c]])
            if ((at[:, 0] >= x0) & (at[:, 0] <= x1) & (at[:, 1] >= y0) & (at[:, 1] <= y1)).any():
                return True
    return False


def test_a_gap_narrower_than_the_chair_is_not_passed():
    boxes = [(2.0, 2.2, 0.3, 3.0, WALL), (2.0, 2.2, -3.0, -0.3, WALL)]  # 0.6 m: the chair is 0.5 m + margins
    frame, result = plan(boxes, Pose2D(4.0, 0.0, 0.0))
    if result.valid:
        assert result.path.points[:, 0].max() < 2.0, result.path.points  # it stops short, never through


def test_the_body_planner_keeps_the_body_clear_along_its_moves():
    """A* for the body: every move's cells are clear for the body heading along it, on the check's own cells."""
    import math

    from s2p2_edge.body_planner import START_FREE_M, coarse_allowed, kernel_pad, plan_for_body
    from s2p2_edge.footprint import footprint_table
    from s2p2_edge.safety import BODY_SUBDIVISION

    depth, _ = cast([(1.5, 1.8, -0.3, 0.3, 0.4)])
    safety = build_safety_map(frame_of(depth), MOUNT)
    grid, fp, fine = safety.grid, safety.footprint, safety.body_grid
    allowed = coarse_allowed(
        safety.body_allowed,
        footprint_table(fp, fine.resolution).pad,
        grid,
        kernel_pad(fp, grid.resolution),
        BODY_SUBDIVISION,
    )
    for goal in (Pose2D(3.0, -1.0), Pose2D(3.0, 0.9), Pose2D(0.7, 0.0)):
        cells, moved, why = plan_for_body(allowed, fp, grid, goal)
        assert cells is not None, why
        table = footprint_table(fp, fine.resolution)
        a, b = cells[1:-1], cells[2:]
        heading = np.arctan2(b[:, 1] - a[:, 1], b[:, 0] - a[:, 0])
        far = np.hypot(a[:, 0], a[:, 1]) > START_FREE_M
        assert table.clear(safety.body_allowed, a[far], heading[far], fine).all()
        assert moved == (goal.x > 2.0)  # beside the box the camera's view is too narrow for the body this frame
    # on open ground it goes straight to the goal
    depth, _ = cast([])
    open_ground = build_safety_map(frame_of(depth), MOUNT)
    allowed = coarse_allowed(
        open_ground.body_allowed,
        footprint_table(fp, fine.resolution).pad,
        grid,
        kernel_pad(fp, grid.resolution),
        BODY_SUBDIVISION,
    )
    cells, moved, _ = plan_for_body(allowed, fp, grid, Pose2D(3.0, 0.0))
    assert not moved and np.abs(cells[:, 1]).max() < 0.1 + 1e-9 and math.isclose(cells[-1, 0], 3.05)
