"""RRT* (Karaman & Frazzoli 2011), seeded and bounded.

Each iteration draws a sample (the goal with probability ``goal_bias``, else a
uniform point of the traversable area), steers from the nearest tree node
towards it by at most ``step_m``, picks the cheapest collision-free parent among
the nodes within the near radius ``r = min(gamma * sqrt(log n / n), step_m)``
and rewires those neighbours through the new node where that is cheaper (costs
are propagated to the rewired subtrees). ``gamma`` defaults to 1.1 times the
theoretical lower bound ``2 * sqrt(1.5 * A / pi)`` for the traversable area A.
Every edge is collision-checked at cell resolution (all the cells its supercover
touches must be traversable, see :mod:`..path`). New nodes within ``step_m`` of
the goal are linked to it when the segment is free; after the first link the
search continues for ``improve_iter`` iterations to improve the cost, bounded in
all by ``max_iter`` iterations and ``time_limit_s``. The best linked node gives
the path.

Deterministic for a given ``seed`` (a fresh generator per plan call) unless the
time limit cuts a plan short. Metres in the projected body frame.
"""

from __future__ import annotations

import math
import time

import numpy as np

from ...errors import UsageError
from ..path import pad_mask, segment_free_flat
from .base import Planner, Search


class RRTStar(Planner):
    """Seeded RRT* with near-radius rewiring and cell-resolution edge checks."""

    name = "rrtstar"

    def __init__(
        self,
        max_iter: int = 1500,
        improve_iter: int = 300,
        step_m: float = 1.0,
        goal_bias: float = 0.1,
        gamma: float | None = None,
        seed: int = 0,
        time_limit_s: float = 0.5,
        **base,
    ) -> None:
        super().__init__(**base)
        if max_iter < 1 or improve_iter < 0:
            raise UsageError(f"RRT* needs max_iter >= 1 and improve_iter >= 0, got {max_iter}, {improve_iter}")
        if not step_m > 0 or not 0.0 <= goal_bias <= 1.0 or not time_limit_s > 0:
            raise UsageError("RRT* needs step_m > 0, 0 <= goal_bias <= 1 and time_limit_s > 0")
        if gamma is not None and not gamma > 0:
            raise UsageError(f"RRT* gamma must be > 0, got {gamma}")
        self.max_iter, self.improve_iter, self.step_m = int(max_iter), int(improve_iter), float(step_m)
        self.goal_bias, self.gamma, self.seed = float(goal_bias), gamma, int(seed)
        self.time_limit_s = float(time_limit_s)

    def _search(self, traversable, start_cell, goal_cell, grid) -> Search:
        # Internally everything is in cell units (u = (x - x_min) / res, v likewise), costs too.
        t0 = time.perf_counter()
        rng = np.random.default_rng(self.seed)
        res = grid.resolution
        free_rows, free_cols = np.nonzero(traversable)
        free = pad_mask(traversable, outside=False)
        width = free.shape[1]
        free = free.ravel().tolist()
        start = np.array([start_cell[0] + 0.5, start_cell[1] + 0.5])
        goal = np.array([goal_cell[0] + 0.5, goal_cell[1] + 0.5])
        gamma = self.gamma / res if self.gamma is not None else 1.1 * 2.0 * math.sqrt(1.5 * len(free_rows) / math.pi)
        step = self.step_m / res

        k = rng.integers(len(free_rows), size=self.max_iter)
        samples = np.stack([free_rows[k], free_cols[k]], axis=1) + rng.random((self.max_iter, 2))
        samples[rng.random(self.max_iter) < self.goal_bias] = goal
        nodes = np.empty((self.max_iter + 1, 2))
        cost = np.empty(self.max_iter + 1)
        nodes[0], cost[0] = start, 0.0
        parent: list[int]
        children: list[list[int]]
        parent, children = [-1], [[]]
        n = 1
        goal_links: list[tuple[int, float]] = []  # (node, distance to the goal)
        first_link = None
        timed_out = False
        iterations = 0
        for it in range(self.max_iter):
            if first_link is not None and it - first_link >= self.improve_iter:
                break
            if it % 32 == 0 and time.perf_counter() - t0 > self.time_limit_s:
                timed_out = True
                break
            iterations = it + 1
            q = samples[it]
            d2 = ((nodes[:n] - q) ** 2).sum(axis=1)
            i_near = int(np.argmin(d2))
            dist = math.sqrt(d2[i_near])
            if dist < 1e-9:
                continue
            new = nodes[i_near] + (q - nodes[i_near]) * min(1.0, step / dist)
            nu, nv = float(new[0]), float(new[1])
            pu, pv = nodes[i_near].tolist()
            if not segment_free_flat(free, width, pu, pv, nu, nv):
                continue
            radius = min(gamma * math.sqrt(math.log(n + 1) / (n + 1)), step)
            dn = np.sqrt(((nodes[:n] - new) ** 2).sum(axis=1))
            near = np.flatnonzero(dn <= radius)
            via = cost[near] + dn[near]
            # cheapest collision-free parent: try the near nodes by cost until one is free
            best, best_cost = i_near, cost[i_near] + dn[i_near]
            for j in near[np.argsort(via)].tolist():
                cj = cost[j] + dn[j]
                if cj >= best_cost:
                    break
                if segment_free_flat(free, width, nodes[j, 0], nodes[j, 1], nu, nv):
                    best, best_cost = j, cj
                    break
            nodes[n], cost[n] = new, best_cost
            parent.append(best)
            children.append([])
            children[best].append(n)
            self._rewire(n, near, dn[near], cost, parent, children, nodes, free, width)
            n += 1
            dg = math.hypot(nu - goal[0], nv - goal[1])
            if dg <= step and segment_free_flat(free, width, nu, nv, goal[0], goal[1]):
                goal_links.append((n - 1, dg))
                if first_link is None:
                    first_link = it
        if not goal_links:
            why = f"time limit {self.time_limit_s:g} s reached" if timed_out else "iteration budget spent"
            return Search(None, iterations, f"{why} after {iterations} samples without reaching the goal")
        end, dg = min(goal_links, key=lambda link: cost[link[0]] + link[1])
        chain = [end]
        while parent[chain[-1]] >= 0:
            chain.append(parent[chain[-1]])
        points = nodes[chain[::-1]]
        if dg > 0.0:
            points = np.vstack([points, goal[None, :]])
        return Search(np.column_stack([grid.x_min + points[:, 0] * res, grid.y_min + points[:, 1] * res]), iterations)

    @staticmethod
    def _rewire(
        new: int,
        near: np.ndarray,
        dist: np.ndarray,
        cost: np.ndarray,
        parent: list[int],
        children: list[list[int]],
        nodes: np.ndarray,
        free: list,
        width: int,
    ) -> None:
        """Re-parent the near nodes onto ``new`` where that is cheaper and the edge is free."""
        nu, nv = float(nodes[new, 0]), float(nodes[new, 1])
        better = cost[new] + dist < cost[near] - 1e-12
        for j, d in zip(near[better].tolist(), dist[better].tolist()):
            through = cost[new] + d
            if through >= cost[j] - 1e-12:  # an earlier rewire this round already lowered it
                continue
            if not segment_free_flat(free, width, nodes[j, 0], nodes[j, 1], nu, nv):
                continue
            children[parent[j]].remove(j)
            parent[j] = new
            children[new].append(j)
            delta = through - cost[j]
            stack = [j]
            while stack:
                u = stack.pop()
                cost[u] += delta
                stack.extend(children[u])
