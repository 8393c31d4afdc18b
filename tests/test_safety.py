"""The guarded planner: a path through an obstacle never goes out as valid; the fallback replaces it."""

import numpy as np
import pytest

from s2p2_edge.decode import DecodedPath
from s2p2_edge.geometry import FREE, OCCUPIED, GridSpec, Pose2D
from s2p2_edge.planner import ClassicalPlanner, PathPlanner
from s2p2_edge.ppg.costmap import Costmap
from s2p2_edge.safety import SAFETY_COSTMAP, GuardedPlanner, SafetyMap, build_safety_map, check_path
from s2p2_edge.sources import make_source


class Fixed(PathPlanner):
    """Always the same 25 nodes, whatever the frame shows."""

    name = "fixed"

    def __init__(self, points):
        super().__init__()
        self.points = np.asarray(points, dtype=np.float32)

    def plan_mounted(self, frame, goal, mount, timings=None):
        return DecodedPath(self.points, True, "")


def _line(x_end, y=0.0):
    xs = np.linspace(0.2, x_end, 25)
    return np.stack([xs, np.full(25, y), np.zeros(25)], axis=1)


def test_check_path_sees_a_wall_between_nodes():
    grid = GridSpec.ahead()
    cells = np.full(grid.shape, FREE, np.int8)
    rows, _ = grid.to_cells(np.array([[3.0, 0.0]]))
    cells[rows[0], :] = OCCUPIED  # a wall across at x = 3 m
    costmap = SafetyMap.from_costmap(Costmap(grid, cells))
    assert check_path(costmap, _line(2.3)[:, :2]) == (True, "")
    # Stopping 0.5 m from the wall keeps the reference point out of it, but not the chair's front end.
    ok, why = check_path(costmap, _line(2.5)[:, :2])
    assert not ok and "body" in why and "obstacle" in why, why
    ok, why = check_path(costmap, np.array([[2.0, 0.0], [4.0, 0.0]]))  # the wall lies between two nodes
    assert not ok and "segment 2" in why
    assert not check_path(costmap, np.array([[np.nan, 0.0]]))[0]


@pytest.fixture(scope="module")
def frame_and_blocked_path():
    """A synthetic frame and a straight path through the nearest obstacle it sees."""
    with make_source("synthetic:3") as src:
        for _ in range(40):
            frame = src.read()
            costmap = build_safety_map(frame, frame.extrinsics, SAFETY_COSTMAP)
            occ = np.argwhere(costmap.cells == OCCUPIED)
            if len(occ):
                centres = costmap.grid.cell_centres(occ[:, 0], occ[:, 1])
                ahead = centres[(centres[:, 0] > 1.5) & (np.abs(centres[:, 1]) < 3.0)]
                if len(ahead):
                    target = ahead[np.argmin(np.hypot(ahead[:, 0], ahead[:, 1]))]
                    xs = np.linspace(0.1, 1.0, 25)[:, None] * (target * 1.2)[None, :]
                    return frame, np.hstack([xs, np.zeros((25, 1))]), Pose2D(float(target[0]), float(target[1]))
    pytest.fail("no synthetic frame with an obstacle ahead")


@pytest.mark.parametrize("overlap", [True, False])
def test_a_path_through_an_obstacle_is_rejected_and_replaced(frame_and_blocked_path, overlap):
    frame, through, goal = frame_and_blocked_path
    blocked = GuardedPlanner(Fixed(through), None, overlap=overlap)
    try:
        plan = blocked.plan(frame, goal)
    finally:
        blocked.close()
    assert not plan.valid and plan.reason.startswith("path rejected: segment")
    assert plan.code == "unsafe"  # typed: the planner had a path, and it failed the check
    assert {"calibration", "safety_costmap", "safety_check"} <= set(plan.timings)

    guarded = GuardedPlanner(Fixed(through), ClassicalPlanner("astar"), overlap=overlap)
    try:
        plan = guarded.plan(frame, goal)
    finally:
        guarded.close()
    if plan.valid:  # A* found a way round: it is what goes out, and it passes the same check
        assert "fallback astar" in plan.reason
        assert plan.code in ("fallback", "goal_moved", "shortened") and plan.code.valid
        costmap = build_safety_map(frame, frame.extrinsics)
        assert check_path(costmap, plan.path.points)[0]
        assert not np.allclose(plan.path.points, through)
    else:
        assert "fallback astar:" in plan.reason and plan.code == "unsafe"
