"""The safety check's short memory: an obstacle seen in front of the chair is not forgotten when it falls into
the blind zone; what the camera sees now wins where it sees; old or far-driven memories are dropped.

Frames are ray-cast (test_depth_segmentation.cast) and segmented from depth, as a camera's are.
"""

import math

import numpy as np
import pytest

from s2p2_edge.errors import UsageError
from s2p2_edge.geometry import GridSpec, Pose2D
from s2p2_edge.memory import GroundMemory, MemoryConfig
from s2p2_edge.planner import ClassicalPlanner, PathPlanner
from s2p2_edge.safety import GuardedPlanner, build_safety_map, check_path
from test_depth_segmentation import MOUNT, cast, frame_of

BOX_W = (1.4, 1.65, -0.4, 0.4, 0.10)  # a low box in the world, 1.4 m ahead of the start


def frame_at(x: float, t: float, box=BOX_W):
    """The camera's frame with the robot at (x, 0) facing +x, at time t (s)."""
    boxes = [] if box is None else [(box[0] - x, box[1] - x, box[2], box[3], box[4])]
    depth, _ = cast(boxes, seed=int(x * 100))
    f = frame_of(depth)
    f.timestamp_ns = int(t * 1e9)
    return f


class Straight(PathPlanner):
    """A planner that always drives straight ahead 3 m."""

    name = "straight"

    def plan_mounted(self, frame, goal, mount, timings=None):
        from s2p2_edge.decode import DecodedPath

        return DecodedPath(
            np.stack([np.linspace(0.12, 3.0, 25), np.zeros(25), np.zeros(25)], axis=1).astype(np.float32), True
        )


def crosses_box(points, x_robot):
    pts = np.vstack([[0.0, 0.0], points[:, :2]])
    dense = np.concatenate([np.linspace(a, b, 20) for a, b in zip(pts[:-1], pts[1:])])
    lo, hi = BOX_W[0] - x_robot - 0.55, BOX_W[1] - x_robot + 0.55  # the body's half length either side
    return bool(np.any((dense[:, 0] > lo) & (dense[:, 0] < hi) & (np.abs(dense[:, 1]) < BOX_W[3] + 0.3)))


def test_the_box_is_out_of_view_once_the_chair_is_close_and_a_frame_alone_does_not_see_it():
    near = frame_at(1.0, 1.0)
    safety = build_safety_map(near, MOUNT)
    ok, why = check_path(safety, Straight().plan_mounted(near, None, MOUNT).points)
    # the blind-zone assumption: without a memory the path straight over the box passes (what memory fixes)
    assert ok, why


def test_an_obstacle_seen_before_is_remembered_in_the_blind_zone():
    guard = GuardedPlanner(Straight(), None, overlap=False, memory=GroundMemory())
    first = guard.plan(frame_at(0.0, 0.0), Pose2D(3.0, 0.0), odom=Pose2D(0.0, 0.0, 0.0))
    assert not first.valid or not crosses_box(first.path.points, 0.0)  # it sees the box now
    second = guard.plan(frame_at(1.0, 1.0), Pose2D(3.0, 0.0), odom=Pose2D(1.0, 0.0, 0.0))
    assert not second.valid or not crosses_box(second.path.points, 1.0), second.reason
    assert "obstacle" in second.reason
    # without odometry (or without a memory) the same frame is judged alone
    alone = GuardedPlanner(Straight(), None, overlap=False, memory=GroundMemory())
    assert alone.plan(frame_at(1.0, 1.0), Pose2D(3.0, 0.0)).valid


def test_a_rotated_pose_carries_the_memory_into_the_present_frame():
    memory = GroundMemory()
    grid = GridSpec.ahead()
    seen = np.zeros(grid.shape, bool)
    memory.remember(0.0, Pose2D(0.0, 0.0, 0.0), grid, seen, np.array([[2.0, 0.0]]))
    # the robot 1 m further on, turned 90 deg left: the point is now 1 m ahead... to its right
    got = memory.recall(0.5, Pose2D(1.0, 0.0, math.pi / 2), grid)
    assert got.frames == 1 and got.obstacle_xy.shape == (1, 2)
    assert np.allclose(got.obstacle_xy, [[0.0, -1.0]], atol=1e-9)


def test_what_the_camera_sees_now_wins_where_it_sees():
    guard = GuardedPlanner(ClassicalPlanner("astar"), ClassicalPlanner("astar"), overlap=False, memory=GroundMemory())
    guard.plan(frame_at(0.0, 0.0), Pose2D(3.0, 0.0), odom=Pose2D(0.0, 0.0, 0.0))
    # the box was taken away: from 0.3 m back the camera sees its place free, and the path goes straight through
    gone = guard.plan(frame_at(0.3, 0.5, box=None), Pose2D(3.0, 0.0), odom=Pose2D(0.3, 0.0, 0.0))
    assert gone.valid and gone.source == "planner" and crosses_box(gone.path.points, 0.3), gone.reason


@pytest.mark.parametrize(
    "later,travel,obstacle,ground",
    [(1.0, 0.0, True, True), (3.5, 0.0, True, False), (31.0, 0.0, False, False), (1.0, 5.0, False, False)],
)
def test_old_or_far_driven_memories_are_forgotten(later, travel, obstacle, ground):
    """Free ground is forgotten after 3 s, obstacles here after 30 s, both after 4 m of driving."""
    memory = GroundMemory(MemoryConfig(horizon_s=3.0, obstacle_horizon_s=30.0, max_travel_m=4.0))
    grid = GridSpec.ahead()
    memory.remember(0.0, Pose2D(0.0, 0.0), grid, np.ones(grid.shape, bool), np.array([[1.0, 0.0]]))
    if travel:  # drive away and back (odometry counts the way)
        memory.remember(0.5, Pose2D(travel, 0.0), grid, np.zeros(grid.shape, bool), np.zeros((0, 2)))
    got = memory.recall(later, Pose2D(0.0, 0.0), grid)
    assert (len(got.obstacle_xy) == 1) == obstacle and got.seen.any() == ground


def test_a_chair_standing_still_keeps_what_it_saw_on_the_way():
    memory = GroundMemory(MemoryConfig(max_frames=3))
    grid = GridSpec.ahead()
    memory.remember(0.0, Pose2D(0.0, 0.0), grid, np.zeros(grid.shape, bool), np.array([[2.0, 1.0]]))  # the wall
    for k in range(9):  # then waiting at one spot, a frame every 0.2 s, seeing nothing there
        memory.remember(0.2 * (k + 1), Pose2D(1.0, 0.0), grid, np.zeros(grid.shape, bool), np.zeros((0, 2)))
    got = memory.recall(2.0, Pose2D(1.0, 0.0), grid)
    assert got.obstacle_xy.shape == (1, 2) and np.allclose(got.obstacle_xy, [[1.0, 1.0]])  # still beside the chair


def test_bad_poses_and_times_are_neither_remembered_nor_trusted():
    memory = GroundMemory()
    grid = GridSpec.ahead()
    memory.remember(float("nan"), Pose2D(0.0, 0.0), grid, np.ones(grid.shape, bool), np.array([[1.0, 0.0]]))
    memory.remember(0.0, Pose2D(float("inf"), 0.0), grid, np.ones(grid.shape, bool), np.array([[1.0, 0.0]]))
    assert memory.recall(0.1, Pose2D(0.0, 0.0), grid).frames == 0
    memory.remember(0.0, Pose2D(0.0, 0.0), grid, np.ones(grid.shape, bool), np.array([[1.0, 0.0]]))
    assert memory.recall(float("nan"), Pose2D(0.0, 0.0), grid).frames == 0
    assert memory.recall(-1.0, Pose2D(0.0, 0.0), grid).frames == 0  # the future is not remembered
    with pytest.raises(UsageError):
        MemoryConfig(horizon_s=-1.0)


def test_a_turn_in_place_is_clear_only_without_an_obstacle_within_the_bodys_reach():
    from s2p2_edge.geometry import FREE, OCCUPIED
    from s2p2_edge.ppg.costmap import Costmap
    from s2p2_edge.safety import SafetyMap

    grid = GridSpec.ahead()
    cells = np.full(grid.shape, FREE, np.int8)
    assert SafetyMap.from_costmap(Costmap(grid, cells.copy())).turn_in_place_clear()
    r, c = grid.to_cells(np.array([[0.2, 0.55]]))  # beside the chair, within its corners' 0.63 m reach
    cells[r, c] = OCCUPIED
    assert not SafetyMap.from_costmap(Costmap(grid, cells)).turn_in_place_clear()


def test_an_obstacle_the_chair_drove_past_blocks_its_turn_in_place():
    """The check's grid reaches 1 m behind the chair, so the memory keeps a box it passed: a turn in place
    that would swing the chair's rear corner into it is no longer assumed clear."""
    box = (1.0, 1.25, 0.35, 0.55, 0.10)  # in the world; the chair stops at x = 1.6 with it behind-left
    guard = GuardedPlanner(Straight(), None, overlap=False, memory=GroundMemory())
    guard.plan(frame_at(0.0, 0.0, box), Pose2D(3.0, 0.0), odom=Pose2D(0.0, 0.0, 0.0))
    assert guard.last_map.costmap.grid.x_min == pytest.approx(-1.0)
    guard.plan(frame_at(1.6, 1.6, box), Pose2D(3.0, 0.0), odom=Pose2D(1.6, 0.0, 0.0))
    assert not guard.last_map.turn_in_place_clear()
    # a path that starts with a turn to the right swings the rear-left corner over the box
    right = np.stack([np.zeros(25), -np.linspace(0.1, 2.0, 25)], axis=1)
    ok, why = check_path(guard.last_map, right)
    assert not ok, why
    # the same frame without the memory: nothing behind the chair is known, the standing area is assumed
    alone = GuardedPlanner(Straight(), None, overlap=False)
    alone.plan(frame_at(1.6, 1.6, box), Pose2D(3.0, 0.0))
    assert alone.last_map.turn_in_place_clear()
