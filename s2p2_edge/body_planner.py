"""A fallback path planned for the wheelchair's body, not for a point: A* whose every move keeps the body on
the cells the safety check allows.

PPG's A* plans for a point on cells shrunk by a disk; the check then tests the 1 m x 0.5 m body at every
pose, and a point path that turns close to an obstacle (a box 1.5 m ahead) fails where the body's end
would swing into it. Here each of the 8 grid moves has its own mask of cells where the body, heading
along that move (within the tracking contract's tolerance), touches only allowed cells: the safety map's
allowed body cells (seen ground, the blind zone, what it sweeps where it stands; no obstacle), eroded by
the body's swept shape for that heading. A move from one cell to the next is taken
only when both cells are clear for its heading, so the path keeps the body clear as it drives (the turns
at its nodes are judged by the check, as every path is).

The masks are made on the costmap's cells (0.1 m), conservatively (a cell is clear only when the whole
swept body, for a reference point near the cell's centre, is), so this planner gives up in places the check's
finer cells would pass (a 1 m doorway); the point A* stays as the next fallback for those.
"""

from __future__ import annotations

import functools
import heapq
import math
from typing import Any, cast

import cv2
import numpy as np

from .footprint import _SUB, Footprint, footprint_table
from .geometry import GridSpec, Pose2D
from .ppg.planners.astar import SQRT2, octile_to

#: The 8 moves as (d_row, d_col) = (along x forward, along y left), in order of heading 0, 45, ... 315 deg.
MOVES = ((1, 0), (1, 1), (0, 1), (-1, 1), (-1, 0), (-1, -1), (0, -1), (1, -1))
#: The cells this near the robot count as clear for every move (see plan_for_body).
START_FREE_M = 0.2


@functools.lru_cache(maxsize=8)
def move_kernels(footprint: Footprint, resolution: float) -> tuple[np.ndarray, ...]:
    """Per move, the (2p+1, 2p+1) uint8 kernel of cell offsets the body can touch heading along the move (within
    the tracking contract's tolerance, as the check tests a segment), anchor at the centre, for a reference
    point near its cell's centre (within a quarter cell)."""
    table = footprint_table(footprint, resolution)
    p = table.pad
    sub = _SUB
    # (bin, quarter along x, quarter along y, offsets): the planner's path runs through cell centres, so the
    # reference point's quarters around the centre (1 and 2 of 0..3 each way) are the ones it takes
    per_pos = table.offsets.reshape(footprint.bins, sub, sub, -1, 2)
    centre = [sub // 2 - 1, sub // 2]
    kernels = []
    for dr, dc in MOVES:
        off = per_pos[int(footprint.bin_of(math.atan2(dc, dr)))][np.ix_(centre, centre)].reshape(-1, 2)
        kernel = np.zeros((2 * p + 1, 2 * p + 1), np.uint8)
        kernel[off[:, 0] + p, off[:, 1] + p] = 1
        kernels.append(kernel)
    return tuple(kernels)


def kernel_pad(footprint: Footprint, resolution: float) -> int:
    return footprint_table(footprint, resolution).pad


def coarse_allowed(fine_padded: np.ndarray, fine_pad: int, grid: GridSpec, pad: int, k: int) -> np.ndarray:
    """The grid's cells padded by ``pad`` where every one of the ``k`` x ``k`` finer cells of ``fine_padded``
    (the body grid padded by ``fine_pad``) is allowed; beyond what the fine mask covers, not allowed."""
    big = np.zeros(((grid.rows + 2 * pad) * k, (grid.cols + 2 * pad) * k), bool)
    o = pad * k - fine_pad  # where the fine mask's first cell lies in ``big``
    src = fine_padded
    if o < 0:
        src, o = src[-o:o, -o:o], 0
    big[o : o + src.shape[0], o : o + src.shape[1]] = src[: big.shape[0] - o, : big.shape[1] - o]
    return cast(np.ndarray, big.reshape(grid.rows + 2 * pad, k, grid.cols + 2 * pad, k).all(axis=(1, 3)))


def clear_masks(allowed_padded: np.ndarray, footprint: Footprint, resolution: float) -> np.ndarray:
    """(8, rows, cols) bool: where the body heading along each move touches only allowed cells;
    ``allowed_padded`` is the grid's allowed mask padded by :func:`kernel_pad` cells."""
    kernels = move_kernels(footprint, resolution)
    p = (kernels[0].shape[0] - 1) // 2
    src = allowed_padded.astype(np.uint8)
    out = np.empty((len(kernels), src.shape[0] - 2 * p, src.shape[1] - 2 * p), bool)
    for k, kernel in enumerate(kernels):
        # erosion: dst(r, c) = min of src(r + dr, c + dc) over the kernel's offsets (kernel[dr + p, dc + p])
        eroded = cv2.erode(src, kernel, anchor=(p, p), borderType=cv2.BORDER_CONSTANT, borderValue=0)
        out[k] = eroded[p:-p, p:-p] > 0
    return out


#: The body A* expands at most this many cells (a fallback must stay cheap: about 10 ms here).
MAX_EXPANSIONS = 3000


def body_search(
    clear: np.ndarray, grid: GridSpec, start: tuple[int, int], goal: tuple[int, int]
) -> tuple[list[tuple[int, int]], bool]:
    """A* over the grid's cells from ``start`` to ``goal`` (row, col), a move allowed when both its cells are
    clear for its heading: the cells of the path, and whether it reaches the goal. When it cannot (or gives
    up after :data:`MAX_EXPANSIONS`), the path to the cell it reached nearest the goal."""
    rows, cols = grid.shape
    n = rows * cols
    flat = [m.ravel().tolist() for m in clear]
    gr, gc = goal
    res = grid.resolution
    h = octile_to(gr, gc, grid.shape, res)  # the octile distance to the goal, per cell, as PPG's A* has it
    step = [(dr * cols + dc, dr, dc, res * (SQRT2 if dr and dc else 1.0)) for dr, dc in MOVES]
    g = [math.inf] * n
    parent = [-1] * n
    closed = bytearray(n)
    s = start[0] * cols + start[1]
    goal_i = gr * cols + gc
    g[s] = 0.0
    heap = [(h[s], s)]
    nearest, nearest_h = s, h[s]
    expansions = 0
    while heap and expansions < MAX_EXPANSIONS:
        _, i = heapq.heappop(heap)
        if closed[i]:
            continue
        closed[i] = 1
        expansions += 1
        if i == goal_i:
            break
        hi = h[i]
        if hi < nearest_h:
            nearest, nearest_h = i, hi
        r, c = divmod(i, cols)
        for k, (off, dr, dc, cost) in enumerate(step):
            rr, cc = r + dr, c + dc
            if not (0 <= rr < rows and 0 <= cc < cols):
                continue
            j = i + off
            mask = flat[k]
            if closed[j] or not (mask[i] and mask[j]):
                continue
            gj = g[i] + cost
            if gj < g[j]:
                g[j] = gj
                parent[j] = i
                heapq.heappush(heap, (gj + h[j], j))
    reached = bool(closed[goal_i])
    cells = [goal_i if reached else nearest]
    while cells[-1] != s:
        cells.append(parent[cells[-1]])
    return [divmod(i, cols) for i in reversed(cells)], reached


def plan_for_body(
    allowed_padded: np.ndarray, footprint: Footprint, grid: GridSpec, goal: Pose2D
) -> tuple[np.ndarray | None, bool, str]:
    """The cell-centre path (M, 2) from the robot (the origin) toward ``goal`` whose body stays on allowed cells
    (``allowed_padded``: the grid's, padded by :func:`kernel_pad`), whether the goal was replaced by the nearest
    cell the body can reach, and why not when None."""
    clear = clear_masks(allowed_padded, footprint, grid.resolution)
    start: tuple[Any, ...] = grid.to_cells(np.array([[0.0, 0.0]]))  # (rows, cols) arrays, then (row, col)
    start = (int(start[0][0]), int(start[1][0]))
    if not grid.contains(np.array([start[0]]), np.array([start[1]]))[0]:
        return None, False, "the robot is not on the grid"
    # Where the robot stands its body is, whatever the masks' double rounding says (cells at most
    # START_FREE_M from it, every heading): the planner proposes, the check (on finer cells) decides.
    centres = grid.all_centres()
    clear[:, np.hypot(centres[..., 0], centres[..., 1]) <= START_FREE_M] = True
    gr, gc = grid.to_cells(np.array([[goal.x, goal.y]]))
    on_grid = bool(grid.contains(gr, gc)[0])
    if on_grid:
        goal_cell = (int(gr[0]), int(gc[0]))
    else:  # off the grid: toward the grid's cell nearest it (and the goal counts as moved)
        goal_cell = (int(np.clip(gr[0], 0, grid.rows - 1)), int(np.clip(gc[0], 0, grid.cols - 1)))
    # (as the point fallback's reachable_goal: when the body cannot reach the goal, the nearest cell it can)
    cells, reached = body_search(clear, grid, start, goal_cell)
    if len(cells) < 2:
        return None, True, "the body can reach no cell nearer the goal"
    rows, cols = np.array(cells).T
    return np.vstack([[0.0, 0.0], grid.cell_centres(rows, cols)]), not (reached and on_grid), ""
