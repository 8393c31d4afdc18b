"""serve's route mode on loopback zenoh: a world goal, odometry published by the test, intermediate goals."""

import math
import signal
import time

import numpy as np
import pytest

zenoh = pytest.importorskip("zenoh")

from zenoh_peer import serve  # noqa: E402

from s2p2_edge.geometry import Extrinsics, Pose2D  # noqa: E402
from s2p2_edge.nav.navigator import Navigator  # noqa: E402
from s2p2_edge.sources.synthetic import SyntheticConfig  # noqa: E402


def _route_of(status):
    return [s["route"] for s in status if "route" in s]


def test_straight_route_goals_follow_algorithm_2():
    """Without a map the global path is the line: with r = 10 m, a 25 m route has goals at 10, 20 and 25 m."""
    intr = SyntheticConfig().intrinsics()
    mount = Extrinsics(height=0.5, pitch=math.radians(10.0))
    route = Navigator(range_m=10.0).plan(Pose2D(0, 0, 0), Pose2D(25, 0, 0), intr, mount)
    xs = [round(g.x, 2) for g in route.goals]
    assert xs[-1] == 25 and len(xs) == 3 and all(0 < b - a <= 10.0 + 1e-9 for a, b in zip([0] + xs, xs))


def test_route_mode_follows_intermediate_goals_with_odometry(controller):
    proc = serve(
        controller.port,
        "--camera",
        "synthetic:3",
        "--frames",
        3000,
        "--realtime",
        "--fps",
        10,
        "--model",
        "astar",
        "--goal-world",
        "25,0,0",
        "--odom-timeout",
        "1.0",
    )
    c = controller
    try:
        # no odometry yet: every frame's path is invalid and says why
        assert c.wait_for(lambda: any("odometry stale" in m.reason for _, m in c.paths), 60)
        c.send_odom(0.0, 0.0, 0.0)
        positions = [(0.0, 0.0), (9.8, 0.0), (19.8, 0.1), (24.8, 0.0)]
        seen = []
        for k, (x, y) in enumerate(positions[:-1]):

            def current_goal_is(index, x=x, y=y):
                c.send_odom(x, y, 0.0)
                routes = _route_of(c.status)
                return bool(routes) and routes[-1]["goal_index"] == index

            assert c.wait_for(lambda k=k: current_goal_is(k), 30), (k, _route_of(c.status)[-3:], c.notes())
            route = _route_of(c.status)[-1]
            assert route["goals"] == 3
            gx, gy, _ = route["goal_world"]
            seen.append((gx, gy))
            # the path messages carry the goal in the robot's projected body frame
            want = (gx - x, gy - y)
            assert c.wait_for(
                lambda x=x, y=y, want=want: (
                    c.send_odom(x, y, 0.0),
                    any(np.allclose(m.goal[:2], want, atol=0.05) for _, m in list(c.paths)[-5:]),
                )[1],
                20,
            )
        assert [round(g[0]) for g in seen] == [10, 20, 25]
        x, y = positions[-1]
        assert c.wait_for(lambda: (c.send_odom(x, y, 0.0), "goal reached" in c.notes())[1], 30)
        assert any(not m.valid and m.reason == "goal reached" for _, m in c.paths)
    finally:
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=20)
    assert proc.returncode == 0, err


def test_world_goals_over_zenoh_need_odometry(controller):
    proc = serve(
        controller.port, "--camera", "synthetic:3", "--frames", 3000, "--realtime", "--fps", 10, "--model", "astar"
    )
    c = controller
    try:
        assert c.wait_for(lambda: any(s["state"] == "no goal" for s in c.status), 60)
        c.send_goal(b'{"x": 6, "y": 1, "theta": 0, "frame": "world"}')
        assert c.wait_for(lambda: "needs the robot's pose" in c.notes(), 20)
        c.send_odom(1.0, 1.0, 0.0)
        c.session.put("s2p2/testchair/odom", b'{"x": 1, "y": "north"}')
        assert c.wait_for(lambda: "odometry rejected" in c.notes(), 20)
        c.send_goal(b'{"x": 6, "y": 1, "theta": 0, "frame": "world"}')
        assert c.wait_for(
            lambda: (
                c.send_odom(1.0, 1.0, 0.0),
                any(m.goal[:2] == pytest.approx((5.0, 0.0), abs=1e-3) for _, m in c.paths),
            )[1],
            30,
        ), c.notes()
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=20)
    assert proc.returncode == 0


def test_a_route_that_cannot_be_planned_is_reported(controller, tmp_path):
    """A ROS map whose goal lies in an obstacle: status says so and serve keeps running without a goal."""
    from s2p2_edge.geometry import FREE, OCCUPIED, GridSpec
    from s2p2_edge.nav.maps import OccupancyMap, save_ros_map

    grid = GridSpec(x_min=-2.0, y_min=-5.0, rows=200, cols=100, resolution=0.1)
    cells = np.full(grid.shape, FREE, np.int8)
    cells[120:140, 40:60] = OCCUPIED  # a block around (11, 0)
    yaml_path, _ = save_ros_map(OccupancyMap(grid, cells), tmp_path / "map.yaml")
    proc = serve(
        controller.port,
        "--camera",
        "synthetic:3",
        "--frames",
        3000,
        "--realtime",
        "--fps",
        10,
        "--model",
        "astar",
        "--map",
        yaml_path,
        "--global-planner",
        "astar",
    )
    c = controller
    try:
        assert c.wait_for(lambda: any(s["state"] == "no goal" for s in c.status), 60)
        for _ in range(5):  # odometry first: a world goal without it is rejected
            c.send_odom(0.0, 0.0, 0.0)
            time.sleep(0.1)
        c.send_goal(b'{"x": 11.0, "y": 0.0, "theta": 0, "frame": "world"}')
        assert c.wait_for(lambda: (c.send_odom(0.0, 0.0, 0.0), "route failed" in c.notes())[1], 30), c.notes()
        assert "obstacle" in c.notes()
        c.send_goal(b'{"x": 6.0, "y": 2.0, "theta": 0, "frame": "world"}')  # a reachable one: planned
        assert c.wait_for(lambda: (c.send_odom(0.0, 0.0, 0.0), "route planned" in c.notes())[1], 30), c.notes()
        assert c.wait_for(
            lambda: (c.send_odom(0.0, 0.0, 0.0), any(m.valid and m.goal[0] > 0 for _, m in list(c.paths)[-5:]))[1], 30
        )
    finally:
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=20)
    assert proc.returncode == 0, err
