"""Jump point search (Harabor & Grastien 2011), the no-corner-cutting variant.

Same graph as :class:`~.astar.AStar` (8-connected, a diagonal move needs both
orthogonally adjacent cells traversable, costs ``res`` and ``res * sqrt(2)``), so
the path cost equals A*'s. The pruning rules for this move set:

* moving straight in direction d, the cell beside the current one (offset p,
  perpendicular to d) is a *forced* neighbour when it is traversable while the
  cell beside the previous one (offset p - d) is not: only through the current
  cell can it be reached optimally. Its diagonal d + p is then explored too;
* moving diagonally there are no forced neighbours (both orthogonal cells must be
  free to move at all, so every side cell is reached at least as cheaply
  without the current cell); a diagonal jump stops where one of its two straight
  component jumps finds a jump point.

Jump points are expanded with A* (octile heuristic) and the returned path is the
full cell-centre sequence between them, in metres in the projected body frame.
``time_limit_s`` as for :class:`~.astar.AStar` (checked at every jump point).
"""

from __future__ import annotations

import heapq
import math
import time
from typing import cast

from .astar import SQRT2, check_time_limit, deadline_of, flat_problem, flat_to_centres, timed_out
from .base import Planner, Search


class JPS(Planner):
    """Jump point search on the 8-connected no-corner-cutting grid; optimal like A*."""

    name = "jps"

    def __init__(self, time_limit_s: float | None = None, **base) -> None:
        super().__init__(**base)
        self.time_limit_s = check_time_limit(time_limit_s)

    def _search(self, traversable, start_cell, goal_cell, grid) -> Search:
        deadline = deadline_of(self.time_limit_s)
        trav, width, start, goal, h = flat_problem(traversable, start_cell, goal_cell, grid)
        res = grid.resolution
        perps = {1: (width, -width), -1: (width, -width), width: (1, -1), -width: (1, -1)}

        def straight(n: int, d: int) -> int:
            """Jump from n in straight direction d: the jump point reached, or -1."""
            p1, p2 = perps[d]
            c = n + d
            while trav[c]:
                if c == goal:
                    return c
                back = c - d
                if (trav[c + p1] and not trav[back + p1]) or (trav[c + p2] and not trav[back + p2]):
                    return c
                c += d
            return -1

        def diagonal(n: int, dv: int, dh: int) -> int:
            """Jump from n diagonally (vertical part dv, horizontal part dh): jump point or -1."""
            d = dv + dh
            c = n
            while trav[c + dv] and trav[c + dh] and trav[c + d]:
                c += d
                if c == goal or straight(c, dv) >= 0 or straight(c, dh) >= 0:
                    return c
            return -1

        def successors(n: int, direction: tuple[int, int] | None) -> list[int]:
            """Jump points reachable from n, given the (dv, dh) of the move that reached it."""
            if direction is None:
                dirs = [(dv, dh) for dv in (-width, 0, width) for dh in (-1, 0, 1) if dv or dh]
            else:
                dv, dh = direction
                if dv and dh:
                    dirs = [(dv, 0), (0, dh), (dv, dh)]
                else:
                    d = dv + dh
                    dirs = [direction]
                    for p in perps[d]:
                        if trav[n + p] and not trav[n - d + p]:  # forced neighbour n + p
                            side = (p, 0) if abs(p) == width else (0, p)
                            diag = (dv + side[0], dh + side[1])
                            dirs.extend([side, diag])
            found = []
            for dv, dh in dirs:
                j = diagonal(n, dv, dh) if (dv and dh) else straight(n, dv + dh)
                if j >= 0:
                    found.append(j)
            return found

        g = {start: 0.0}
        parent = {start: -1}
        came: dict[int, tuple[int, int] | None] = {start: None}
        closed = set()
        heap = [(h[start], h[start], start)]
        expansions = 0
        while heap:
            _, _, i = heapq.heappop(heap)
            if i in closed:
                continue
            closed.add(i)
            expansions += 1
            if i == goal:
                break
            if time.perf_counter() > deadline:  # every jump point: each one scans whole lines
                return timed_out(cast(float, self.time_limit_s), expansions)  # a finite deadline: a limit is set
            ri, ci = divmod(i, width)
            for j in successors(i, came[i]):
                if j in closed:
                    continue
                rj, cj = divmod(j, width)
                dr, dc = abs(rj - ri), abs(cj - ci)
                gj = g[i] + res * (max(dr, dc) + (SQRT2 - 1.0) * min(dr, dc))
                if gj < g.get(j, math.inf):
                    g[j] = gj
                    parent[j] = i
                    came[j] = ((rj > ri) - (rj < ri)) * width, (cj > ci) - (cj < ci)
                    heapq.heappush(heap, (gj + h[j], h[j], j))
        if goal not in closed:
            return Search(None, expansions)
        jumps = [goal]
        while jumps[-1] != start:
            jumps.append(parent[jumps[-1]])
        jumps.reverse()
        cells = [start]
        for a, b in zip(jumps[:-1], jumps[1:]):
            (ra, ca), (rb, cb) = divmod(a, width), divmod(b, width)
            step = ((rb > ra) - (rb < ra)) * width + (cb > ca) - (cb < ca)
            cells.extend(a + k * step for k in range(1, max(abs(rb - ra), abs(cb - ca)) + 1))
        return Search(flat_to_centres(cells, width, grid), expansions)
