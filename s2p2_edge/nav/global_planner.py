"""The global planner of the map-based framework (S2P2 Sec. III-D): a collision-free world path.

Frames and units: the world frame (x, y on the ground; metres). The planner runs one of
the PPG planners (:mod:`s2p2_edge.ppg.planners`, A* / JPS / PRM) on the map's inflated
costmap (:meth:`OccupancyMap.to_costmap`: obstacles grown by the robot's radius
``inflate_m``, unknown space never traversable), so it plans for a point robot.

Differences from the PPG's own fallbacks, for a global goal:

* the goal is never replaced: a goal off the map, in an obstacle, in unknown space or
  inside the inflated band around an obstacle gives ``ok=False`` and a reason;
* the start may be snapped by at most ``max_start_snap_m`` (0.5 m): the robot standing
  close to a wall has its own cell inside the inflated band. The snap is a straight
  segment from the start to the nearest traversable cell that crosses no obstacle cell of
  the *raw* map (the PPG's rule, applied with the inflated band counted as passable on
  that one segment). Every other segment is collision-free on the inflated costmap;
* PRM's sample count scales with the map (see :class:`GlobalPlanner`);
* the path is shortened (``smooth=True``) by greedy line-of-sight shortcuts on the
  inflated costmap, which removes the grid planners' staircases;
* every planner is bounded in time by ``time_limit_s`` (2 s by default): A* and JPS check
  it during the search, PRM between its sample batches. A plan cut short gives
  ``ok=False`` with ``code`` 'timed_out'. Memory is bounded by the map (its costmap and the
  search's per-cell arrays) and PRM's ``max_samples``, never by how far a goal lies: a start
  or goal off the map is refused before anything is allocated for it.

A failed plan says why twice: ``reason`` in words, ``code`` as one of :data:`CODES` (what
:class:`~.navigator.Navigator` turns into typed :class:`~.navigator.RouteError` subclasses).

Costmaps are cached per map object (maps compare by identity and are read-only).
"""

from __future__ import annotations

import math
import numbers
import time
import weakref
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, cast

import numpy as np

from ..errors import UsageError
from ..geometry import FREE, OCCUPIED, UNKNOWN, Pose2D
from ..ppg.costmap import Costmap
from ..ppg.path import pad_mask, path_collision_free, path_length, segments_free
from ..ppg.planners import make_planner
from .maps import OccupancyMap

if TYPE_CHECKING:
    from ..ppg.planners.base import Planner

KINDS = ("prm", "astar", "jps")
#: ``GlobalPath.code`` of a failed plan: what was wrong, in a word a program can test.
CODES = (
    "invalid_start",
    "invalid_goal",
    "start_off_map",
    "start_occupied",
    "start_blocked",
    "goal_off_map",
    "goal_occupied",
    "goal_unknown",
    "goal_near_obstacle",
    "no_path",
    "timed_out",
    "internal",
)
#: The default time budget of one plan, seconds.
DEFAULT_TIME_LIMIT_S = 2.0


def format_xy(x: float, y: float) -> str:
    """'(x, y)' for messages: centimetres for map-sized values, 3 significant digits for absurd ones."""
    return "(" + ", ".join(f"{v:.2f}" if abs(v) < 1e6 else f"{v:.3g}" for v in (x, y)) + ")"


@dataclass
class GlobalPath:
    """A world-frame path: ``points`` (N >= 2, 2) metres from the start to the goal; empty when not ok."""

    ok: bool
    points: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    reason: str = ""  # why not ok; '' when ok
    code: str = ""  # why not ok, one of CODES; '' when ok
    length: float = math.inf  # metres (inf when not ok)
    start_snapped: bool = False  # the first segment joins a start inside the inflated band
    planner: str = ""
    time_s: float = 0.0


@dataclass
class _MapCosts:
    costmap: Costmap  # the inflated costmap (what "collision-free" means)
    planning: Costmap  # the same, with the inflated band (not the raw obstacles) UNKNOWN: for start snapping
    planner: Planner | None  # the PPG planner configured for this map (set by GlobalPlanner._costs)


class GlobalPlanner:
    """Plans world paths on an :class:`OccupancyMap` with a PPG planner.

    ``kind``: 'prm' (the paper's choice), 'astar' or 'jps'. ``inflate_m``: the robot's
    radius (metres). ``seed``: PRM's sampling seed (deterministic per seed unless the time
    limit cuts a plan short). ``max_start_snap_m``: how far the start may be moved onto
    traversable space. ``smooth``: shortcut the path (see the module docstring).

    PRM sample rule: a batch of ``ceil(samples_per_m2 * A)`` samples, A the traversable
    area of the inflated costmap in square metres, clipped to [``min_samples``,
    ``max_batch``]; when that roadmap does not join start and goal, further batches are
    added up to ``max_samples`` in all or until ``time_limit_s`` (checked between batches).
    The defaults (4 per m^2, 300..1500 per batch, 3000 in all) keep about the PPG's
    roadmap density (300 samples on its 10 m x 10 m costmap) on a room and cap the memory
    (PRM's distance matrix is quadratic in the node count) and time on a 40 m plaza.

    ``time_limit_s`` (default 2 s) bounds every kind: A* and JPS stop searching past it, PRM
    adds no batch past it; the plan then fails with ``code`` 'timed_out'.
    """

    # set by __init__ (declared for the type checker, which cannot infer them past its numbers.Real check)
    kind: str
    inflate_m: float
    seed: int
    max_start_snap_m: float
    smooth: bool
    samples_per_m2: float
    min_samples: int
    max_batch: int
    max_samples: int
    time_limit_s: float
    k: int
    max_edge_m: float

    def __init__(
        self,
        kind: str = "prm",
        inflate_m: float = 0.5,
        seed: int = 0,
        max_start_snap_m: float = 0.5,
        smooth: bool = True,
        samples_per_m2: float = 4.0,
        min_samples: int = 300,
        max_batch: int = 1500,
        max_samples: int = 3000,
        time_limit_s: float = DEFAULT_TIME_LIMIT_S,
        k: int = 10,
        max_edge_m: float = 3.0,
    ) -> None:
        if kind not in KINDS:
            raise UsageError(f"unknown global planner {kind!r}; expected one of {', '.join(KINDS)}")
        if not (inflate_m >= 0 and math.isfinite(inflate_m)):
            raise UsageError(f"inflate_m must be finite and >= 0, got {inflate_m}")
        if not (max_start_snap_m >= 0 and math.isfinite(max_start_snap_m)):
            raise UsageError(f"max_start_snap_m must be finite and >= 0, got {max_start_snap_m}")
        if not (samples_per_m2 > 0 and 1 <= min_samples <= max_batch <= max_samples):
            raise UsageError("PRM sampling needs samples_per_m2 > 0 and 1 <= min_samples <= max_batch <= max_samples")
        if not (isinstance(time_limit_s, numbers.Real) and 0 < time_limit_s < math.inf):
            raise UsageError(f"time_limit_s must be a positive, finite number of seconds, got {time_limit_s!r}")
        self.kind, self.inflate_m, self.seed = kind, float(inflate_m), int(seed)
        self.max_start_snap_m, self.smooth = float(max_start_snap_m), bool(smooth)
        self.samples_per_m2, self.min_samples, self.max_batch = float(samples_per_m2), int(min_samples), int(max_batch)
        self.max_samples, self.time_limit_s, self.k, self.max_edge_m = (
            int(max_samples),
            float(time_limit_s),
            int(k),
            float(max_edge_m),
        )
        self._cache: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()

    # -- costmaps -----------------------------------------------------------------------

    def costmap(self, occupancy_map: OccupancyMap) -> Costmap:
        """The inflated costmap the planner plans on (cached per map; do not modify it)."""
        return self._costs(occupancy_map).costmap

    def prm_samples(self, occupancy_map: OccupancyMap) -> int:
        """PRM's batch size for this map (see the class docstring)."""
        area = float(np.count_nonzero(self.costmap(occupancy_map).traversable)) * occupancy_map.resolution**2
        return int(min(max(math.ceil(self.samples_per_m2 * area), self.min_samples), self.max_batch))

    def _costs(self, occupancy_map: OccupancyMap) -> _MapCosts:
        if not isinstance(occupancy_map, OccupancyMap):
            raise UsageError(f"GlobalPlanner.plan needs an OccupancyMap, got {type(occupancy_map).__name__}")
        entry = self._cache.get(occupancy_map)
        if entry is None:
            inflated = occupancy_map.to_costmap(self.inflate_m)
            planning = inflated.cells.copy()
            planning[(inflated.cells == OCCUPIED) & (occupancy_map.cells != OCCUPIED)] = UNKNOWN
            entry = _MapCosts(inflated, Costmap(occupancy_map.grid, planning), None)
            self._cache[occupancy_map] = entry
            entry.planner = self._make_planner(occupancy_map)
        return entry

    def _make_planner(self, occupancy_map: OccupancyMap):
        if self.kind != "prm":
            return make_planner(self.kind, max_start_snap_m=self.max_start_snap_m, time_limit_s=self.time_limit_s)
        batch = self.prm_samples(occupancy_map)
        return make_planner(
            "prm",
            samples=batch,
            max_samples=max(batch, self.max_samples),
            seed=self.seed,
            time_limit_s=self.time_limit_s,
            k=self.k,
            max_edge_m=self.max_edge_m,
            max_start_snap_m=self.max_start_snap_m,
        )

    # -- planning -----------------------------------------------------------------------

    def plan(self, occupancy_map: OccupancyMap, start: Pose2D, goal: Pose2D) -> GlobalPath:
        """A collision-free path from ``start`` to ``goal`` (world poses; headings are not used)."""
        t0 = time.perf_counter()
        result = self._plan(occupancy_map, start, goal)
        result.planner = self.kind
        result.time_s = time.perf_counter() - t0
        return result

    def _plan(self, occupancy_map: OccupancyMap, start: Pose2D, goal: Pose2D) -> GlobalPath:
        costs = self._costs(occupancy_map)
        for name, pose in (("start", start), ("goal", goal)):
            if not isinstance(pose, Pose2D) or not all(math.isfinite(v) for v in (pose.x, pose.y, pose.theta)):
                return GlobalPath(
                    False, reason=f"invalid {name}: {pose!r} (a finite Pose2D is needed)", code=f"invalid_{name}"
                )
        code, goal_problem = self._point_problem(occupancy_map, costs.costmap, goal, "goal", check_inflated=True)
        if goal_problem:
            return GlobalPath(False, reason=goal_problem, code=code)
        code, start_problem = self._point_problem(occupancy_map, costs.costmap, start, "start", check_inflated=False)
        if start_problem:
            return GlobalPath(False, reason=start_problem, code=code)

        # _costs() sets the planner of every entry it returns
        result = cast("Planner", costs.planner).plan(costs.planning, (start.x, start.y), (goal.x, goal.y))
        if not result.ok:
            if "time limit" in result.reason:
                code = "timed_out"
            elif result.reason.startswith("start not connected"):
                code = "start_blocked"
            else:
                code = "no_path"
            return GlobalPath(False, reason=result.reason, code=code, start_snapped=result.start_snapped)
        if result.goal_replaced:  # cannot happen after the goal checks; never hand out another goal
            return GlobalPath(False, reason="no path (the planner replaced the goal)", code="internal")
        path = np.asarray(result.path, dtype=np.float64)
        if self.smooth:
            path = shortcut(path, costs.costmap, keep_first_segment=result.start_snapped)
        if result.start_snapped:
            # the first segment may cross the inflated band (never a raw obstacle), the rest may not
            valid = path_collision_free(costs.planning, path, allow_unknown_first_segment=True) and path_collision_free(
                costs.costmap, path[1:]
            )
        else:
            valid = path_collision_free(costs.costmap, path)
        if not valid:  # a bug, not a situation: say so rather than hand out a colliding path
            return GlobalPath(False, reason="internal error: the planned path is not collision-free", code="internal")
        return GlobalPath(True, points=path, length=path_length(path), start_snapped=result.start_snapped)

    def _point_problem(
        self, occupancy_map: OccupancyMap, costmap: Costmap, pose: Pose2D, name: str, check_inflated: bool
    ) -> tuple[str, str]:
        """(code, why) ``pose`` cannot be a start / goal; ('', '') when it can."""
        grid = occupancy_map.grid
        where = f"{name} {format_xy(pose.x, pose.y)}"
        # in floats first: a far-off point must not reach an integer cast (1e300 m overflows int64)
        u = (pose.x - grid.x_min) / grid.resolution
        v = (pose.y - grid.y_min) / grid.resolution
        if not (0.0 <= u < grid.rows and 0.0 <= v < grid.cols):
            return (
                f"{name}_off_map",
                f"{where} is off the map (x {grid.x_min:.2f}..{grid.x_max:.2f}, y {grid.y_min:.2f}..{grid.y_max:.2f})",
            )
        row, col = min(int(math.floor(u)), grid.rows - 1), min(int(math.floor(v)), grid.cols - 1)
        raw = int(occupancy_map.cells[row, col])
        if raw == OCCUPIED:
            return (f"{name}_occupied", f"{where} is inside an obstacle")
        if raw == UNKNOWN and check_inflated:
            return (f"{name}_unknown", f"{where} is in unknown space")
        if check_inflated and costmap.cells[row, col] != FREE:
            return (
                f"{name}_near_obstacle",
                f"{where} is within the robot radius ({self.inflate_m:g} m) of an "
                f"obstacle; choose a goal farther from obstacles",
            )
        return "", ""


def shortcut(path: np.ndarray, costmap: Costmap, keep_first_segment: bool = False) -> np.ndarray:
    """Greedy line-of-sight shortening: from each kept point, jump to the farthest later point it sees.

    "Sees" means the segment is collision-free on ``costmap`` (traversable cells only, the
    supercover check of :mod:`s2p2_edge.ppg.path`). The ends are kept; with
    ``keep_first_segment`` so is the first segment (a snapped start's link). Never longer
    than ``path``, and collision-free wherever ``path`` is.
    """
    pts = np.asarray(path, dtype=np.float64).reshape(-1, 2)
    if keep_first_segment and len(pts) > 2:
        return np.vstack([pts[:1], shortcut(pts[1:], costmap)])
    if len(pts) <= 2:
        return pts
    # Candidates: the points where the path turns (and the end); the next point is the fallback,
    # so a segment of the input is kept whenever no candidate beyond it is in sight.
    d = np.diff(pts, axis=0)
    cross = d[:-1, 0] * d[1:, 1] - d[:-1, 1] * d[1:, 0]
    dot = (d[:-1] * d[1:]).sum(axis=1)
    turns = np.flatnonzero(np.concatenate([[False], (np.abs(cross) > 1e-12) | (dot <= 0), [True]]))
    trav = pad_mask(costmap.traversable, outside=False)
    out = [pts[0]]
    i = 0
    while i < len(pts) - 1:
        later = turns[turns > i]
        free = segments_free(trav, costmap.grid, np.repeat(pts[i][None], len(later), axis=0), pts[later])
        j = int(later[free].max()) if free.any() else i + 1
        out.append(pts[j])
        i = j
    return np.array(out)
