"""World occupancy maps (ROS map files, the synthetic world) and the global planner on them."""

import math
import re
import threading
import time
import warnings

import cv2
import numpy as np
import pytest

from s2p2_edge.errors import UsageError
from s2p2_edge.geometry import FREE, OCCUPIED, UNKNOWN, Extrinsics, GridSpec, Intrinsics, Pose2D
from s2p2_edge.nav import GlobalPlanner, OccupancyMap, load_map, save_ros_map
from s2p2_edge.nav.global_planner import CODES
from s2p2_edge.nav.navigator import (
    GoalOccupied,
    GoalOffMap,
    GoalTooFar,
    InvalidPose,
    Navigator,
    NoRouteFound,
    PlannerTimedOut,
    RouteError,
    StartBlocked,
    StartOffMap,
)
from s2p2_edge.ppg.path import pad_mask, path_collision_free, segments_free
from s2p2_edge.world import make_scene

RES = 0.1
ORIGIN = (1.0, -2.0)

# A 4-row x 5-column image (row 0 at the top). Values: 0 black, 254 white, 205 ROS's unknown grey.
IMAGE = np.array(
    [
        [0, 254, 254, 254, 254],
        [254, 254, 205, 254, 254],
        [254, 254, 254, 254, 254],
        [254, 254, 254, 254, 100],
    ],
    dtype=np.uint8,
)


def pixel_centre(row, col, height=4):
    """World centre of image pixel (row, col): columns along +x, rows downwards along -y,
    the bottom-left pixel's corner at the origin."""
    return np.array([ORIGIN[0] + (col + 0.5) * RES, ORIGIN[1] + (height - 1 - row + 0.5) * RES])


def write_ros_map(tmp_path, image, name="map", image_name=None, **fields):
    image_name = image_name or f"{name}.pgm"
    assert cv2.imwrite(str(tmp_path / image_name), image)
    meta = {
        "image": image_name,
        "resolution": RES,
        "origin": [ORIGIN[0], ORIGIN[1], 0.0],
        "negate": 0,
        "occupied_thresh": 0.65,
        "free_thresh": 0.196,
    }
    meta.update(fields)
    lines = [f"{k}: {v}" for k, v in meta.items() if v is not None]
    (tmp_path / f"{name}.yaml").write_text("\n".join(lines) + "\n")
    return tmp_path / f"{name}.yaml"


# --------------------------------------------------------------------------- loading


def test_ros_map_pixels_land_at_their_world_cells(tmp_path):
    m = load_map(write_ros_map(tmp_path, IMAGE))
    assert m.grid == GridSpec(x_min=1.0, y_min=-2.0, rows=5, cols=4, resolution=RES)
    assert m.cells.dtype == np.int8 and not m.cells.flags.writeable
    checks = {
        (0, 0): OCCUPIED,  # top-left: black
        (3, 0): FREE,  # bottom-left: at the origin
        (1, 2): UNKNOWN,  # 205: p = 0.196 < p < 0.65
        (3, 4): UNKNOWN,  # 100: p = 0.61, between the thresholds
        (0, 4): FREE,
    }
    for (row, col), value in checks.items():
        assert m.lookup(pixel_centre(row, col))[0] == value, (row, col)
    # the bottom-left pixel is cell (0, 0); the top-left one is cell (0, H - 1)
    assert m.cells[0, 0] == FREE and m.cells[0, 3] == OCCUPIED
    np.testing.assert_allclose(m.grid.cell_centres(0, 3), pixel_centre(0, 0))
    assert m.lookup(np.array([[0.9, -1.95]]))[0] == UNKNOWN  # off the map


def test_negate_swaps_black_and_white(tmp_path):
    m = load_map(write_ros_map(tmp_path, IMAGE, negate=1))
    assert m.lookup(pixel_centre(0, 0))[0] == FREE  # black: p = 0
    assert m.lookup(pixel_centre(3, 0))[0] == OCCUPIED  # white: p = 254 / 255
    assert m.lookup(pixel_centre(1, 2))[0] == OCCUPIED  # 205: p = 0.80 > 0.65
    assert m.lookup(pixel_centre(3, 4))[0] == UNKNOWN  # 100: p = 0.39


def test_scale_mode_makes_transparent_pixels_unknown(tmp_path):
    bgra = np.dstack([IMAGE, IMAGE, IMAGE, np.full(IMAGE.shape, 255, np.uint8)])
    bgra[2, 1, 3] = 0  # a fully transparent white pixel ...
    bgra[2, 3, 3] = 128  # ... and a half transparent one
    trinary = load_map(write_ros_map(tmp_path, bgra, name="t", image_name="t.png", mode="trinary"))
    scale = load_map(write_ros_map(tmp_path, bgra, name="s", image_name="s.png", mode="scale"))
    for row, col in ((2, 1), (2, 3)):
        assert trinary.lookup(pixel_centre(row, col))[0] == FREE
        assert scale.lookup(pixel_centre(row, col))[0] == UNKNOWN
    keep = np.ones(scale.cells.shape, dtype=bool)
    for row, col in ((2, 1), (2, 3)):
        keep[scale.grid.to_cells(pixel_centre(row, col))] = False
    np.testing.assert_array_equal(scale.cells[keep], trinary.cells[keep])


def test_raw_mode_uses_the_values_as_occupancy(tmp_path):
    raw = np.array([[0, 100, 255, 50]], dtype=np.uint8)
    m = load_map(write_ros_map(tmp_path, raw, mode="raw"))
    assert [int(m.lookup(pixel_centre(0, c, height=1))[0]) for c in range(4)] == [FREE, OCCUPIED, UNKNOWN, UNKNOWN]


def test_bare_image_needs_a_resolution(tmp_path):
    assert cv2.imwrite(str(tmp_path / "bare.png"), IMAGE)
    with pytest.raises(UsageError, match="resolution"):
        load_map(tmp_path / "bare.png")
    m = load_map(tmp_path / "bare.png", resolution=RES, origin=ORIGIN)
    np.testing.assert_array_equal(m.cells, load_map(write_ros_map(tmp_path, IMAGE)).cells)
    assert (m.grid.x_min, m.grid.y_min) == ORIGIN


def test_round_trip_of_a_world_map(tmp_path):
    world_map = OccupancyMap.from_world(make_scene("indoor_room", 0))
    cells = world_map.cells.copy()
    cells[:20, :30] = UNKNOWN  # so unknown survives the trip too
    m = OccupancyMap(world_map.grid, cells)
    yaml_path, image_path = save_ros_map(m, tmp_path / "room.yaml")
    assert image_path == tmp_path / "room.pgm" and image_path.is_file()
    back = load_map(yaml_path)
    assert back.grid == m.grid  # origin and resolution exactly
    np.testing.assert_array_equal(back.cells, m.cells)
    assert {FREE, OCCUPIED, UNKNOWN} <= set(np.unique(back.cells).tolist())
    # the PGM is a standard ROS map: 0 occupied, 254 free, 205 unknown, bottom-left pixel at the origin
    image = cv2.imread(str(image_path), cv2.IMREAD_UNCHANGED)
    assert image.shape == (m.grid.cols, m.grid.rows)
    assert set(np.unique(image).tolist()) <= {0, 205, 254}
    assert image[-1, 0] == {FREE: 254, OCCUPIED: 0, UNKNOWN: 205}[int(m.cells[0, 0])]


@pytest.mark.parametrize(
    "case, match",
    [
        ("missing yaml", "not found"),
        ("missing image", "map image not found"),
        ("corrupt image", "corrupt"),
        ("empty image", "corrupt"),
        ("missing resolution", "lacks the key 'resolution'"),
        ("nonzero yaw", "yaw 0.5 rad is not supported.*ROS itself ignores"),
        ("bad yaml", "not valid YAML"),
        ("not a mapping", "YAML mapping"),
        ("bad mode", "mode must be one of"),
        ("bad thresholds", "free_thresh"),
        ("bad origin", "origin"),
        ("bad suffix", "unknown format"),
    ],
)
def test_bad_map_files_give_clear_usage_errors(tmp_path, case, match):
    path = write_ros_map(tmp_path, IMAGE)
    if case == "missing yaml":
        path = tmp_path / "nothing.yaml"
    elif case == "missing image":
        path = write_ros_map(tmp_path, IMAGE, name="m2", image_name="m2.pgm")
        (tmp_path / "m2.pgm").unlink()
    elif case == "corrupt image":
        (tmp_path / "map.pgm").write_bytes(b"P5 this is not an image\x00\x01")
    elif case == "empty image":
        (tmp_path / "map.pgm").write_bytes(b"")
    elif case == "missing resolution":
        path = write_ros_map(tmp_path, IMAGE, resolution=None)
    elif case == "nonzero yaw":
        path = write_ros_map(tmp_path, IMAGE, origin=[1.0, -2.0, 0.5])
    elif case == "bad yaml":
        path.write_text("image: map.pgm\nresolution: [0.1\n")
    elif case == "not a mapping":
        path.write_text("- 1\n- 2\n")
    elif case == "bad mode":
        path = write_ros_map(tmp_path, IMAGE, mode="fancy")
    elif case == "bad thresholds":
        path = write_ros_map(tmp_path, IMAGE, free_thresh=0.8)
    elif case == "bad origin":
        path = write_ros_map(tmp_path, IMAGE, origin="here")
    elif case == "bad suffix":
        path = tmp_path / "map.txt"
        path.write_text("x")
    with pytest.raises(UsageError, match=match):
        load_map(path)


def test_costmap_inflates_obstacles_and_keeps_unknown():
    grid = GridSpec(0.0, 0.0, 40, 40, 0.1)
    cells = np.full(grid.shape, FREE, dtype=np.int8)
    cells[20, 20] = OCCUPIED
    cells[5:8, 30:33] = UNKNOWN
    costmap = OccupancyMap(grid, cells).to_costmap(0.5)
    centres = grid.all_centres()
    dist = np.hypot(*(centres - grid.cell_centres(20, 20)).transpose(2, 0, 1))
    assert np.all(costmap.cells[dist <= 0.5 + 1e-9] == OCCUPIED)
    assert np.all(costmap.cells[dist > 0.5 + 1e-9][~(cells[dist > 0.5 + 1e-9] == UNKNOWN)] == FREE)
    assert np.all(costmap.cells[5:8, 30:33] == UNKNOWN)


# --------------------------------------------------------------------------- global planner


def split_map():
    """10 m x 6 m, walled, a wall across x = 5 m except a 1.6 m door at y = 4.0 .. 5.6; an unknown patch."""
    grid = GridSpec(0.0, 0.0, 100, 60, 0.1)
    cells = np.full(grid.shape, FREE, dtype=np.int8)
    cells[[0, -1], :] = OCCUPIED
    cells[:, [0, -1]] = OCCUPIED
    cells[49:51, :] = OCCUPIED
    cells[49:51, 40:56] = FREE  # the door
    cells[70:80, 10:20] = UNKNOWN
    return OccupancyMap(grid, cells)


@pytest.fixture(scope="module")
def room():
    world = make_scene("indoor_room", 0)
    rng = np.random.default_rng(1)
    poses = [world.sample_free_pose(rng, clearance=0.6) for _ in range(8)]
    return OccupancyMap.from_world(world), poses[6], poses[7]  # a pair whose straight line is blocked


def test_astar_and_prm_paths_on_a_world_map(room):
    m, start, goal = room
    paths = {}
    for kind in ("astar", "prm"):
        for smooth in (False, True):
            planner = GlobalPlanner(kind, inflate_m=0.5, seed=0, smooth=smooth)
            result = planner.plan(m, start, goal)
            assert result.ok, result.reason
            assert result.reason == "" and result.planner == kind and not result.start_snapped
            np.testing.assert_allclose(result.points[0], (start.x, start.y))
            np.testing.assert_allclose(result.points[-1], (goal.x, goal.y))
            assert path_collision_free(planner.costmap(m), result.points)
            assert result.length == pytest.approx(np.hypot(*np.diff(result.points, axis=0).T).sum())
            assert result.length >= math.dist((start.x, start.y), (goal.x, goal.y)) - 1e-9
            paths[kind, smooth] = result
    straight = np.array([[start.x, start.y], [goal.x, goal.y]])
    assert not path_collision_free(GlobalPlanner().costmap(m), straight)  # the pair needs a detour
    for kind in ("astar", "prm"):
        assert paths[kind, True].length <= paths[kind, False].length + 1e-9
        assert len(paths[kind, True].points) <= len(paths[kind, False].points)
    # A* is optimal on the 8-connected grid, PRM is any-angle, so "A* <= PRM" does not hold in
    # general; the rigorous bound (as in test_planners): the cells a PRM edge crosses form a grid
    # path, so A* costs at most res * the Manhattan length of the PRM path's cell chain.
    rows, cols = m.grid.to_cells(paths["prm", False].points)
    chain = m.resolution * (np.abs(np.diff(rows)) + np.abs(np.diff(cols))).sum()
    assert paths["astar", False].length <= chain + 2 * m.resolution  # + the true ends' offsets


def test_planner_caches_its_costmap_and_scales_prm_samples(room):
    m = room[0]
    planner = GlobalPlanner("prm")
    assert planner.costmap(m) is planner.costmap(m)
    plaza = OccupancyMap.from_world(make_scene("plaza", 0), resolution=0.1)
    small, big = planner.prm_samples(m), planner.prm_samples(plaza)
    assert 300 <= small < big <= 1500
    area = np.count_nonzero(planner.costmap(plaza).traversable) * 0.01
    assert big == min(max(math.ceil(4.0 * area), 300), 1500)


def test_goals_that_cannot_be_reached_are_refused_not_replaced():
    m = split_map()
    start = Pose2D(2.0, 2.0, 0.0)
    for kind in ("astar", "prm"):
        planner = GlobalPlanner(kind, inflate_m=0.3)
        ok = planner.plan(m, start, Pose2D(8.0, 2.0))
        assert ok.ok and path_collision_free(planner.costmap(m), ok.points)
        assert ok.points[:, 1].max() > 4.0  # through the door
        cases = {
            Pose2D(4.95, 2.0): "inside an obstacle",
            Pose2D(5.3, 2.0): "robot radius",
            Pose2D(7.5, 1.5): "unknown space",
            Pose2D(12.0, 2.0): "off the map",
            Pose2D(float("nan"), 2.0): "invalid goal",
        }
        for goal, reason in cases.items():
            result = planner.plan(m, start, goal)
            assert not result.ok and reason in result.reason, (goal, result.reason)
            assert len(result.points) == 0 and result.length == math.inf
    closed = m.cells.copy()
    closed[49:51, :] = OCCUPIED  # shut the door
    shut = OccupancyMap(m.grid, closed)
    for kind in ("astar", "prm"):
        result = GlobalPlanner(kind, inflate_m=0.3).plan(shut, start, Pose2D(8.0, 2.0))
        assert not result.ok and result.reason.startswith("no path")


def test_a_start_inside_the_inflated_band_is_snapped():
    m = split_map()
    start = Pose2D(1.0, 0.35, 0.0)  # 0.25 m from the wall at y < 0.1: inside the 0.5 m band
    planner = GlobalPlanner("astar", inflate_m=0.5)
    costmap = planner.costmap(m)
    assert not costmap.traversable_at(np.array([[start.x, start.y]]))[0]
    result = planner.plan(m, start, Pose2D(3.0, 3.0))
    assert result.ok and result.start_snapped
    first = result.points[:2]
    assert math.dist(first[0], first[1]) <= 0.5 + 1e-9
    not_occupied = pad_mask(m.cells != OCCUPIED, outside=False)
    assert segments_free(not_occupied, m.grid, first[:1], first[1:])[0]  # never through a real obstacle
    assert path_collision_free(costmap, result.points[1:])
    too_far = GlobalPlanner("astar", inflate_m=0.5, max_start_snap_m=0.1).plan(m, start, Pose2D(3.0, 3.0))
    assert not too_far.ok and "start not connected" in too_far.reason
    inside = planner.plan(m, Pose2D(0.05, 3.0), Pose2D(3.0, 3.0))
    assert not inside.ok and "start (0.05, 3.00) is inside an obstacle" in inside.reason


def test_bad_planner_options():
    with pytest.raises(UsageError, match="unknown global planner"):
        GlobalPlanner("dijkstra")
    with pytest.raises(UsageError, match="inflate_m"):
        GlobalPlanner(inflate_m=-1.0)
    with pytest.raises(UsageError, match="OccupancyMap"):
        GlobalPlanner().plan(np.zeros((3, 3)), Pose2D(0, 0), Pose2D(1, 1))


# --------------------------------------------------------------------------- typed, bounded route failures (issue 12)

INTRINSICS = Intrinsics.from_fov(320, 224, math.radians(69))
MOUNT = Extrinsics(height=0.5, pitch=math.radians(10.0))
NAN = float("nan")


def plan_within(nav, start, goal, seconds):
    """Navigator.plan on a thread: (exception or None, route, seconds taken); fails past ``seconds`` + 1."""
    box = {}

    def run():
        try:
            box["route"] = nav.plan(start, goal, INTRINSICS, MOUNT)
        except BaseException as err:  # noqa: BLE001 - handed to the test
            box["error"] = err

    t0 = time.monotonic()
    worker = threading.Thread(target=run, daemon=True)
    worker.start()
    worker.join(seconds + 1.0)
    assert not worker.is_alive(), f"planning to {goal} still running after {seconds + 1.0} s"
    took = time.monotonic() - t0
    assert took < seconds, f"planning to {goal} took {took:.2f} s"
    return box.get("error"), box.get("route"), took


def serpentine(size_m=30.0, res=0.05, pitch_m=1.5, gap_m=0.8):
    """A size_m square, walls every pitch_m along x with a gap_m door at alternate ends: one long way through."""
    n = int(round(size_m / res))
    grid = GridSpec(0.0, 0.0, n, n, res)
    cells = np.full(grid.shape, FREE, dtype=np.int8)
    cells[[0, -1], :] = OCCUPIED
    cells[:, [0, -1]] = OCCUPIED
    step, gap = int(round(pitch_m / res)), int(round(gap_m / res))
    for k, r in enumerate(range(step, n - 2, step)):
        cells[r : r + 2, :] = OCCUPIED
        door = slice(1, 1 + gap) if k % 2 else slice(n - 1 - gap, n - 1)
        cells[r : r + 2, door] = FREE
    return OccupancyMap(grid, cells)


@pytest.mark.parametrize("kind", ["prm", "astar", "jps"])
def test_navigator_failures_on_a_map_are_typed_and_quick(kind):
    m = split_map()
    closed = m.cells.copy()
    closed[49:51, :] = OCCUPIED  # the door shut
    shut = OccupancyMap(m.grid, closed)
    start = Pose2D(2.0, 2.0, 0.0)
    nav = Navigator(m, GlobalPlanner(kind, inflate_m=0.3))
    unbounded = Navigator(m, GlobalPlanner(kind, inflate_m=0.3), max_distance_m=math.inf)
    cases = [
        (nav, start, Pose2D(1e300, 2.0), GoalTooFar, r"1e\+300.*farther than the 200 m"),
        (nav, start, Pose2D(1e12, 2.0), GoalTooFar, r"1e\+12"),
        (nav, start, Pose2D(2.0, 1e5), GoalTooFar, r"max_distance_m"),
        (unbounded, start, Pose2D(1e300, 2.0), GoalOffMap, r"goal \(1e\+300, 2.00\) is off the map"),
        (unbounded, start, Pose2D(-1e12, 2.0), GoalOffMap, r"off the map \(x 0.00..10.00"),
        (unbounded, start, Pose2D(2.0, 1e5), GoalOffMap, r"off the map"),
        (nav, start, Pose2D(12.0, 2.0), GoalOffMap, r"off the map"),
        (nav, start, Pose2D(NAN, 2.0), InvalidPose, r"finite"),
        (nav, Pose2D(2.0, NAN), Pose2D(8.0, 2.0), InvalidPose, r"start"),
        (nav, start, Pose2D(4.95, 2.0), GoalOccupied, r"inside an obstacle"),
        (nav, start, Pose2D(5.3, 2.0), GoalOccupied, r"robot radius"),
        (nav, start, Pose2D(7.5, 1.5), GoalOccupied, r"unknown space"),
        (nav, Pose2D(-3.0, 2.0), Pose2D(8.0, 2.0), StartOffMap, r"start \(-3.00, 2.00\) is off the map"),
        (nav, Pose2D(0.05, 3.0), Pose2D(8.0, 2.0), StartBlocked, r"start .* inside an obstacle"),
        (Navigator(shut, GlobalPlanner(kind, inflate_m=0.3)), start, Pose2D(8.0, 2.0), NoRouteFound, r"no path"),
        (
            Navigator(m, GlobalPlanner(kind, inflate_m=0.5, max_start_snap_m=0.1)),
            Pose2D(1.0, 0.35),
            Pose2D(3.0, 3.0),
            StartBlocked,
            r"start not connected",
        ),
    ]
    for navigator, s, goal, cls, match in cases:
        err, route, _ = plan_within(navigator, s, goal, 2.0)
        assert route is None and isinstance(err, cls) and isinstance(err, RouteError), (goal, err)
        assert err.code == cls.code and re.search(match, str(err)), (goal, str(err))
        assert len(str(err)) < 400
    err, route, _ = plan_within(nav, start, Pose2D(8.0, 2.0), 2.0)  # through the door: still plans
    assert err is None and route.goals[-1] == Pose2D(8.0, 2.0)


@pytest.mark.parametrize("kind", ["prm", "astar", "jps"])
def test_global_planners_keep_to_their_time_budget(kind):
    """A budget far shorter than the search needs: PlannerTimedOut, soon after the budget."""
    m = serpentine()
    prm = dict(min_samples=50, max_batch=50, max_samples=100_000)  # one small batch cannot join the ends
    planner = GlobalPlanner(kind, inflate_m=0.3, time_limit_s=0.001, **(prm if kind == "prm" else {}))
    planner.costmap(m)  # the map's costmap is made once per map, not per plan
    result = planner.plan(m, Pose2D(0.7, 0.7), Pose2D(29.3, 0.7))
    assert not result.ok and result.code == "timed_out" and "time limit 0.001 s" in result.reason
    err, route, took = plan_within(Navigator(m, planner), Pose2D(0.7, 0.7), Pose2D(29.3, 0.7), 1.0)
    assert isinstance(err, PlannerTimedOut) and err.code == "timed_out", repr(err)
    assert str(err).startswith(f"global planner timed out: {kind}")
    assert GlobalPlanner(kind).time_limit_s == 2.0  # the default budget
    with pytest.raises(UsageError, match="time_limit_s"):
        GlobalPlanner(kind, time_limit_s=0.0)
    with pytest.raises(UsageError, match="time_limit_s"):
        GlobalPlanner(kind, time_limit_s=math.inf)


def test_global_path_failure_codes():
    m = split_map()
    planner = GlobalPlanner("astar", inflate_m=0.3)
    start = Pose2D(2.0, 2.0)
    codes = {
        Pose2D(4.95, 2.0): "goal_occupied",
        Pose2D(5.3, 2.0): "goal_near_obstacle",
        Pose2D(7.5, 1.5): "goal_unknown",
        Pose2D(1e300, -1e300): "goal_off_map",
        Pose2D(NAN, 0.0): "invalid_goal",
    }
    for goal, code in codes.items():
        result = planner.plan(m, start, goal)
        assert not result.ok and result.code == code and result.code in CODES, (goal, result)
    assert planner.plan(m, start, Pose2D(8.0, 2.0)).code == ""
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no 'invalid value encountered in cast' for a far-off point
        assert planner.plan(m, Pose2D(-1e300, 0.0), Pose2D(8.0, 2.0)).code == "start_off_map"
