"""The wheelchair's whole body, not a disk: the check refuses paths whose 1 m x 0.5 m footprint (grown by
the tracking contract) would touch an obstacle or unseen ground, at the ends and where it turns."""

import math

import numpy as np
import pytest

from s2p2_edge.errors import UsageError
from s2p2_edge.footprint import Footprint, footprint_table
from s2p2_edge.geometry import FREE, OCCUPIED, UNKNOWN, GridSpec
from s2p2_edge.ppg.costmap import Costmap
from s2p2_edge.safety import SafetyMap, check_path


def test_the_table_holds_every_cell_the_body_can_touch_within_the_contract():
    """Property: the true rectangle, its reference point anywhere within the margin of the pose and its heading
    within the tolerance, covers only cells the table lists for that pose."""
    fp = Footprint()
    grid = GridSpec.ahead()
    table = footprint_table(fp, grid.resolution)
    rng = np.random.default_rng(0)
    u, v = np.meshgrid(np.linspace(-0.5, 0.5, 41), np.linspace(-0.5, 0.5, 21), indexing="ij")
    body = np.stack([u.ravel() * fp.length_m, v.ravel() * fp.width_m], axis=1)  # the rectangle, densely
    for _ in range(300):
        pose = np.array([rng.uniform(1.0, 9.0), rng.uniform(-4.0, 4.0)])
        heading = rng.uniform(-math.pi, math.pi)
        rows, cols, idx = table.index(pose[None], np.array([heading]), grid)
        listed = {(int(rows[0] + a), int(cols[0] + b)) for a, b in table.offsets[idx[0]]}
        true_heading = heading + math.radians(rng.uniform(-1, 1) * fp.heading_tol_deg)
        offset = rng.normal(size=2)
        offset *= rng.uniform(0, fp.margin_m) / np.linalg.norm(offset)
        c, s = math.cos(true_heading), math.sin(true_heading)
        pts = pose + offset + body @ np.array([[c, s], [-s, c]])
        r, q = grid.to_cells(pts)
        touched = set(zip(r.tolist(), q.tolist()))
        assert touched <= listed, (pose, heading, touched - listed)


def test_a_bad_footprint_is_a_usage_error():
    for bad in (
        dict(length_m=0.0),
        dict(width_m=float("nan")),
        dict(margin_m=-0.1),
        dict(bins=0),
        dict(heading_tol_deg=60.0),
    ):
        with pytest.raises(UsageError):
            Footprint(**bad)


def _map_with(cells_at, grid=None):
    grid = grid or GridSpec.ahead()
    cells = np.full(grid.shape, FREE, np.int8)
    for x, y in cells_at:
        r, c = grid.to_cells(np.array([[x, y]]))
        cells[r[0], c[0]] = OCCUPIED
    return SafetyMap.from_costmap(Costmap(grid, cells))


def test_the_front_end_is_checked_where_the_disk_would_pass():
    safety = _map_with([(3.05, 0.0)])
    ok, why = check_path(safety, np.array([[1.0, 0.0], [2.45, 0.0]]))  # the reference point 0.55 m short of it
    assert not ok and "body" in why and "obstacle" in why and "facing 0 deg" in why, why
    assert check_path(safety, np.array([[1.0, 0.0], [2.2, 0.0]])) == (True, "")
    # Beside the path, 0.6 m away, the same obstacle is clear of the chair's side.
    assert check_path(_map_with([(2.05, -0.65)]), np.array([[1.0, 0.0], [4.0, 0.0]])) == (True, "")


def test_turning_in_place_beside_an_obstacle_is_refused():
    """The corners reach 0.63 m from the reference point (with the margin) when the chair turns in place."""
    safety = _map_with([(2.05, -0.65)])
    turn = np.array([[1.0, 0.0], [2.0, 0.0], [2.0, 2.0]])  # a right-angle turn at (2, 0)
    ok, why = check_path(safety, turn)
    assert not ok and "body" in why and "(2.00, 0.00)" in why, why
    assert check_path(safety, np.array([[1.0, 0.0], [3.0, 0.0]])) == (True, "")  # driving past it is clear


def test_what_the_body_sweeps_where_it_stands_counts_as_known():
    """Turning in place at the start (out of view around the chair) is allowed; beyond its reach nothing is."""
    grid = GridSpec.ahead()
    cells = np.full(grid.shape, FREE, np.int8)
    cells[grid.all_centres()[..., 0] < 2.0] = UNKNOWN  # nothing near the robot seen
    safety = SafetyMap.from_costmap(Costmap(grid, cells))
    assert not check_path(safety, np.array([[1.0, 0.0]]))[0]
    # Turning in place: a tiny hop keeps the heading; a half turn is refused (it drives behind the robot)
    assert not check_path(safety, np.array([[0.0, 0.0], [-0.5, 0.0]]))[0]


def test_a_path_that_fails_further_on_is_published_cut_short():
    from s2p2_edge.decode import DecodedPath
    from s2p2_edge.safety import GuardedPlanner, MIN_PREFIX_M, safe_prefix

    from test_safety import Fixed

    safety = _map_with([(3.05, y) for y in np.arange(-4.95, 5.0, 0.1)])  # a wall across at x = 3 m
    through = np.stack([np.linspace(0.2, 5.0, 25), np.zeros(25), np.zeros(25)], axis=1)
    ok, _ = check_path(safety, through)
    assert not ok
    cut = safe_prefix(safety, through, 2.45)
    assert cut is not None and check_path(safety, cut[0]) == (True, "")
    assert MIN_PREFIX_M <= cut[1] < 2.45 and cut[0].shape == through.shape
    assert safe_prefix(safety, through, 0.5) is None  # too little left to be worth driving
    guard = GuardedPlanner(Fixed(through), None, overlap=False)
    plan = guard.check(None, None, None, safety, DecodedPath(through.astype(np.float32), True))
    assert plan.valid and plan.shortened and plan.source == "planner" and "shortened to" in plan.reason
    assert check_path(safety, plan.path.points) == (True, "")
    assert np.hypot(*plan.path.points[-1, :2]) < 2.45


def test_serve_takes_the_chairs_footprint_and_refuses_a_bad_one():
    import subprocess
    import sys
    from pathlib import Path

    assert Footprint.parse("1.2,0.6,0.1") == Footprint(1.2, 0.6, 0.1)
    repo = Path(__file__).resolve().parents[1]
    for bad in ("1.0", "1.0,x", "1.0,-0.5", "nan,0.5"):
        r = subprocess.run(
            [
                sys.executable,
                "-m",
                "s2p2_edge",
                "serve",
                "--camera",
                "synthetic",
                "--goal",
                "3,0,0",
                "--footprint",
                bad,
            ],
            capture_output=True,
            text=True,
            cwd=repo,
            timeout=60,
        )
        assert r.returncode == 2 and "footprint" in r.stderr and "Traceback" not in r.stderr, r.stderr


def test_a_short_path_is_checked_facing_the_way_it_goes():
    """25 nodes of a path shorter than 2.5 m lie closer than a cell apart; the body is still checked facing the
    path's direction, not the robot's heading at the start (a chair drives forward, never sideways)."""
    from s2p2_edge.ppg.path import resample_path

    grid = GridSpec(x_min=-1.0, y_min=-5.0, rows=110, cols=100, resolution=0.1)  # seen behind the chair too
    path = resample_path(np.array([[0.0, 0.0], [0.3, 1.9]]))  # 1.92 m to the left, 81 deg
    assert np.hypot(*np.diff(path, axis=0).T).max() < grid.resolution
    assert check_path(_map_with([], grid), path) == (True, "")
    # 0.5 m beyond its end, in line: the chair's front reaches it (facing 0 deg it would not)
    ok, why = check_path(_map_with([(0.35, 2.40)], grid), path)
    assert not ok and "facing 8" in why, why
    # 0.45 m to its right at mid-path: the chair's side is clear (a body facing 0 deg would reach it)
    assert check_path(_map_with([(0.75, 1.0)], grid), path) == (True, "")


def test_a_planners_wiggles_are_straightened_before_the_check():
    """A learned path's first nodes lie a few cm either side of its line: published straightened (within
    4 cm), so its first direction is the line's, not a 20-30 degree hook the contract would turn to."""
    from s2p2_edge.decode import nodes_to_path
    from s2p2_edge.footprint import segment_headings
    from s2p2_edge.safety import SIMPLIFY_M, simplified

    xs = np.linspace(0.1, 2.5, 25)
    wiggly = nodes_to_path(np.column_stack([xs, 0.03 * np.cos(3.0 * np.arange(25))]))
    assert abs(math.degrees(segment_headings(np.vstack([[0.0, 0.0], wiggly.nodes]))[0])) > 10.0
    smooth = simplified(wiggly)
    assert smooth is not None and smooth.ok
    assert abs(math.degrees(segment_headings(np.vstack([[0.0, 0.0], smooth.nodes]))[0])) < 2.0
    assert np.abs(smooth.nodes[:, 1]).max() <= SIMPLIFY_M  # never further from the model's path than that
    assert np.allclose(smooth.nodes[-1], wiggly.nodes[-1])  # to the same end
    assert simplified(nodes_to_path(np.column_stack([xs, np.zeros(25)]))) is None  # nothing to take out
    # a real bend (0.5 m) is kept
    bent = nodes_to_path(np.column_stack([xs, np.where(xs > 1.2, 0.5 * (xs - 1.2), 0.0)]))
    kept = simplified(bent)
    assert kept is not None and np.array_equal(kept.nodes[-1], bent.nodes[-1])
    assert abs(kept.nodes[-1, 1] - 0.65) < 1e-9 and kept.nodes[np.abs(kept.nodes[:, 0] - 1.0).argmin(), 1] < 0.01


def test_the_flat_gather_reads_exactly_the_cells_of_the_two_dimensional_one():
    """FootprintTable._cells gathers by flat index (for speed); it must read the very cells the 2-D indexing
    of the padded mask reads, for poses anywhere on the grid, edges included."""
    from s2p2_edge.footprint import footprint_table

    rng = np.random.default_rng(0)
    grid = GridSpec(x_min=-1.0, y_min=-5.0, rows=220, cols=200, resolution=0.05)
    for footprint in (Footprint(), Footprint(1.2, 0.7, 0.1)):
        table = footprint_table(footprint, grid.resolution)
        mask = rng.random((grid.rows + 2 * table.pad, grid.cols + 2 * table.pad)) < 0.5
        points = np.stack(
            [rng.uniform(grid.x_min, grid.x_max - 1e-9, 4000), rng.uniform(grid.y_min, grid.y_max - 1e-9, 4000)], axis=1
        )
        points[:4] = [
            [grid.x_min, grid.y_min],
            [grid.x_max - 1e-9, grid.y_max - 1e-9],
            [grid.x_min, grid.y_max - 1e-9],
            [grid.x_max - 1e-9, grid.y_min],
        ]
        heading = rng.uniform(-np.pi, np.pi, len(points))
        rows, cols, idx = table.index(points, heading, grid)
        off = table.offsets[idx]
        two_d = mask[rows[:, None] + off[..., 0] + table.pad, cols[:, None] + off[..., 1] + table.pad]
        assert np.array_equal(table._cells(mask, points, heading, grid), two_d)
        assert np.array_equal(table._cells(np.asfortranarray(mask), points, heading, grid), two_d)
