"""The PPG planners: optimality against an independent oracle, valid paths, the paper's fallbacks."""

import math

import numpy as np
import pytest

from s2p2_edge.errors import UsageError
from s2p2_edge.geometry import FREE, OCCUPIED, UNKNOWN, GridSpec, Pose2D
from s2p2_edge.ppg.costmap import Costmap
from s2p2_edge.ppg.path import path_collision_free, path_length, segment_cells
from s2p2_edge.ppg.planners import JPS, PLANNERS, PRM, AStar, RRTStar, make_planner

#: max over directions of octile / Euclidean distance, at 22.5 degrees: 1 / cos(22.5 deg) = sqrt(4 - 2 sqrt 2)
OCTILE_FACTOR = math.sqrt(4.0 - 2.0 * math.sqrt(2.0))
SEEDED = {"astar": {}, "jps": {}, "prm": {"seed": 0}, "rrtstar": {"seed": 0}}


def random_costmap(rng, rows, cols, density, res=0.1):
    grid = GridSpec(x_min=0.0, y_min=-cols * res / 2, rows=rows, cols=cols, resolution=res)
    cells = np.where(rng.random((rows, cols)) < density, OCCUPIED, FREE).astype(np.int8)
    return Costmap(grid, cells)


def ppg_like_costmap(seed, discs=(8, 20)):
    """10 m x 10 m ahead of the robot: random inflated discs, UNKNOWN blind zone around the robot."""
    rng = np.random.default_rng(seed)
    grid = GridSpec.ahead()
    centres = grid.all_centres()
    cells = np.full(grid.shape, FREE, dtype=np.int8)
    for _ in range(int(rng.integers(*discs))):
        x, y, r = rng.uniform(1.5, 10.0), rng.uniform(-5.0, 5.0), rng.uniform(0.3, 0.9)
        cells[np.hypot(centres[..., 0] - x, centres[..., 1] - y) <= r] = OCCUPIED
    cells[np.hypot(centres[..., 0], centres[..., 1]) < 0.8] = UNKNOWN
    return Costmap(grid, cells)


def free_centre(costmap, rng):
    rows, cols = np.nonzero(costmap.traversable)
    k = int(rng.integers(len(rows)))
    return costmap.grid.cell_centres(rows[k], cols[k])


def dijkstra_cost(costmap, start, goal):
    """Independent oracle: scipy's Dijkstra on the 8-connected no-corner-cutting grid graph."""
    csgraph = pytest.importorskip("scipy.sparse.csgraph")
    sparse = pytest.importorskip("scipy.sparse")
    trav = costmap.traversable
    rows, cols = trav.shape
    index = np.arange(rows * cols).reshape(rows, cols)
    src, dst, weight = [], [], []
    for dr, dc in ((0, 1), (1, 0), (1, 1), (1, -1)):
        r0, r1 = max(0, -dr), rows - max(0, dr)
        c0, c1 = max(0, -dc), cols - max(0, dc)
        a = (slice(r0, r1), slice(c0, c1))
        b = (slice(r0 + dr, r1 + dr), slice(c0 + dc, c1 + dc))
        ok = trav[a] & trav[b]
        if dr and dc:  # no corner cutting: both orthogonal neighbours free
            ok &= trav[r0 + dr : r1 + dr, c0:c1] & trav[r0:r1, c0 + dc : c1 + dc]
        src.append(index[a][ok])
        dst.append(index[b][ok])
        weight.append(np.full(int(ok.sum()), costmap.grid.resolution * math.hypot(dr, dc)))
    graph = sparse.csr_matrix(
        (np.concatenate(weight), (np.concatenate(src), np.concatenate(dst))), shape=(rows * cols, rows * cols)
    )
    (sr, sc), (gr, gc) = (np.array(costmap.grid.to_cells(p)).astype(int) for p in (start, goal))
    return float(csgraph.dijkstra(graph, directed=False, indices=index[sr, sc])[index[gr, gc]])


def random_cases(seed, count):
    rng = np.random.default_rng(seed)
    for _ in range(count):
        rows, cols = (int(v) for v in rng.integers(6, 45, 2))
        costmap = random_costmap(rng, rows, cols, float(rng.choice([0.0, 0.1, 0.25, 0.35, 0.45])))
        if costmap.traversable.sum() < 2:
            continue
        yield costmap, free_centre(costmap, rng), free_centre(costmap, rng)


def assert_valid(result, costmap, start):
    """The invariants of every successful plan."""
    assert result.ok and result.reason == ""
    assert result.path.ndim == 2 and result.path.shape[1] == 2 and len(result.path) >= 2
    np.testing.assert_array_equal(result.path[0], np.asarray(start, dtype=float))  # the true start
    np.testing.assert_array_equal(result.path[-1], result.goal)  # the goal used
    assert result.cost == pytest.approx(path_length(result.path), abs=1e-12)
    assert path_collision_free(costmap, result.path, allow_unknown_first_segment=result.start_snapped)
    assert costmap.traversable_at(result.goal)[0]


# --------------------------------------------------------------------------- optimality


def test_astar_cost_equals_a_dijkstra_oracle_on_random_grids():
    reachable = unreachable = 0
    for costmap, start, goal in random_cases(seed=0, count=120):
        expected = dijkstra_cost(costmap, start, goal)
        result = AStar().plan(costmap, start, goal)
        if math.isinf(expected):
            unreachable += 1
            assert not result.ok and result.reason == "no path"
            # the search itself, without the connectivity shortcut, also exhausts without a path
            cells = [tuple(int(v) for v in costmap.grid.to_cells(p)) for p in (start, goal)]
            assert AStar()._search(costmap.traversable, *cells, costmap.grid).points is None
        else:
            reachable += 1
            assert_valid(result, costmap, start)
            assert result.cost == pytest.approx(expected, abs=1e-9)
    assert reachable > 50 and unreachable > 10


def test_jps_cost_equals_astar_cost_on_random_grids():
    cases = list(random_cases(seed=1, count=120))
    cases += [
        (c, (0.05, 0.05), free_centre(c, np.random.default_rng(s)))
        for s, c in enumerate(ppg_like_costmap(s) for s in range(10))
    ]
    compared = 0
    for costmap, start, goal in cases:
        a, j = AStar().plan(costmap, start, goal), JPS().plan(costmap, start, goal)
        assert a.ok == j.ok and a.reason == j.reason
        if a.ok:
            compared += 1
            assert_valid(j, costmap, start)
            assert j.cost == pytest.approx(a.cost, abs=1e-9)
        else:
            cells = [tuple(int(v) for v in costmap.grid.to_cells(p)) for p in (start, goal)]
            if all(costmap.traversable[c] for c in cells):
                assert JPS()._search(costmap.traversable, *cells, costmap.grid).points is None
    assert compared > 60


def test_jps_expands_fewer_nodes_than_astar_on_open_grids():
    rng = np.random.default_rng(2)
    for density in (0.0, 0.02, 0.05):
        costmap = random_costmap(rng, 100, 100, density)
        start, goal = costmap.grid.cell_centres(2, 3), costmap.grid.cell_centres(97, 71)
        costmap.cells[2, 3] = costmap.cells[97, 71] = FREE
        a, j = AStar().plan(costmap, start, goal), JPS().plan(costmap, start, goal)
        assert a.ok and j.ok and j.cost == pytest.approx(a.cost, abs=1e-9)
        assert j.expansions < a.expansions


# --------------------------------------------------------------------------- every planner


@pytest.mark.parametrize("name", list(PLANNERS))
def test_every_path_is_valid_on_ppg_like_maps(name):
    planner = make_planner(name, **SEEDED[name])
    rng = np.random.default_rng(3)
    found = 0
    for seed in range(6):
        costmap = ppg_like_costmap(seed)
        for goal in [free_centre(costmap, rng) for _ in range(3)] + [(rng.uniform(1, 10), rng.uniform(-5, 5))]:
            result = planner.plan(costmap, (0.0, 0.0), goal)
            assert result.planner == name and result.time_s > 0
            assert result.start_snapped  # the robot's cell is in the blind zone
            if result.ok:
                found += 1
                assert_valid(result, costmap, (0.0, 0.0))
                if not result.goal_replaced:
                    np.testing.assert_array_equal(result.goal, goal)
    assert found >= 20


@pytest.mark.parametrize("cls", [PRM, RRTStar])
def test_sampling_planners_find_paths_on_easy_maps_and_are_deterministic(cls):
    costmap = ppg_like_costmap(7, discs=(3, 6))
    goals = [(9.0, 3.0), (6.0, -4.0), (9.5, 0.0)]
    for goal in goals:
        first = cls(seed=5).plan(costmap, (0.0, 0.0), goal)
        again = cls(seed=5).plan(costmap, (0.0, 0.0), goal)
        assert_valid(first, costmap, (0.0, 0.0))
        np.testing.assert_array_equal(first.path, again.path)
        assert first.expansions == again.expansions
    others = [cls(seed=s).plan(costmap, (0.0, 0.0), goals[0]).path for s in (6, 7)]
    assert any(len(p) != len(first.path) or not np.array_equal(p, first.path) for p in others)


def test_sampling_planner_costs_are_bounded_by_astar():
    """A* is optimal on the 8-connected grid, a sampling planner is any-angle. Two rigorous bounds:

    * obstacle-free grid: A* costs the octile distance, at most OCTILE_FACTOR = 1/cos(22.5 deg)
      = 1.0824 times the Euclidean one, which bounds any path from below: cost >= A* / 1.0824;
    * with obstacles that factor is not a bound (see the staircase test below). Every edge
      passes the supercover check, so the chain of cells it crosses (with the four cells at a
      corner crossing) is a valid 4-/8-connected grid path: A* <= res * sum over the path's
      segments of the Manhattan distance between the cells of its end points.
    """
    open_map = Costmap(GridSpec.ahead(), np.full((100, 100), FREE, dtype=np.int8))
    for goal_cell in ((90, 20), (99, 99), (40, 95), (70, 50)):
        start, goal = open_map.grid.cell_centres(1, 50), open_map.grid.cell_centres(*goal_cell)
        a = AStar().plan(open_map, start, goal)
        for cls in (RRTStar, PRM):
            r = cls(seed=0).plan(open_map, start, goal)
            assert_valid(r, open_map, start)
            assert r.cost >= a.cost / OCTILE_FACTOR - 1e-9
            assert r.cost >= math.dist(start, goal) - 1e-9
    for seed in range(4):
        costmap = ppg_like_costmap(100 + seed, discs=(15, 25))
        rng = np.random.default_rng(seed)
        start = costmap.grid.cell_centres(9, 50)
        costmap.cells[9, 50] = FREE
        for _ in range(3):
            goal = free_centre(costmap, rng)
            a = AStar().plan(costmap, start, goal)
            for cls in (RRTStar, PRM):
                r = cls(seed=seed).plan(costmap, start, goal)
                assert r.ok == a.ok or not r.ok  # a sampling planner may miss, never invent, a path
                if r.ok:
                    rows, cols = costmap.grid.to_cells(r.path)
                    chain = costmap.grid.resolution * (np.abs(np.diff(rows)) + np.abs(np.diff(cols))).sum()
                    assert a.cost <= chain + 1e-9
                    assert r.cost >= math.dist(start, goal) - 1e-9


def test_any_angle_paths_can_beat_the_octile_factor_along_a_staircase():
    """Why the octile factor only holds without obstacles: a corridor that is exactly the
    supercover of a slope-1/2 line admits the straight line, while the grid path must zig-zag."""
    grid = GridSpec(0.0, 0.0, 41, 21, 0.1)
    a, b = grid.cell_centres(0, 0), grid.cell_centres(40, 20)
    cells = np.full(grid.shape, OCCUPIED, dtype=np.int8)
    corridor = segment_cells(grid, a + [0.0, 0.01], b - [0.0, 0.01])  # just off the corners
    cells[corridor[:, 0], corridor[:, 1]] = FREE
    costmap = Costmap(grid, cells)
    straight = np.array([a + [0.0, 0.01], b - [0.0, 0.01]])
    assert path_collision_free(costmap, straight)
    result = AStar().plan(costmap, straight[0], straight[1])
    assert result.ok and result.cost > OCTILE_FACTOR * path_length(straight)


# --------------------------------------------------------------------------- fallbacks


def walled_costmap():
    """6 m x 6 m, free but for a wall across it at x = 4.0 .. 4.3 m: the far side is cut off."""
    grid = GridSpec(0.0, -3.0, 60, 60, 0.1)
    cells = np.full(grid.shape, FREE, dtype=np.int8)
    cells[40:43, :] = OCCUPIED
    return Costmap(grid, cells)


@pytest.mark.parametrize("name", list(PLANNERS))
def test_goal_in_an_obstacle_is_replaced_by_the_nearest_traversable_cell(name):
    costmap = ppg_like_costmap(11)
    rng = np.random.default_rng(4)
    grid = costmap.grid
    rows, cols = np.nonzero(costmap.traversable)
    centres = grid.cell_centres(rows, cols)
    occupied = np.argwhere(costmap.occupied)
    for k in rng.choice(len(occupied), 4, replace=False):
        goal = grid.cell_centres(*occupied[k]) + rng.uniform(-0.04, 0.04, 2)
        result = make_planner(name, **SEEDED[name]).plan(costmap, (0.0, 0.0), goal)
        assert result.goal_replaced
        best = np.hypot(*(centres - goal).T).min()  # brute force over every traversable cell
        assert math.dist(result.goal, goal) == pytest.approx(best, abs=1e-12)
        assert costmap.traversable_at(result.goal)[0]
        if result.ok:
            assert_valid(result, costmap, (0.0, 0.0))


@pytest.mark.parametrize("name", list(PLANNERS))
def test_bad_situations_give_clear_reasons_never_exceptions(name):
    planner = make_planner(name, **SEEDED[name])
    costmap = ppg_like_costmap(12)
    for bad in [(np.nan, 1.0), (1.0, np.inf), (2.0, 1.0, np.nan), Pose2D(np.nan, 0.0), "goal", (1.0,), None]:
        result = planner.plan(costmap, (0.0, 0.0), bad)
        assert not result.ok and result.reason == "invalid goal" and len(result.path) == 0
        assert result.code == "invalid_goal"
        assert result.path.shape == (0, 2)
    assert planner.plan(costmap, (np.nan, 0.0), (5.0, 0.0)).code == "invalid_start"
    for fill in (OCCUPIED, UNKNOWN):
        nothing = Costmap.filled(costmap.grid, fill)
        none = planner.plan(nothing, (0.0, 0.0), (5.0, 0.0))
        assert none.reason == "no free space" and none.code == "no_free_space"
    for behind in [(-2.0, 0.5), (-50.0, -50.0), (30.0, 0.0), Pose2D(-1.0, 3.0, 1.0)]:
        result = planner.plan(costmap, (0.0, 0.0), behind)  # off the grid: replaced
        assert result.goal_replaced and costmap.traversable_at(result.goal)[0]
        assert result.ok and result.code == "ok", result.reason
        assert_valid(result, costmap, (0.0, 0.0))
    far = planner.plan(costmap, (0.0, 0.0), (1e300, 1e300))  # far beyond the left front corner
    assert far.goal_replaced and far.ok and tuple(far.goal) == pytest.approx((9.95, 4.95))
    posed = planner.plan(costmap, (0.0, 0.0), Pose2D(*free_centre(costmap, np.random.default_rng(0)), 0.7))
    assert posed.ok and posed.goal_theta == 0.7 and not posed.goal_replaced


@pytest.mark.parametrize("name", list(PLANNERS))
def test_start_in_unknown_space_is_snapped_and_the_path_starts_at_the_robot(name):
    grid = GridSpec.ahead()
    cells = np.full(grid.shape, FREE, dtype=np.int8)
    cells[:12, :] = UNKNOWN  # the blind 1.2 m in front of the robot
    cells[:12, 60:] = OCCUPIED  # with an obstacle in it, off to the right... (y > 1 m)
    planner = make_planner(name, **SEEDED[name])
    result = planner.plan(Costmap(grid, cells), (0.0, 0.0), (8.0, 2.0))
    assert result.ok and result.start_snapped
    np.testing.assert_array_equal(result.path[0], [0.0, 0.0])
    snapped = result.path[1]
    assert math.isclose(snapped[0], 1.25) and abs(snapped[1]) < 0.1  # the nearest free cell, straight ahead
    assert_valid(result, Costmap(grid, cells), (0.0, 0.0))
    # no free cell within max_start_snap_m: a clear reason
    far = make_planner(name, max_start_snap_m=1.0, **SEEDED[name])
    result = far.plan(Costmap(grid, cells), (0.0, 0.0), (8.0, 2.0))
    assert not result.ok and result.reason.startswith("start not connected") and result.code == "start_not_connected"
    # free cells near, but every straight connection crosses an obstacle
    cells[10:12, :] = OCCUPIED
    result = planner.plan(Costmap(grid, cells), (0.0, 0.0), (8.0, 2.0))
    assert not result.ok and result.reason.startswith("start not connected")


def test_start_snapping_prefers_the_component_that_reaches_the_goal():
    grid = GridSpec.ahead()
    cells = np.full(grid.shape, UNKNOWN, dtype=np.int8)
    cells[5:7, 49:51] = FREE  # a speck of free space right in front of the robot
    cells[15:, :] = FREE  # the real free area
    result = AStar().plan(Costmap(grid, cells), (0.0, 0.0), (8.0, 0.0))
    assert result.ok and result.start_snapped and result.path[1][0] > 1.5
    # the real free area beyond max_start_snap_m: the speck it is, then 'no path' saying why
    cells[15:25, :] = UNKNOWN
    result = AStar().plan(Costmap(grid, cells), (0.0, 0.0), (8.0, 0.0))
    assert not result.ok and result.start_snapped
    assert result.reason.startswith("no path (the start snapped to free space not connected to the goal")
    assert "2.55 m from the start" in result.reason  # the centre of row 25
    assert AStar(max_start_snap_m=3.0).plan(Costmap(grid, cells), (0.0, 0.0), (8.0, 0.0)).ok


@pytest.mark.parametrize("name", list(PLANNERS))
def test_walled_off_goal_has_no_path(name):
    costmap = walled_costmap()
    start, goal = costmap.grid.cell_centres(5, 30), (5.0, 0.52)
    result = make_planner(name, **SEEDED[name]).plan(costmap, start, goal)
    assert not result.ok and result.reason == "no path" and result.code == "no_path" and result.path.shape == (0, 2)
    assert not result.goal_replaced and math.isinf(result.cost)
    # the label generator's option: the nearest goal the robot can reach instead
    result = make_planner(name, reachable_goal=True, **SEEDED[name]).plan(costmap, start, goal)
    assert result.ok and result.goal_replaced
    assert result.goal[0] == pytest.approx(3.95) and result.goal[1] == pytest.approx(0.55)
    assert_valid(result, costmap, start)


def test_budgets_bound_the_sampling_planners():
    costmap = walled_costmap()
    costmap.cells[40:43, 5:6] = FREE  # a narrow door in the wall, far to the side
    start, goal = costmap.grid.cell_centres(5, 30), costmap.grid.cell_centres(55, 30)
    assert AStar().plan(costmap, start, goal).ok
    prm = PRM(samples=5, max_samples=5).plan(costmap, start, goal)
    assert not prm.ok and prm.reason.startswith("no path (roadmap of 5 samples") and prm.expansions == 5
    rrt = RRTStar(max_iter=20).plan(costmap, start, goal)
    assert not rrt.ok and "iteration budget" in rrt.reason and rrt.expansions == 20


def test_start_equal_to_goal_and_goal_in_the_start_cell():
    costmap = ppg_like_costmap(13)
    start = free_centre(costmap, np.random.default_rng(1))
    for name in PLANNERS:
        result = make_planner(name).plan(costmap, start, start + [0.02, -0.03])
        assert result.ok and result.cost == pytest.approx(math.hypot(0.02, 0.03))
        assert_valid(result, costmap, start)


def test_make_planner():
    assert set(PLANNERS) == {"astar", "jps", "prm", "rrtstar"}
    assert isinstance(make_planner("JPS"), JPS)
    assert make_planner("rrtstar", seed=3, step_m=0.5).step_m == 0.5
    with pytest.raises(UsageError, match="unknown planner"):
        make_planner("dijkstra")
    with pytest.raises(UsageError, match="bad options"):
        make_planner("astar", seed=1)
    with pytest.raises(UsageError):
        make_planner("prm", samples=0)
