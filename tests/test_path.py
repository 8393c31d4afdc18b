"""Path utilities: resampling, supercover cells, collision checks and the paper's turning cost."""

import math

import numpy as np
import pytest

from s2p2_edge.geometry import FREE, OCCUPIED, UNKNOWN, GridSpec
from s2p2_edge.ppg.costmap import Costmap
from s2p2_edge.ppg.path import (
    N_NODES,
    pad_mask,
    path_collision_free,
    path_length,
    resample_path,
    segment_cells,
    segment_free_flat,
    segments_free,
    turning_angles,
    turning_cost,
)

GRID = GridSpec(x_min=0.0, y_min=-1.0, rows=20, cols=20, resolution=0.1)


def arc_position(path, point):
    """Arc length along ``path`` of a point lying on it (brute force over the segments)."""
    s = 0.0
    best = (math.inf, None)
    for a, b in zip(path[:-1], path[1:]):
        seg = b - a
        length = float(np.hypot(*seg))
        if length == 0.0:
            continue
        t = np.clip(np.dot(point - a, seg) / length**2, 0.0, 1.0)
        d = float(np.hypot(*(a + t * seg - point)))
        if d < best[0]:
            best = (d, s + t * length)
        s += length
    assert best[0] < 1e-9, "the point is not on the path"
    return best[1]


# --------------------------------------------------------------------------- resampling


def test_path_length():
    assert path_length(np.array([[0.0, 0.0], [3.0, 4.0], [3.0, 5.0]])) == pytest.approx(6.0)
    assert path_length(np.zeros((1, 2))) == 0.0
    assert path_length(np.zeros((0, 2))) == 0.0


@pytest.mark.parametrize(
    "path",
    [
        np.array([[0.0, 0.0], [10.0, 0.0]]),
        np.array([[0.0, 0.0], [5.0, 0.0], [5.0, 5.0]]),
        np.array([[0.0, 0.0], [1.0, 2.0], [1.0, 2.0], [4.0, -1.0], [6.5, 3.0]]),  # a repeated point too
    ],
)
def test_resample_gives_25_points_at_equal_arc_length_ending_at_the_goal(path):
    nodes = resample_path(path)
    assert nodes.shape == (N_NODES + 1, 2) == (25, 2)
    length = path_length(path)
    positions = np.array([arc_position(path, p) for p in nodes])
    np.testing.assert_allclose(positions, np.arange(1, 26) * length / 25, atol=1e-9)
    assert np.array_equal(nodes[-1], path[-1])  # exactly the end
    assert not np.allclose(nodes[0], path[0])  # the start is not a node


def test_resample_other_node_counts_and_degenerate_paths():
    nodes = resample_path(np.array([[0.0, 0.0], [4.0, 0.0]]), n_nodes=3)
    np.testing.assert_allclose(nodes, [[1, 0], [2, 0], [3, 0], [4, 0]])
    goal = np.array([2.0, -1.0])
    assert np.array_equal(resample_path(np.array([goal, goal])), np.repeat(goal[None], 25, axis=0))
    assert np.array_equal(resample_path(goal[None]), np.repeat(goal[None], 25, axis=0))
    with pytest.raises(ValueError):
        resample_path(np.zeros((0, 2)))


# --------------------------------------------------------------------------- supercover


def oracle_cells(grid, a, b):
    """Cells whose open interior the segment enters (Liang-Barsky clipping) plus the end cells.

    For segments in general position (through no lattice point) this is the supercover.
    """
    cells = {tuple(int(v) for v in grid.to_cells(p)) for p in (a, b)}
    d = b - a
    for r in range(-15, grid.rows + 15):
        for c in range(-15, grid.cols + 15):
            lo = np.array([grid.x_min + r * grid.resolution, grid.y_min + c * grid.resolution])
            hi = lo + grid.resolution
            t0, t1 = 0.0, 1.0
            for k in range(2):
                if d[k] == 0.0:
                    if not lo[k] < a[k] < hi[k]:
                        t0, t1 = 1.0, 0.0
                    continue
                ta, tb = sorted(((lo[k] - a[k]) / d[k], (hi[k] - a[k]) / d[k]))
                t0, t1 = max(t0, ta), min(t1, tb)
            if t1 - t0 > 1e-12:
                cells.add((r, c))
    return cells


def test_segment_cells_equal_the_exact_supercover_on_random_segments():
    rng = np.random.default_rng(0)
    for _ in range(60):
        a = rng.uniform([-0.2, -1.2], [2.2, 1.2])
        b = a + rng.uniform(-1.0, 1.0, 2) * rng.choice([0.05, 0.5, 1.0])
        cells = segment_cells(GRID, a, b)
        assert {tuple(c) for c in cells.tolist()} == oracle_cells(GRID, a, b)
        assert len(cells) == len({tuple(c) for c in cells.tolist()})  # no duplicates
        assert tuple(cells[0]) == tuple(int(v) for v in GRID.to_cells(a))  # in order along the segment
        assert tuple(cells[-1]) == tuple(int(v) for v in GRID.to_cells(b))


def test_segment_cells_through_corners_and_along_rows():
    centre = lambda r, c: GRID.cell_centres(r, c)  # noqa: E731
    # diagonal neighbours: the segment passes exactly through the shared corner -> all four cells
    assert {tuple(c) for c in segment_cells(GRID, centre(3, 3), centre(4, 4)).tolist()} == {
        (3, 3),
        (3, 4),
        (4, 3),
        (4, 4),
    }
    # along a row of centres: just that row
    np.testing.assert_array_equal(segment_cells(GRID, centre(5, 2), centre(5, 6)), [[5, c] for c in range(2, 7)])
    # a knight's move misses every corner: a 4-connected chain
    cells = {tuple(c) for c in segment_cells(GRID, centre(0, 0), centre(2, 1)).tolist()}
    assert cells == {(0, 0), (1, 0), (1, 1), (2, 1)}
    cells = {tuple(c) for c in segment_cells(GRID, centre(0, 0), centre(3, 1)).tolist()}
    assert cells == {(0, 0), (1, 0), (2, 1), (3, 1), (1, 1), (2, 0)}  # passes the corner at u = 2, v = 1


def test_segments_free_agrees_with_cells_and_the_pure_python_walk():
    rng = np.random.default_rng(1)
    mask = rng.random(GRID.shape) < 0.8
    padded = pad_mask(mask, outside=False)
    flat, width = padded.ravel().tolist(), padded.shape[1]
    a = GRID.cell_centres(rng.integers(0, 20, 300), rng.integers(0, 20, 300))  # centres: many exact corners
    a[150:] += rng.uniform(-0.05, 0.05, (150, 2)) * 0.999
    b = GRID.cell_centres(rng.integers(0, 20, 300), rng.integers(0, 20, 300))
    fast = segments_free(padded, GRID, a, b)
    for i in range(len(a)):
        cells = segment_cells(GRID, a[i], b[i])
        expected = bool(mask[cells[:, 0], cells[:, 1]].all())
        assert fast[i] == expected
        u0, v0 = (a[i] - [GRID.x_min, GRID.y_min]) / GRID.resolution
        u1, v1 = (b[i] - [GRID.x_min, GRID.y_min]) / GRID.resolution
        assert segment_free_flat(flat, width, u0, v0, u1, v1) == expected
    assert 20 < fast.sum() < 280  # both outcomes were exercised


@pytest.mark.parametrize("outside", [False, True])
def test_segments_free_off_the_grid_uses_the_outside_value(outside):
    rng = np.random.default_rng(2)
    mask = rng.random(GRID.shape) < 0.7
    padded = pad_mask(mask, outside)
    a = rng.uniform([-1.0, -2.0], [3.0, 2.0], (300, 2))  # many segments leave the grid
    b = rng.uniform([-1.0, -2.0], [3.0, 2.0], (300, 2))
    got = segments_free(padded, GRID, a, b)
    for i in range(len(a)):
        cells = segment_cells(GRID, a[i], b[i])
        on = GRID.contains(cells[:, 0], cells[:, 1])
        assert got[i] == bool(mask[cells[on, 0], cells[on, 1]].all() and (outside or on.all()))
    # a segment to a point far away is clipped, not walked cell by cell
    far = np.array([[1e12, 3e11]])
    assert segments_free(pad_mask(np.ones(GRID.shape, bool), True), GRID, np.array([[0.55, 0.55]]), far)[0]
    assert not segments_free(pad_mask(np.ones(GRID.shape, bool), False), GRID, np.array([[0.55, 0.55]]), far)[0]


def test_path_collision_free():
    cells = np.full(GRID.shape, FREE, dtype=np.int8)
    cells[5, 5] = OCCUPIED
    cells[8, 9] = cells[9, 8] = OCCUPIED  # a diagonal gap between (8, 8) and (9, 9)
    cells[0:2, :] = UNKNOWN
    costmap = Costmap(GRID, cells)
    c = GRID.cell_centres
    assert path_collision_free(costmap, np.array([c(3, 3), c(3, 12), c(12, 12)]))
    assert not path_collision_free(costmap, np.array([c(5, 2), c(5, 8)]))  # through the obstacle
    assert not path_collision_free(costmap, np.array([c(8, 8), c(9, 9)]))  # diagonal squeeze
    assert path_collision_free(costmap, np.array([c(8, 7), c(9, 7)]))
    assert not path_collision_free(costmap, np.array([[-0.5, 0.0], c(3, 10)]))  # off the grid
    robot = np.array([0.0, 0.0])  # in the unknown rows
    assert not path_collision_free(costmap, np.array([robot, c(3, 10), c(6, 10)]))
    assert path_collision_free(costmap, np.array([robot, c(3, 10), c(6, 10)]), allow_unknown_first_segment=True)
    assert not path_collision_free(costmap, np.array([robot, c(0, 10), c(6, 10)]), True)  # 2nd segment unknown
    cells[1, 10] = OCCUPIED
    assert not path_collision_free(Costmap(GRID, cells), np.array([robot, c(3, 10)]), True)  # never OCCUPIED
    assert not path_collision_free(costmap, np.array([[np.nan, 0.0], c(3, 3)]))


# --------------------------------------------------------------------------- turning cost


def test_turning_cost_of_a_straight_path_is_zero():
    nodes = resample_path(np.array([[0.0, 0.0], [10.0, 0.0]]))
    assert turning_cost(nodes) == 0.0
    # straight but not along +x: the first node's turn is measured from the robot, no heading of its own
    assert turning_cost(resample_path(np.array([[0.0, 0.0], [3.0, 4.0]]))) == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("corner", [5.0, 4.0])  # the corner between two nodes / exactly on node 10
def test_one_right_angle_costs_one_25th(corner):
    nodes = resample_path(np.array([[0.0, 0.0], [corner, 0.0], [corner, 10.0 - corner]]))
    assert turning_cost(nodes) == pytest.approx(1.0 / 25.0)
    angles = turning_angles(nodes)
    assert angles.sum() == pytest.approx(math.pi / 2)  # a left turn is positive
    assert np.all(angles >= -1e-12)


def test_turning_cost_adds_turns_and_the_goal_heading():
    zigzag = resample_path(np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 2.0], [10.0, 2.0]]))
    assert turning_cost(zigzag) == pytest.approx(2.0 / 25.0)  # left 90 then right 90
    straight = resample_path(np.array([[0.0, 0.0], [10.0, 0.0]]))
    assert turning_cost(straight, goal_theta=math.pi / 2) == pytest.approx(1.0 / 25.0)
    assert turning_angles(straight, goal_theta=-math.pi / 2)[-1] == pytest.approx(-math.pi / 2)
    assert turning_cost(straight, goal_theta=2 * math.pi) == pytest.approx(0.0, abs=1e-12)  # wrapped
    goal = np.array([3.0, 1.0])
    assert turning_cost(np.repeat(goal[None], 25, axis=0)) == pytest.approx(0.0, abs=1e-12)  # no turns from repeats
    # a path starting away from the robot measures its first turn from the robot-to-node-1 segment
    nodes = np.array([[1.0, 0.0], [1.0, 1.0]])
    np.testing.assert_allclose(turning_angles(nodes, start=(0.0, 0.0)), [math.pi / 2, 0.0])
