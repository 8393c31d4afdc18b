"""A* on the 8-connected grid without corner cutting (Hart, Nilsson & Raphael 1968).

Moves: the 4 orthogonal neighbours at cost ``res`` and the 4 diagonal ones at cost
``res * sqrt(2)``; a diagonal move needs both orthogonally adjacent cells
traversable. The octile heuristic ``res * (max(dr, dc) + (sqrt(2) - 1) * min(dr, dc))``
is the exact cost on an obstacle-free grid, hence admissible and consistent, so
the first time the goal is popped its cost is optimal. Paths run through cell
centres in the projected body frame (metres).

``time_limit_s`` (None: unbounded, the PPG's setting) bounds a search: past it the search gives
up with no path and a reason that starts 'time limit' (checked every 1024 expansions).
"""

from __future__ import annotations

import heapq
import math
import numbers
import time
from typing import cast

import numpy as np

from ...errors import UsageError
from ...geometry import GridSpec
from .base import Planner, Search

SQRT2 = math.sqrt(2.0)


def check_time_limit(time_limit_s: float | None) -> float | None:
    """A search time limit: None (unbounded) or a positive number of seconds."""
    if time_limit_s is None:
        return None
    if not (isinstance(time_limit_s, numbers.Real) and time_limit_s > 0):
        raise UsageError(f"time_limit_s must be None or > 0 seconds, got {time_limit_s!r}")
    return float(time_limit_s)


def deadline_of(time_limit_s: float | None) -> float:
    """The perf_counter time a search started now must end by (inf when unbounded)."""
    return math.inf if time_limit_s is None else time.perf_counter() + time_limit_s


def timed_out(time_limit_s: float, expansions: int) -> Search:
    return Search(None, expansions, f"time limit {time_limit_s:g} s reached after {expansions} expansions")


def padded_grid(traversable: np.ndarray) -> tuple[list[bool], int]:
    """The traversable mask with a one-cell blocked border, flattened row-major, and its row width.

    Cell (r, c) of the original grid has flat index ``(r + 1) * width + (c + 1)``;
    the border means neighbours never need bounds checks.
    """
    padded = np.pad(np.asarray(traversable, dtype=bool), 1, constant_values=False)
    return padded.ravel().tolist(), padded.shape[1]


def octile_to(goal_r: int, goal_c: int, shape: tuple[int, int], res: float) -> list[float]:
    """Octile distance (metres) from every padded-grid cell to the padded cell (goal_r, goal_c)."""
    dr = np.abs(np.arange(shape[0]) - goal_r)[:, None]
    dc = np.abs(np.arange(shape[1]) - goal_c)[None, :]
    h = (np.maximum(dr, dc) + (SQRT2 - 1.0) * np.minimum(dr, dc)) * res
    return h.ravel().tolist()


def flat_problem(traversable: np.ndarray, start_cell, goal_cell, grid: GridSpec):
    """The search problem in padded flat indices: (traversable list, row width, start, goal, heuristic list)."""
    trav, width = padded_grid(traversable)
    start = (start_cell[0] + 1) * width + start_cell[1] + 1
    goal = (goal_cell[0] + 1) * width + goal_cell[1] + 1
    h = octile_to(goal_cell[0] + 1, goal_cell[1] + 1, (traversable.shape[0] + 2, width), grid.resolution)
    return trav, width, start, goal, h


def flat_to_centres(indices: list[int], width: int, grid: GridSpec) -> np.ndarray:
    """Padded flat indices -> (M, 2) metric cell centres."""
    idx = np.asarray(indices, dtype=np.int64)
    return grid.cell_centres(idx // width - 1, idx % width - 1)


class AStar(Planner):
    """Optimal 8-connected grid A* with the octile heuristic and no corner cutting."""

    name = "astar"

    def __init__(self, time_limit_s: float | None = None, **base) -> None:
        super().__init__(**base)
        self.time_limit_s = check_time_limit(time_limit_s)

    def _search(self, traversable, start_cell, goal_cell, grid) -> Search:
        deadline = deadline_of(self.time_limit_s)
        trav, width, start, goal, h = flat_problem(traversable, start_cell, goal_cell, grid)
        res, dres = grid.resolution, grid.resolution * SQRT2
        orth = (-width, width, -1, 1)
        # (offset, first orthogonal cell, second orthogonal cell) of each diagonal move
        diag = ((-width - 1, -width, -1), (-width + 1, -width, 1), (width - 1, width, -1), (width + 1, width, 1))

        n = len(trav)
        g = [math.inf] * n
        parent = [-1] * n
        closed = bytearray(n)
        g[start] = 0.0
        heap = [(h[start], h[start], start)]  # (f, h, cell): ties go to the cell nearer the goal
        push, pop = heapq.heappush, heapq.heappop
        expansions = 0
        while heap:
            _, _, i = pop(heap)
            if closed[i]:
                continue
            closed[i] = 1
            expansions += 1
            if i == goal:
                break
            if not expansions & 1023 and time.perf_counter() > deadline:
                return timed_out(cast(float, self.time_limit_s), expansions)  # a finite deadline: a limit is set
            gi = g[i]
            for off in orth:
                j = i + off
                if trav[j] and not closed[j]:
                    gj = gi + res
                    if gj < g[j]:
                        g[j] = gj
                        parent[j] = i
                        push(heap, (gj + h[j], h[j], j))
            for off, a, b in diag:
                j = i + off
                if trav[j] and trav[i + a] and trav[i + b] and not closed[j]:
                    gj = gi + dres
                    if gj < g[j]:
                        g[j] = gj
                        parent[j] = i
                        push(heap, (gj + h[j], h[j], j))
        if not closed[goal]:
            return Search(None, expansions)
        cells = [goal]
        while cells[-1] != start:
            cells.append(parent[cells[-1]])
        cells.reverse()
        return Search(flat_to_centres(cells, width, grid), expansions)
