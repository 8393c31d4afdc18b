"""Probabilistic roadmap (Kavraki, Svestka, Latombe & Overmars 1996), seeded and bounded.

Samples are drawn uniformly over the traversable area (a uniformly chosen
traversable cell, then a uniform point inside it). The roadmap joins every node
(start and goal cell centres included) to its ``k`` nearest neighbours within
``max_edge_m``; the start-goal segment is always tried. Every edge is
collision-checked at cell resolution (all the cells its supercover touches must
be traversable, see :mod:`..path`). The shortest roadmap path comes from
Dijkstra. When the roadmap does not join start and goal, another batch of
samples is added, up to ``max_samples`` or ``time_limit_s``.

Deterministic for a given ``seed`` (a fresh generator per plan call) unless the
time limit cuts a plan short. Metres in the projected body frame.
"""

from __future__ import annotations

import heapq
import math
import time

import numpy as np

from ...errors import UsageError
from ..path import pad_mask, segments_free
from .base import Planner, Search


def sample_free_points(
    rng: np.random.Generator, free_rows: np.ndarray, free_cols: np.ndarray, grid, count: int
) -> np.ndarray:
    """``count`` points (metres) uniform over the traversable cells (row, col lists)."""
    k = rng.integers(len(free_rows), size=count)
    jitter = rng.random((count, 2))
    return np.stack(
        [
            grid.x_min + (free_rows[k] + jitter[:, 0]) * grid.resolution,
            grid.y_min + (free_cols[k] + jitter[:, 1]) * grid.resolution,
        ],
        axis=1,
    )


class PRM(Planner):
    """Seeded PRM with k-nearest connections, cell-resolution edge checks and Dijkstra."""

    name = "prm"

    def __init__(
        self,
        samples: int = 300,
        k: int = 10,
        max_edge_m: float = 3.0,
        max_samples: int = 1200,
        seed: int = 0,
        time_limit_s: float = 0.5,
        **base,
    ) -> None:
        super().__init__(**base)
        if samples < 1 or max_samples < samples:
            raise UsageError(f"PRM needs 1 <= samples <= max_samples, got {samples} and {max_samples}")
        if k < 1 or not max_edge_m > 0 or not time_limit_s > 0:
            raise UsageError("PRM needs k >= 1, max_edge_m > 0 and time_limit_s > 0")
        self.samples, self.k, self.max_edge_m = int(samples), int(k), float(max_edge_m)
        self.max_samples, self.seed, self.time_limit_s = int(max_samples), int(seed), float(time_limit_s)

    def _search(self, traversable, start_cell, goal_cell, grid) -> Search:
        t0 = time.perf_counter()
        rng = np.random.default_rng(self.seed)
        free_rows, free_cols = np.nonzero(traversable)
        trav = pad_mask(traversable, outside=False)
        ends = grid.cell_centres(np.array([start_cell[0], goal_cell[0]]), np.array([start_cell[1], goal_cell[1]]))
        nodes = ends
        drawn = 0
        while True:
            batch = min(self.samples, self.max_samples - drawn)
            nodes = np.vstack([nodes, sample_free_points(rng, free_rows, free_cols, grid, batch)])
            drawn += batch
            path = self._roadmap_path(nodes, trav, grid)
            if path is not None:
                return Search(nodes[path], drawn)
            if drawn >= self.max_samples:
                return Search(None, drawn, f"roadmap of {drawn} samples does not join start and goal")
            if time.perf_counter() - t0 > self.time_limit_s:
                return Search(None, drawn, f"time limit {self.time_limit_s:g} s reached after {drawn} samples")

    def _roadmap_path(self, nodes: np.ndarray, trav_padded: np.ndarray, grid) -> list[int] | None:
        """Node indices of the shortest roadmap path from node 0 (start) to node 1 (goal), or None."""
        n = len(nodes)
        d2 = ((nodes[:, None, :] - nodes[None, :, :]) ** 2).sum(axis=2)
        np.fill_diagonal(d2, np.inf)
        k = min(self.k, n - 1)
        nearest = np.argpartition(d2, k - 1, axis=1)[:, :k]
        i = np.repeat(np.arange(n), k)
        j = nearest.ravel()
        keep = d2[i, j] <= self.max_edge_m**2
        i, j = i[keep], j[keep]
        pairs = np.unique(np.stack([np.minimum(i, j), np.maximum(i, j)], axis=1), axis=0)
        pairs = np.vstack([[[0, 1]], pairs]) if not ((pairs[:, 0] == 0) & (pairs[:, 1] == 1)).any() else pairs
        free = segments_free(trav_padded, grid, nodes[pairs[:, 0]], nodes[pairs[:, 1]])
        pairs = pairs[free]
        length = np.sqrt(d2[pairs[:, 0], pairs[:, 1]]).tolist()
        adjacency: list[list[tuple[int, float]]] = [[] for _ in range(n)]
        for (a, b), w in zip(pairs.tolist(), length):
            adjacency[a].append((b, w))
            adjacency[b].append((a, w))
        return _dijkstra(adjacency, 0, 1)


def _dijkstra(adjacency: list[list[tuple[int, float]]], source: int, target: int) -> list[int] | None:
    """Shortest path (node list) on a weighted adjacency list, or None when target is unreachable."""
    dist = [math.inf] * len(adjacency)
    parent = [-1] * len(adjacency)
    dist[source] = 0.0
    heap = [(0.0, source)]
    done = bytearray(len(adjacency))
    while heap:
        d, u = heapq.heappop(heap)
        if done[u]:
            continue
        done[u] = 1
        if u == target:
            break
        for v, w in adjacency[u]:
            nd = d + w
            if nd < dist[v]:
                dist[v] = nd
                parent[v] = u
                heapq.heappush(heap, (nd, v))
    if not done[target]:
        return None
    path = [target]
    while path[-1] != source:
        path.append(parent[path[-1]])
    return path[::-1]
