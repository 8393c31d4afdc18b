"""Algorithm 2 (intermediate goal poses), camera visibility and the route follower."""

import math
import re
import threading
import time
import tracemalloc

import numpy as np
import pytest

from s2p2_edge.errors import UsageError
from s2p2_edge.geometry import Extrinsics, Intrinsics, Pose2D, ground_under_pixels
from s2p2_edge.nav import (
    GlobalPlanner,
    OccupancyMap,
    RouteFollower,
    Visibility,
    densify,
    intermediate_goals,
    plan_route,
)
from s2p2_edge.nav.navigator import GoalTooFar, InvalidPose, Navigator, RouteError, RouteTooLong
from s2p2_edge.nav.route import path_headings
from s2p2_edge.world import make_scene

INTRINSICS = Intrinsics.from_fov(320, 224, math.radians(69))  # the paper's 320 x 224 input
MOUNT = Extrinsics(height=0.5, pitch=math.radians(10.0))
R = 10.0
VIS = Visibility(INTRINSICS, MOUNT, range_m=R)


def chain_distances(start, goals):
    poses = [start] + list(goals)
    return [math.hypot(b.x - a.x, b.y - a.y) for a, b in zip(poses[:-1], poses[1:])]


# --------------------------------------------------------------------------- visibility


def test_visibility_of_ground_points():
    robot = Pose2D(0.0, 0.0, 0.0)
    assert VIS((4.0, 0.0), robot)
    assert not VIS((-4.0, 0.0), robot)  # behind the camera
    assert not VIS((0.3, 0.0), robot)  # the blind zone below the image
    assert not VIS((1.0, 3.0), robot)  # beside the field of view
    assert not VIS((12.0, 0.0), robot)  # beyond the range ...
    assert Visibility(INTRINSICS, MOUNT, range_m=20.0)((12.0, 0.0), robot)  # ... though in the image
    # the nearest ground the image sees, from geometry: the blind zone's edge straight ahead
    ground, depth = ground_under_pixels(INTRINSICS, MOUNT)
    nearest = float(ground[-1, INTRINSICS.width // 2, 0])
    assert VIS((nearest + 0.02, 0.0), robot) and not VIS((nearest - 0.02, 0.0), robot)
    # the robot's pose matters: facing +y from (5, 5)
    turned = Pose2D(5.0, 5.0, math.pi / 2)
    assert VIS((5.0, 9.0), turned) and not VIS((9.0, 5.0), turned)
    np.testing.assert_array_equal(
        VIS.visible_many(np.array([[5.0, 9.0], [9.0, 5.0], [5.0, 5.2]]), turned), [True, False, False]
    )


# --------------------------------------------------------------------------- densify


def test_densify_keeps_vertices_and_bounds_the_gaps():
    pts = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 0.0], [1.0, 0.3], [4.0, 4.3]])
    dense = densify(pts, spacing=0.25)
    gaps = np.hypot(*np.diff(dense, axis=0).T)
    assert gaps.max() <= 0.25 + 1e-12
    idx = [int(np.flatnonzero(np.all(dense == p, axis=1))[0]) for p in pts]
    assert idx == sorted(idx) and idx[0] == 0 and np.array_equal(dense[-1], pts[-1])
    np.testing.assert_array_equal(dense[:5], [[0, 0], [0.25, 0], [0.5, 0], [0.75, 0], [1, 0]])
    assert len(densify(np.array([[1.0, 2.0]]))) == 1
    with pytest.raises(UsageError):
        densify(pts, spacing=0.0)
    with pytest.raises(UsageError):
        densify(np.zeros((3, 3)))


# --------------------------------------------------------------------------- Algorithm 2


def test_algorithm2_exactly_on_a_toy_visibility():
    """Hand-traced runs of Algorithm 2 on a 1 m-spaced line x = 0..7 (p_1..p_6 = 1..6, p_g = 7)."""
    path = np.stack([np.arange(8.0), np.zeros(8)], axis=1)
    start, goal = Pose2D(0.0, 0.0, 0.0), Pose2D(7.0, 0.0, 0.3)

    def xs(goals):
        return [g.x for g in goals]

    calls = []

    def within_2_5(point, cur):  # "visible": up to 2.5 m ahead of cur
        calls.append(cur)
        return 0.0 < point[0] - cur.x <= 2.5

    assert xs(intermediate_goals(path, start, goal, within_2_5, range_m=100.0)) == [2.0, 4.0, 6.0, 7.0]
    assert all(c.theta == 0.0 for c in calls)  # cur carries a heading: the start's, then along the path
    never = lambda point, cur: False  # noqa: E731
    assert xs(intermediate_goals(path, start, goal, never, range_m=2.5)) == [2.0, 4.0, 6.0, 7.0]
    assert xs(intermediate_goals(path, start, goal, never, range_m=100.0)) == [7.0]
    always = lambda point, cur: True  # noqa: E731  (never "leaves the view")
    assert xs(intermediate_goals(path, start, goal, always, range_m=100.0)) == [7.0]
    short = lambda point, cur: math.hypot(point[0] - cur.x, point[1] - cur.y) <= 1.5  # noqa: E731
    assert xs(intermediate_goals(path, start, goal, short, range_m=100.0)) == [1, 2, 3, 4, 5, 6, 7]
    assert intermediate_goals(path, start, goal, never, range_m=100.0)[-1] is goal  # keeps goal.theta


def test_a_straight_route_shorter_than_r_gives_only_the_goal():
    start, goal = Pose2D(0.0, 0.0, 0.0), Pose2D(8.0, 0.0, 0.0)
    goals = plan_route(np.array([[0.0, 0.0], [8.0, 0.0]]), start, goal, VIS, range_m=R)
    assert goals == [goal]


def test_a_route_longer_than_r_gets_goals_within_r_of_each_other():
    start, goal = Pose2D(0.0, 0.0, 0.0), Pose2D(25.0, 0.0, 0.4)
    sparse = np.array([[0.0, 0.0], [25.0, 0.0]])  # a PRM-like path: one long edge
    assert intermediate_goals(sparse, start, goal, VIS, R) == [goal]  # why the caller densifies
    goals = plan_route(sparse, start, goal, VIS, range_m=R)
    assert len(goals) >= 3 and goals[-1] == goal
    assert max(chain_distances(start, goals)) <= R + 1e-9
    assert all(g.theta == 0.0 for g in goals[:-1]) and goals[-1].theta == 0.4
    assert all(VIS((g.x, g.y), prev) for prev, g in zip([start] + goals[:-2], goals[:-1]))


def test_an_l_shaped_route_gets_a_goal_where_it_leaves_the_view():
    start, goal = Pose2D(0.0, 0.0, 0.0), Pose2D(6.0, 6.0, math.pi / 2)
    corner = np.array([[0.0, 0.0], [6.0, 0.0], [6.0, 6.0]])
    assert not VIS((6.0, 6.0), start)  # the goal lies outside the field of view
    dense = densify(corner, 0.25)
    goals = intermediate_goals(dense, start, goal, VIS, R)
    assert len(goals) >= 2 and goals[-1] == goal
    first = goals[0]
    # on the second leg, past the corner, at the last path point the start pose sees
    assert first.x == 6.0 and 0.0 < first.y < 6.0
    k = int(np.flatnonzero(np.all(dense == (first.x, first.y), axis=1))[0])
    assert VIS(dense[k], start) and not VIS(dense[k + 1], start)
    assert all(VIS(dense[j], start) for j in range(k - 4, k + 1))  # the view was on the route until there
    assert first.theta == pytest.approx(math.pi / 2)  # facing along the second leg
    prev = start
    for g in goals:
        assert g is goal or VIS((g.x, g.y), prev)
        prev = g
    assert max(chain_distances(start, goals)) <= R


def test_headings_follow_the_path():
    pts = np.array([[0.0, 0.0], [3.0, 3.0], [3.0, 3.0], [0.0, 6.0]])
    np.testing.assert_allclose(
        path_headings(pts, 1.0), [math.pi / 4, 3 * math.pi / 4, 3 * math.pi / 4, 3 * math.pi / 4]
    )
    start, goal = Pose2D(0.0, 0.0, math.pi / 4), Pose2D(0.0, 12.0, 2.0)
    goals = plan_route(np.array([[0.0, 0.0], [6.0, 6.0], [0.0, 12.0]]), start, goal, VIS, R)
    for g in goals[:-1]:
        expected = math.pi / 4 if g.y < 6.0 else 3 * math.pi / 4
        assert g.theta == pytest.approx(expected)
    assert goals[-1] is goal


def test_route_on_a_planned_world_path():
    world = make_scene("corridor", 0)
    m = OccupancyMap.from_world(world)
    rng = np.random.default_rng(3)
    for _ in range(3):
        start, goal = world.sample_free_pose(rng, clearance=0.6), world.sample_free_pose(rng, clearance=0.6)
        path = GlobalPlanner("prm", seed=0).plan(m, start, goal)
        assert path.ok, path.reason
        goals = plan_route(path.points, start, goal, VIS, range_m=R)
        assert goals[-1] is goal and max(chain_distances(start, goals)) <= R + 1e-9


# --------------------------------------------------------------------------- follower


def test_route_follower_advances_skips_and_finishes():
    goals = [Pose2D(2.0, 0.0, 0.0), Pose2D(4.0, 0.0, 0.0), Pose2D(6.0, 0.0, 0.0), Pose2D(8.0, 0.0, 1.0)]
    f = RouteFollower(goals, reach_m=0.5, final_reach_m=0.3)
    s = f.update(Pose2D(0.0, 0.0, 0.0))
    assert (s.index, s.count, s.done) == (0, 4, False) and s.goal_world == goals[0]
    assert s.goal_pb == Pose2D(2.0, 0.0, 0.0) and s.distance_to_goal == pytest.approx(2.0)
    s = f.update(Pose2D(1.6, 0.0, 0.0))  # within 0.5 m of goal 0
    assert s.index == 1 and s.goal_world == goals[1]
    s = f.update(Pose2D(2.0, 2.0, math.pi / 2))  # facing +y: goal 1 at (4, 0) lies behind and to the right
    assert s.index == 1
    assert (s.goal_pb.x, s.goal_pb.y, s.goal_pb.theta) == pytest.approx((-2.0, -2.0, -math.pi / 2))
    s = f.update(Pose2D(5.8, 0.1, 0.0))  # already at goal 2: goal 1 is skipped
    assert s.index == 3 and not s.done
    s = f.update(Pose2D(7.6, 0.0, 0.0))  # 0.4 m: not within final_reach_m
    assert s.index == 3 and not s.done and s.distance_to_goal == pytest.approx(0.4)
    s = f.update(Pose2D(7.8, 0.0, 0.0))
    assert s.done and s.index == 3 and s.goal_world == goals[-1]
    assert f.update(Pose2D(0.0, 0.0, 0.0)).done  # stays done


def test_route_follower_ends_at_the_final_goal_from_anywhere():
    goals = [Pose2D(2.0, 0.0), Pose2D(2.0, 2.0), Pose2D(0.2, 0.0)]
    f = RouteFollower(goals)
    s = f.update(Pose2D(0.0, 0.0))  # the final goal is already within reach
    assert s.done and s.index == 2
    again = RouteFollower(goals)
    assert again.update(Pose2D(1.0, 1.0)).index == 0  # nothing reached: deterministic, no skipping
    with pytest.raises(UsageError):
        RouteFollower([])
    with pytest.raises(UsageError):
        RouteFollower(goals, reach_m=0.0)


# --------------------------------------------------------------------------- the navigator's bounds (issue 12)


def within(seconds, fn, *args):
    """``fn(*args)`` on a thread: (exception or None, result, seconds taken); fails past ``seconds``."""
    box = {}

    def run():
        try:
            box["value"] = fn(*args)
        except BaseException as err:  # noqa: BLE001 - handed to the test
            box["error"] = err

    t0 = time.monotonic()
    worker = threading.Thread(target=run, daemon=True)
    worker.start()
    worker.join(seconds)
    assert not worker.is_alive(), f"{fn.__qualname__}{args[:2]} still running after {seconds} s"
    return box.get("error"), box.get("value"), time.monotonic() - t0


def assert_route_error(nav, start, goal, cls, match, seconds=2.0):
    """Navigator.plan raises ``cls`` (a RouteError), saying ``match``, within ``seconds``."""
    err, route, took = within(seconds + 1.0, nav.plan, start, goal, INTRINSICS, MOUNT)
    assert route is None, f"{goal}: a route of {len(route.goals)} goals"
    assert isinstance(err, cls) and isinstance(err, RouteError), f"{goal}: {err!r}"
    assert re.search(match, str(err)), f"{goal}: {err}"
    assert err.code == cls.code and len(str(err)) < 400
    assert took < seconds, f"{goal}: {took:.2f} s"
    return err


NAN, INF = float("nan"), float("inf")


@pytest.mark.parametrize(
    "goal,cls,match",
    [
        (Pose2D(1e300, 0.0), GoalTooFar, r"1e\+300.*farther than the 200 m"),
        (Pose2D(-1e300, 1e300), GoalTooFar, r"max_distance_m"),
        (Pose2D(1e12, 0.0), GoalTooFar, r"1e\+12 m from the robot"),
        (Pose2D(0.0, 1e5), GoalTooFar, r"100000.0 m from the robot"),
        (Pose2D(200.5, 0.0), GoalTooFar, r"200.5 m"),
        (Pose2D(NAN, 0.0), InvalidPose, r"finite.*nan"),
        (Pose2D(5.0, 0.0, NAN), InvalidPose, r"finite"),
        (Pose2D(INF, 0.0), InvalidPose, r"finite.*inf"),
        (Pose2D(10**400, 0.0), InvalidPose, r"finite"),
        ((5.0, 0.0), InvalidPose, r"must be a Pose2D"),
    ],
)
def test_navigator_refuses_bad_goals_without_a_map(goal, cls, match):
    assert_route_error(Navigator(), Pose2D(0.0, 0.0, 0.0), goal, cls, match)


def test_navigator_refuses_a_bad_start_and_caps_the_route_length():
    assert_route_error(Navigator(), Pose2D(NAN, 0.0), Pose2D(5.0, 0.0), InvalidPose, r"the start is \(nan")
    assert_route_error(Navigator(), Pose2D(-1e308, 0.0), Pose2D(1e308, 0.0), GoalTooFar, r"inf m")
    unbounded = Navigator(max_distance_m=math.inf)  # no distance bound: the point cap still holds
    for goal in (Pose2D(1e300, 0.0), Pose2D(1e12, 1e12), Pose2D(0.0, 1e5)):
        assert_route_error(unbounded, Pose2D(0.0, 0.0), goal, RouteTooLong, r"more than max_route_points=8000")
    short = Navigator(max_distance_m=math.inf, max_route_points=100)
    assert_route_error(short, Pose2D(0.0, 0.0), Pose2D(30.0, 0.0), RouteTooLong, r"121 points")
    route = short.plan(Pose2D(0.0, 0.0), Pose2D(24.0, 0.0), INTRINSICS, MOUNT)  # 97 points
    assert route.goals[-1] == Pose2D(24.0, 0.0)
    for bad in (
        dict(max_distance_m=0.0),
        dict(max_distance_m=NAN),
        dict(max_route_points=1),
        dict(max_route_points=2.5),
        dict(spacing=0.0),
        dict(range_m=INF),
    ):
        with pytest.raises(UsageError):
            Navigator(**bad)
    with pytest.raises(UsageError, match="OccupancyMap"):
        Navigator(np.zeros((3, 3)))


def test_navigator_plans_near_the_distance_bound_in_time():
    nav = Navigator(max_distance_m=200.0)
    err, route, took = within(3.0, nav.plan, Pose2D(0.0, 0.0, 0.0), Pose2D(199.0, 0.0, 0.0), INTRINSICS, MOUNT)
    assert err is None and route.goals[-1] == Pose2D(199.0, 0.0, 0.0) and took < 2.0
    assert max(chain_distances(Pose2D(0.0, 0.0), route.goals)) <= R + 1e-9


def test_an_unexpected_failure_becomes_a_route_error(monkeypatch):
    import s2p2_edge.nav.navigator as navigator

    def boom(*args, **kwargs):
        raise MemoryError("Unable to allocate 29.1 TiB")

    monkeypatch.setattr(navigator, "plan_route", boom)
    err = assert_route_error(Navigator(), Pose2D(0.0, 0.0), Pose2D(5.0, 0.0), RouteError, r"internal error.*29.1 TiB")
    assert type(err) is RouteError and err.code == "internal" and isinstance(err.__cause__, MemoryError)


def test_far_goals_in_a_row_do_not_grow_memory():
    """Issue 12: five goals 100 km away grew serve from 169 to 333 MB; now each is refused up front."""
    nav, unbounded = Navigator(), Navigator(max_distance_m=math.inf)
    start = Pose2D(0.0, 0.0)
    goals = [Pose2D(1e5, 0.0), Pose2D(0.0, -1e5), Pose2D(1e12, 3.0), Pose2D(1e300, 0.0), Pose2D(7e4, 7e4)]
    for n in (nav, unbounded):  # warm up (imports, caches)
        within(3.0, n.plan, start, goals[0], INTRINSICS, MOUNT)
    tracemalloc.start()
    try:
        before = tracemalloc.get_traced_memory()[0]
        t0 = time.monotonic()
        for _ in range(20):
            for goal in goals:
                for n in (nav, unbounded):
                    err, route, _ = within(3.0, n.plan, start, goal, INTRINSICS, MOUNT)
                    assert isinstance(err, (GoalTooFar, RouteTooLong)), repr(err)
        current, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert time.monotonic() - t0 < 5.0
    assert current - before < 256 * 1024, f"grew {(current - before) / 1024:.0f} KiB over 200 far goals"
    assert peak - before < 2 * 1024 * 1024, f"peak {(peak - before) / 1024:.0f} KiB above the start"
