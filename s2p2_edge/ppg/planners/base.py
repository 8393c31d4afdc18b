"""The planner interface: one template method that validates, applies the paper's fallbacks and times.

Frames and units: the projected body frame ``pb`` (x forward, y left, metres; the
robot at the origin facing +x). A costmap's traversable cells (only FREE ones) are
where the robot's reference point may be; obstacles are already inflated by the
robot's radius, so every planner plans for a point robot.

:meth:`Planner.plan` does, identically for every planner:

1. validation: non-finite or malformed start / goal -> ``ok=False`` ('invalid start',
   'invalid goal'); never an exception for a bad situation;
2. the goal fallback (the paper's): a goal outside the traversable cells (in an
   obstacle, in unknown space, off the grid, behind the camera) is replaced by the
   centre of the traversable cell nearest to it (Euclidean distance from the goal
   point to cell centres, ties to the lowest row-major index); none -> 'no free space';
3. start snapping: a start outside the traversable cells (usually: the camera does
   not see the ground right in front of the robot) is snapped to the nearest
   traversable cell within ``max_start_snap_m`` whose straight connection from the
   true start crosses no OCCUPIED cell (UNKNOWN and off-grid cells are allowed on
   this one segment); cells from which the goal is reachable are preferred, so a
   speck of free space next to the robot does not hide the real free area;
4. a connectivity test (4-connected components, which is exactly the connectivity of
   the 8-connected no-corner-cutting graph): different components -> 'no path', or,
   with the option ``reachable_goal``, the goal is replaced by the traversable cell
   nearest to the requested goal among those reachable from the start (a label
   generator's choice: it always gets a path when the start connects anywhere);
5. the planner's :meth:`Planner._search` from the start cell to the goal cell;
6. result assembly: the path begins at the true start and ends at the goal point
   when it was not replaced (else at the replacement cell's centre). An unsnapped
   start / unreplaced goal takes the place of the search's end cell centre when the
   adjusted segment stays collision-free (always so for A* and JPS), else it is
   joined to that centre; a snapped start is joined to the snapped cell's centre.

Every path passes ``path.path_collision_free(costmap, path,
allow_unknown_first_segment=result.start_snapped)``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import TypedDict

import cv2
import numpy as np

from ...errors import UsageError
from ...geometry import OCCUPIED, GridSpec, Pose2D
from ...outcomes import Outcome
from ..path import pad_mask, path_length, segments_free

DEFAULT_MAX_START_SNAP_M = 2.0


@dataclass
class PlanResult:
    """The outcome of one plan, in the projected body frame (metres, radians, seconds).

    ``path`` (M >= 2, 2) runs from the true start to ``goal``, the goal actually
    planned to (the requested one, or its replacement when ``goal_replaced``);
    it is empty (0, 2) when not ``ok``, and ``reason`` says why ('' when ok), ``code`` in a word
    (:class:`~s2p2_edge.outcomes.Outcome`).
    ``cost`` is the path length (inf when not ok); ``expansions`` counts nodes
    expanded (A*: cells, JPS: jump points) or samples drawn (PRM, RRT*).
    ``goal_theta`` is the requested goal heading when one was given (for the
    turning cost), else None.
    """

    ok: bool
    path: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    reason: str = ""  # why not ok; '' when ok
    code: Outcome = Outcome.OK  # why not ok, typed
    cost: float = math.inf  # path length in metres (inf when not ok)
    goal: np.ndarray = field(default_factory=lambda: np.full(2, np.nan))  # (2,) goal planned to
    goal_replaced: bool = False
    start_snapped: bool = False
    expansions: int = 0  # nodes expanded (A*, JPS) or samples drawn (PRM, RRT*)
    planner: str = ""
    time_s: float = 0.0
    goal_theta: float | None = None  # the requested goal heading, when one was given


@dataclass
class Search:
    """What :meth:`Planner._search` returns: points from the start cell centre to the goal cell centre."""

    points: np.ndarray | None  # (M, 2) metres, or None when no path was found
    expansions: int = 0
    reason: str = ""  # detail when points is None (e.g. the sampling budget ran out)


class _GoalFields(TypedDict):
    """The PlanResult fields every outcome after the goal fallback shares."""

    goal: np.ndarray
    goal_replaced: bool
    goal_theta: float | None


def _parse_point(value, allow_theta: bool) -> tuple[float, float, float | None] | None:
    """(x, y, theta or None) from a Pose2D or an (x, y[, theta]) sequence; None when malformed or not finite.

    Without ``allow_theta`` a given heading is checked but dropped (a start's heading is not used).
    """
    if isinstance(value, Pose2D):
        vals = [value.x, value.y, value.theta]
    else:
        try:
            vals = [float(v) for v in np.asarray(value, dtype=np.float64).reshape(-1)]
        except (TypeError, ValueError):
            return None
    if len(vals) not in (2, 3):
        return None
    if not all(math.isfinite(v) for v in vals):
        return None
    return vals[0], vals[1], (vals[2] if len(vals) == 3 and allow_theta else None)


class Planner:
    """Base class of the PPG planners. Subclasses set ``name`` and implement :meth:`_search`."""

    name = "base"

    def __init__(self, max_start_snap_m: float = DEFAULT_MAX_START_SNAP_M, reachable_goal: bool = False) -> None:
        """``max_start_snap_m``: how far (metres) the start may be snapped; ``reachable_goal``: see
        the module docstring (off by default: the paper's plain nearest-cell fallback)."""
        if not (max_start_snap_m >= 0.0 and math.isfinite(max_start_snap_m)):
            raise UsageError(f"max_start_snap_m must be finite and >= 0, got {max_start_snap_m}")
        self.max_start_snap_m = float(max_start_snap_m)
        self.reachable_goal = bool(reachable_goal)

    def __repr__(self) -> str:
        opts = ", ".join(f"{k}={v!r}" for k, v in vars(self).items())
        return f"{type(self).__name__}({opts})"

    # -- the template method ------------------------------------------------------------

    def plan(self, costmap, start, goal) -> PlanResult:
        """Plan from ``start`` (x, y) to ``goal`` (Pose2D or (x, y[, theta])) in ``pb`` metres."""
        t0 = time.perf_counter()
        result = self._plan(costmap, start, goal)
        result.planner = self.name
        result.time_s = time.perf_counter() - t0
        return result

    def _plan(self, costmap, start, goal) -> PlanResult:
        parsed_goal = _parse_point(goal, allow_theta=True)
        if parsed_goal is None:
            return PlanResult(False, reason="invalid goal", code=Outcome.INVALID_GOAL)
        parsed_start = _parse_point(start, allow_theta=False)
        if parsed_start is None:
            return PlanResult(False, reason="invalid start", code=Outcome.INVALID_START, goal=np.array(parsed_goal[:2]))
        gx, gy, theta = parsed_goal
        grid: GridSpec = costmap.grid
        trav = costmap.traversable
        if not trav.any():
            return PlanResult(
                False, reason="no free space", code=Outcome.NO_FREE_SPACE, goal=np.array([gx, gy]), goal_theta=theta
            )

        goal_pt = np.array([gx, gy])
        goal_cell = self._cell_of(grid, trav, goal_pt)
        goal_replaced = goal_cell is None
        if goal_replaced:
            goal_cell = nearest_traversable_cell(grid, trav, goal_pt)
            goal_pt = grid.cell_centres(*goal_cell)
        assert goal_cell is not None  # the goal's cell, else its replacement
        fail = _GoalFields(goal=goal_pt, goal_replaced=goal_replaced, goal_theta=theta)

        _, labels = cv2.connectedComponents(trav.astype(np.uint8), connectivity=4)
        start_pt = np.array(parsed_start[:2])
        start_cell = self._cell_of(grid, trav, start_pt)
        snapped = start_cell is None
        if snapped:
            start_cell = self._snap_start(costmap, trav, labels, start_pt, labels[goal_cell])
            if start_cell is None:
                return PlanResult(
                    False,
                    reason=f"start not connected: no traversable cell within "
                    f"{self.max_start_snap_m:g} m is reachable in a straight line "
                    f"without crossing an obstacle",
                    code=Outcome.START_NOT_CONNECTED,
                    start_snapped=True,
                    **fail,
                )
        assert start_cell is not None  # the start's cell, else the one it snapped to (or returned above)
        if labels[start_cell] != labels[goal_cell]:
            if not self.reachable_goal:
                reason = "no path"
                if snapped:
                    rows, cols = np.nonzero(labels == labels[goal_cell])
                    centres = grid.cell_centres(rows, cols)
                    gap = float(np.hypot(centres[:, 0] - start_pt[0], centres[:, 1] - start_pt[1]).min())
                    reason += (
                        f" (the start snapped to free space not connected to the goal; the goal's free "
                        f"area is {gap:.2f} m from the start, beyond max_start_snap_m="
                        f"{self.max_start_snap_m:g} or behind obstacles)"
                    )
                return PlanResult(False, reason=reason, code=Outcome.NO_PATH, start_snapped=snapped, **fail)
            goal_cell = nearest_traversable_cell(grid, labels == labels[start_cell], np.array([gx, gy]))
            goal_pt, goal_replaced = grid.cell_centres(*goal_cell), True
            fail = _GoalFields(goal=goal_pt, goal_replaced=True, goal_theta=theta)

        if start_cell == goal_cell:
            search = Search(grid.cell_centres(*start_cell)[None, :], 0)
        else:
            search = self._search(trav, start_cell, goal_cell, grid)
        if search.points is None:
            reason = "no path" + (f" ({search.reason})" if search.reason else "")
            return PlanResult(
                False, reason=reason, code=Outcome.NO_PATH, start_snapped=snapped, expansions=search.expansions, **fail
            )
        path = self._attach_ends(costmap, search.points, start_pt, snapped, goal_pt, goal_replaced)
        return PlanResult(
            True, path=path, cost=path_length(path), start_snapped=snapped, expansions=search.expansions, **fail
        )

    def _search(
        self, traversable: np.ndarray, start_cell: tuple[int, int], goal_cell: tuple[int, int], grid: GridSpec
    ) -> Search:
        """Plan between two distinct traversable cells (row, col) of one component; see :class:`Search`."""
        raise NotImplementedError

    # -- helpers ------------------------------------------------------------------------

    @staticmethod
    def _cell_of(grid: GridSpec, trav: np.ndarray, point: np.ndarray) -> tuple[int, int] | None:
        """The (row, col) of ``point`` when it lies in a traversable cell, else None."""
        u = (float(point[0]) - grid.x_min) / grid.resolution
        v = (float(point[1]) - grid.y_min) / grid.resolution
        if not (0.0 <= u < grid.rows and 0.0 <= v < grid.cols):  # also keeps huge values from int casts
            return None
        r, c = min(int(math.floor(u)), grid.rows - 1), min(int(math.floor(v)), grid.cols - 1)
        return (r, c) if trav[r, c] else None

    def _snap_start(self, costmap, trav, labels, start_pt, goal_label) -> tuple[int, int] | None:
        """The traversable cell the start snaps to (see the module docstring), or None."""
        grid = costmap.grid
        rows, cols = np.nonzero(trav)
        centres = grid.cell_centres(rows, cols)
        dist = np.hypot(centres[:, 0] - start_pt[0], centres[:, 1] - start_pt[1])
        near = np.nonzero(dist <= self.max_start_snap_m + 1e-12)[0]
        if len(near) == 0:
            return None
        other = labels[rows[near], cols[near]] != goal_label
        near = near[np.lexsort((near, dist[near], other))]  # goal's component first, then nearest
        not_occupied = pad_mask(costmap.cells != OCCUPIED, outside=True)
        batch = 64  # check in batches: the first candidate usually passes
        for i in range(0, len(near), batch):
            idx = near[i : i + batch]
            ok = segments_free(not_occupied, grid, np.repeat(start_pt[None, :], len(idx), axis=0), centres[idx])
            if ok.any():
                k = idx[int(np.argmax(ok))]
                return int(rows[k]), int(cols[k])
        return None

    @staticmethod
    def _attach_ends(costmap, points, start_pt, snapped, goal_pt, goal_replaced) -> np.ndarray:
        """Make the search's cell-centre path begin at the true start and end at the goal point.

        An end point replaces the search's end cell centre when the adjusted segment
        stays collision-free, else it is appended (a point and the centre of the cell
        holding it are always connected). A snapped start is always prepended.
        """
        grid = costmap.grid
        trav = pad_mask(costmap.traversable, outside=False)
        pts = [p for p in np.asarray(points, dtype=np.float64).reshape(-1, 2)]
        if not goal_replaced:
            if len(pts) >= 2 and segments_free(trav, grid, pts[-2][None], goal_pt[None])[0]:
                pts[-1] = goal_pt
            else:
                pts.append(goal_pt)
        if snapped:
            pts.insert(0, start_pt)
        elif len(pts) >= 2 and segments_free(trav, grid, start_pt[None], pts[1][None])[0]:
            pts[0] = start_pt
        else:
            pts.insert(0, start_pt)
        out = np.array(pts)
        keep = np.concatenate([[True], np.any(np.diff(out, axis=0) != 0.0, axis=1)])
        out = out[keep]
        if len(out) == 1:  # start and goal coincide
            out = np.vstack([out, out])
        return out


def nearest_traversable_cell(grid: GridSpec, trav: np.ndarray, point: np.ndarray) -> tuple[int, int]:
    """The traversable (row, col) whose centre is nearest to ``point`` (metres); ties: row-major first.

    ``trav`` must have a True cell. Compares |c|^2 - 2 p.c over the centres c
    (the squared distance less |p|^2), which cannot overflow for far-off points.
    """
    rows, cols = np.nonzero(trav)
    centres = grid.cell_centres(rows, cols)
    px, py = float(point[0]), float(point[1])
    key = centres[:, 0] * (centres[:, 0] - 2.0 * px) + centres[:, 1] * (centres[:, 1] - 2.0 * py)
    k = int(np.argmin(key))
    return int(rows[k]), int(cols[k])
