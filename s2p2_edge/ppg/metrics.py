"""The paper's metrics: success rate (SR), turning cost (TC), and Birk's costmap distance.

* A path **succeeds** when its last node lies within ``goal_tolerance_m`` of the input goal
  (not of a fallback goal) and no segment, from the robot at the origin through every node,
  passes through an OCCUPIED cell of the ground-truth costmap. The ground-truth costmap is
  inflated by the robot's radius like Algorithm 1 (``build.truth_costmap``), so "no
  occupied cell" means the wheelchair's footprint touches no obstacle.
* **TC** is :func:`path.turning_cost` on the 25 nodes.
* **Costmap distance** (Birk 1996, in the form of Birk and Carpin's picture distance): for
  each class (free, occupied), the mean distance in metres from every cell of that class in
  one map to the nearest cell of the same class in the other, summed over both directions
  and both classes. 0 for identical maps; it grows as the perceived map drifts from the truth.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..geometry import FREE, OCCUPIED
from .costmap import Costmap
from .path import pad_mask, segments_free, turning_cost


@dataclass(frozen=True)
class PathScore:
    success: bool
    collision: bool
    reached: bool
    turning_cost: float


def score_path(nodes: np.ndarray, goal, truth: Costmap, goal_tolerance_m: float = 0.5, start=(0.0, 0.0)) -> PathScore:
    """Success, collision and TC of a 25-node path against the ground-truth costmap."""
    pts = np.asarray(nodes, dtype=np.float64).reshape(-1, 2)
    if len(pts) == 0 or not np.all(np.isfinite(pts)):
        return PathScore(False, False, False, float("nan"))
    chain = np.vstack([np.asarray(start, dtype=np.float64)[None, :2], pts])
    clear = pad_mask(truth.cells != OCCUPIED, outside=True)
    collision = not bool(segments_free(clear, truth.grid, chain[:-1], chain[1:]).all())
    goal = np.asarray(goal, dtype=np.float64).ravel()
    reached = bool(np.hypot(*(pts[-1] - goal[:2])) <= goal_tolerance_m)
    theta = float(goal[2]) if len(goal) > 2 else None
    return PathScore(reached and not collision, collision, reached, turning_cost(pts, start, theta))


def _class_distance(a: np.ndarray, b: np.ndarray, resolution: float) -> float:
    """Mean distance (metres) from the True cells of ``a`` to the nearest True cell of ``b``."""
    if not a.any():
        return 0.0
    if not b.any():
        return float(np.hypot(*a.shape) * resolution)  # nothing to match: the largest distance on the map
    dist = cv2.distanceTransform((~b).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    return float(dist[a].mean() * resolution)


def costmap_distance(perceived: Costmap, truth: Costmap) -> float:
    """Birk's costmap distance between two costmaps on the same grid, in metres."""
    if perceived.grid != truth.grid:
        raise ValueError("costmaps must share one grid")
    res = truth.grid.resolution
    total = 0.0
    for value in (FREE, OCCUPIED):
        p, t = perceived.cells == value, truth.cells == value
        total += _class_distance(p, t, res) + _class_distance(t, p, res)
    return total


@dataclass
class Tally:
    """Running SR (over every sample, a failed plan counting as a failure) and mean TC over every planned path."""

    total: int = 0
    successes: int = 0
    tc_sum: float = 0.0
    tc_count: int = 0

    def add(self, score: PathScore | None) -> None:
        self.total += 1
        if score is None:
            return
        if score.success:
            self.successes += 1
        if np.isfinite(score.turning_cost):
            self.tc_sum += score.turning_cost
            self.tc_count += 1

    @property
    def success_rate(self) -> float:
        return self.successes / self.total if self.total else float("nan")

    @property
    def mean_turning_cost(self) -> float:
        return self.tc_sum / self.tc_count if self.tc_count else float("nan")
