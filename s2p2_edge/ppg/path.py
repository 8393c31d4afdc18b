"""Path utilities for the PPG: length, resampling, cell-resolution collision checks, turning cost.

Frames and units: paths are (M, 2) float arrays of points in metres in the
projected body frame ``pb`` (x forward, y left, robot at the origin facing +x);
angles are radians. Grids are ``geometry.GridSpec`` (rows along x, columns along y).

Collision checks work at cell resolution. The cells a segment "passes through"
(its supercover) are the cells that contain a point of the segment, with the
half-open cell convention of ``GridSpec``, plus, wherever the segment passes
exactly (within 1e-9 cell) through a cell corner, all four cells at that corner,
so a segment can never slip diagonally between two blocked cells. That is the
continuous counterpart of the grid planners' no-corner-cutting rule: every move
A* or JPS makes passes this check.
"""

from __future__ import annotations

import math

import numpy as np

from ..geometry import OCCUPIED, GridSpec

#: The paper's number of intermediate path nodes; the label has N + 1 = 25 points (the last is the goal).
N_NODES = 24

_EPS = 1e-9  # in cells: how close to a grid line a crossing must be to count as passing a corner


# --------------------------------------------------------------------------- length and resampling


def path_length(path: np.ndarray) -> float:
    """Length in metres of the polyline through the (M, 2) points (0 for M < 2)."""
    pts = np.asarray(path, dtype=np.float64).reshape(-1, 2)
    if len(pts) < 2:
        return 0.0
    return float(np.hypot(*np.diff(pts, axis=0).T).sum())


def resample_path(path: np.ndarray, n_nodes: int = N_NODES) -> np.ndarray:
    """The paper's path label: ``n_nodes + 1`` points at equal arc length along ``path``.

    With L the path length and n = ``n_nodes`` + 1, point k (k = 1..n) lies at arc
    length s_k = k * L / n, so the last point is the path's end (the goal) and the
    start point itself is not included. A zero-length path gives n copies of its end.
    Returns an (n_nodes + 1, 2) float array in the frame of ``path`` (metres).
    """
    pts = np.asarray(path, dtype=np.float64).reshape(-1, 2)
    if len(pts) == 0:
        raise ValueError("cannot resample an empty path")
    if n_nodes < 0:
        raise ValueError(f"n_nodes must be >= 0, got {n_nodes}")
    n = n_nodes + 1
    seg = np.hypot(*np.diff(pts, axis=0).T) if len(pts) > 1 else np.zeros(0)
    keep = np.concatenate([[True], seg > 0.0])  # drop repeated points so the arc length strictly increases
    pts, seg = pts[keep], seg[seg > 0.0]
    total = float(seg.sum())
    if total <= 0.0:
        return np.repeat(pts[-1:], n, axis=0)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    targets = np.arange(1, n + 1) * (total / n)
    out = np.stack([np.interp(targets, s, pts[:, 0]), np.interp(targets, s, pts[:, 1])], axis=1)
    out[-1] = pts[-1]  # exactly the end, not an interpolation of it
    return out


# --------------------------------------------------------------------------- cells of segments


def _cell_units(grid: GridSpec, points) -> np.ndarray:
    """Metric (N, 2) points -> continuous (u, v) cell coordinates: cell (i, j) spans [i, i+1) x [j, j+1)."""
    origin = np.array([grid.x_min, grid.y_min])
    return (np.asarray(points, dtype=np.float64).reshape(-1, 2) - origin) * (1.0 / grid.resolution)


def _crossings(p0: np.ndarray, p1: np.ndarray):
    """Every grid-line crossing strictly inside the segments p0[i] -> p1[i] (cell units).

    Returns flat arrays over all crossings: the segment index, the parameter t in
    (0, 1), and the cell ranges ``r_lo, r_hi, c_lo, c_hi``: the cells
    floor(u +- 1e-9) x floor(v +- 1e-9) around the crossing point, i.e. the cells
    before and after it, and all four cells when it is (within 1e-9) a corner.
    """
    d = p1 - p0
    first = np.floor(np.minimum(p0, p1)).astype(np.int64) + 1
    count = np.maximum(np.ceil(np.maximum(p0, p1)).astype(np.int64) - first, 0)
    out = []
    for axis in (0, 1):
        cnt = count[:, axis]
        seg = np.repeat(np.arange(len(p0)), cnt)
        offsets = np.cumsum(cnt) - cnt
        line = first[seg, axis] + np.arange(len(seg)) - offsets[seg]
        t = (line - p0[seg, axis]) / d[seg, axis]
        other = p0[seg, 1 - axis] + t * d[seg, 1 - axis]
        o_lo, o_hi = np.floor(other - _EPS).astype(np.int64), np.floor(other + _EPS).astype(np.int64)
        if axis == 0:
            out.append((seg, t, line - 1, line, o_lo, o_hi))
        else:
            out.append((seg, t, o_lo, o_hi, line - 1, line))
    return tuple(np.concatenate([a, b]) for a, b in zip(*out))


def pad_mask(mask: np.ndarray, outside: bool) -> np.ndarray:
    """``mask`` with a one-cell border of ``outside`` (the value for cells off the grid)."""
    return np.pad(np.asarray(mask, dtype=bool), 1, constant_values=outside)


def segments_free(mask_padded: np.ndarray, grid: GridSpec, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """For each segment a[i] -> b[i] (metres), whether ``mask`` is True on all of its supercover cells.

    ``mask_padded`` comes from :func:`pad_mask` (the mask over ``grid`` plus the
    value that cells off the grid take). Vectorised over the N segments; returns (N,) bool.
    """
    p0, p1 = _cell_units(grid, a), _cell_units(grid, b)
    n = len(p0)
    if n == 0:
        return np.zeros(0, dtype=bool)
    height, width = mask_padded.shape
    outside_ok = np.ones(n, dtype=bool)
    box = np.array([grid.rows + 0.5, grid.cols + 0.5])
    if not (np.all(p0 >= -0.5) and np.all(p1 >= -0.5) and np.all(p0 <= box) and np.all(p1 <= box)):
        # Far-off parts lie in off-grid cells only: clip to the grid plus its border (so a
        # segment to a far point does not enumerate millions of crossings).
        p0, p1, clipped = _clip(p0, p1, box)
        outside_ok = ~clipped | bool(mask_padded[0, 0])
    seg, _, r_lo, r_hi, c_lo, c_hi = _crossings(p0, p1)
    ends = np.floor(np.concatenate([p0, p1])).astype(np.int64)
    rows = np.concatenate([ends[:, 0], r_lo, r_lo, r_hi, r_hi]) + 1
    cols = np.concatenate([ends[:, 1], c_lo, c_hi, c_lo, c_hi]) + 1
    np.minimum(np.maximum(rows, 0, out=rows), height - 1, out=rows)
    np.minimum(np.maximum(cols, 0, out=cols), width - 1, out=cols)
    blocked = ~mask_padded.ravel()[rows * width + cols]
    owner = np.concatenate([np.arange(n), np.arange(n), seg, seg, seg, seg])
    return (np.bincount(owner[blocked], minlength=n) == 0) & outside_ok


def _clip(p0: np.ndarray, p1: np.ndarray, box: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Clip segments (cell units) to [-0.5, box]^2 (Liang-Barsky); also returns which lost a part.

    A segment missing the box entirely collapses onto its first point.
    """
    d = p1 - p0
    t0, t1 = np.zeros(len(p0)), np.ones(len(p0))
    for axis in (0, 1):
        da, pa = d[:, axis], p0[:, axis]
        moving = da != 0.0
        safe = np.where(moving, da, 1.0)
        ta, tb = (-0.5 - pa) / safe, (box[axis] - pa) / safe
        inside = (pa >= -0.5) & (pa <= box[axis])
        t0 = np.maximum(t0, np.where(moving, np.minimum(ta, tb), np.where(inside, 0.0, 1.0)))
        t1 = np.minimum(t1, np.where(moving, np.maximum(ta, tb), np.where(inside, 1.0, 0.0)))
    empty = t0 > t1
    t0, t1 = np.where(empty, 0.0, t0), np.where(empty, 0.0, t1)
    clipped = (t0 > 0.0) | (t1 < 1.0)
    return p0 + t0[:, None] * d, p0 + t1[:, None] * d, clipped


def segment_free_flat(free: list, width: int, u0: float, v0: float, u1: float, v1: float) -> bool:
    """Pure-Python :func:`segments_free` for one segment, for loops that check a few edges at a time.

    ``free`` is a padded mask flattened to a list (``pad_mask(...).ravel().tolist()``,
    row width ``width``); the end points are in cell units (u = (x - x_min) / res,
    v likewise) and must lie on the grid. Same cells as :func:`segments_free`.
    """
    if not (
        free[(math.floor(u0) + 1) * width + math.floor(v0) + 1]
        and free[(math.floor(u1) + 1) * width + math.floor(v1) + 1]
    ):
        return False
    du, dv = u1 - u0, v1 - v0
    if du != 0.0:
        for k in range(math.floor(min(u0, u1)) + 1, math.ceil(max(u0, u1))):
            v = v0 + (k - u0) / du * dv
            c_lo, c_hi = math.floor(v - _EPS) + 1, math.floor(v + _EPS) + 1
            below, above = k * width, (k + 1) * width
            if not (free[below + c_lo] and free[above + c_lo] and free[below + c_hi] and free[above + c_hi]):
                return False
    if dv != 0.0:
        for k in range(math.floor(min(v0, v1)) + 1, math.ceil(max(v0, v1))):
            u = u0 + (k - v0) / dv * du
            r_lo, r_hi = (math.floor(u - _EPS) + 1) * width, (math.floor(u + _EPS) + 1) * width
            if not (free[r_lo + k] and free[r_lo + k + 1] and free[r_hi + k] and free[r_hi + k + 1]):
                return False
    return True


def segment_cells(grid: GridSpec, a, b) -> np.ndarray:
    """The supercover cells of the segment a -> b (metres): (K, 2) int (row, col), in order along it.

    Cells may lie off the grid (check with ``grid.contains``). See the module
    docstring for the exact definition.
    """
    p0, p1 = _cell_units(grid, a), _cell_units(grid, b)
    _, t, r_lo, r_hi, c_lo, c_hi = _crossings(p0, p1)
    ends = np.floor(np.concatenate([p0, p1])).astype(np.int64)
    rows = np.concatenate([ends[:1, 0], r_lo, r_lo, r_hi, r_hi, ends[1:, 0]])
    cols = np.concatenate([ends[:1, 1], c_lo, c_hi, c_lo, c_hi, ends[1:, 1]])
    order = np.concatenate([[0.0], t, t, t, t, [1.0]])
    cells = np.stack([rows, cols], axis=1)[np.argsort(order, kind="stable")]
    _, first = np.unique(cells, axis=0, return_index=True)
    return cells[np.sort(first)]


def path_collision_free(costmap, path: np.ndarray, allow_unknown_first_segment: bool = False) -> bool:
    """Whether every segment of ``path`` (M, 2, metres) passes only through traversable cells.

    Checked at cell resolution (see the module docstring); cells off the grid are
    not traversable. With ``allow_unknown_first_segment`` the first segment (the
    robot's connection to a snapped start) may also cross UNKNOWN and off-grid
    cells, but never OCCUPIED ones. A single point must lie in a traversable cell.
    """
    pts = np.asarray(path, dtype=np.float64).reshape(-1, 2)
    if len(pts) == 0 or not np.all(np.isfinite(pts)):
        return False
    grid = costmap.grid
    if len(pts) == 1:
        return bool(costmap.traversable_at(pts)[0])
    a, b = pts[:-1], pts[1:]
    trav = pad_mask(costmap.traversable, outside=False)
    if not allow_unknown_first_segment:
        return bool(segments_free(trav, grid, a, b).all())
    not_occupied = pad_mask(costmap.cells != OCCUPIED, outside=True)
    first_ok = segments_free(not_occupied, grid, a[:1], b[:1])[0]
    return bool(first_ok and segments_free(trav, grid, a[1:], b[1:]).all())


# --------------------------------------------------------------------------- turning cost


def turning_angles(nodes: np.ndarray, start=(0.0, 0.0), goal_theta: float | None = None) -> np.ndarray:
    """Signed turning angle (radians, in [-pi, pi)) at each of the (n, 2) path nodes.

    The heading of segment k is that of node k-1 -> node k, where node 0 is
    ``start`` (the robot, at the origin of ``pb``). The turning angle at node k
    (k = 1..n) is heading(segment k+1) - heading(segment k), wrapped. The last
    node (the goal) has no outgoing segment: its angle is ``goal_theta`` minus the
    arriving heading when the goal pose's heading is given, else 0. A zero-length
    segment has no direction of its own and keeps the previous segment's heading
    (the first one, the robot's heading 0, i.e. +x), so repeated nodes add no turn.
    """
    pts = np.asarray(nodes, dtype=np.float64).reshape(-1, 2)
    if len(pts) == 0:
        return np.zeros(0)
    chain = np.vstack([np.asarray(start, dtype=np.float64).reshape(1, 2), pts])
    d = np.diff(chain, axis=0)
    headings = np.arctan2(d[:, 1], d[:, 0])
    prev = 0.0
    for k in range(len(headings)):
        if d[k, 0] == 0.0 and d[k, 1] == 0.0:
            headings[k] = prev
        prev = headings[k]
    out = np.empty(len(pts))
    out[:-1] = headings[1:] - headings[:-1]
    out[-1] = 0.0 if goal_theta is None else float(goal_theta) - headings[-1]
    return (out + math.pi) % (2.0 * math.pi) - math.pi


def turning_cost(nodes: np.ndarray, start=(0.0, 0.0), goal_theta: float | None = None) -> float:
    """The paper's turning cost TC = sum_i |turning angle at node i| / (n * 90 deg) over the n nodes.

    For the paper's 25-node label a straight path scores 0 and a path with one
    90-degree turn scores 1/25. Angles as in :func:`turning_angles`.
    """
    angles = turning_angles(nodes, start, goal_theta)
    if len(angles) == 0:
        return 0.0
    return float(np.abs(angles).sum() / (len(angles) * (math.pi / 2.0)))
