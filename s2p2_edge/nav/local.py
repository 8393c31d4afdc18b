"""The interface of the classical local planners (APF, DWA) and the obstacle field they share.

Frames and units: everything is in the projected body frame ``pb`` (x forward,
y left, metres; the robot at the origin facing +x); velocities are (v m/s, w rad/s).
The costmap is a ``ppg.costmap.Costmap`` whose obstacles are already inflated by
the robot's radius, so the planners plan for a point robot.

Obstacles: unlike the PPG planners (for which only FREE cells are traversable),
APF and DWA treat **only OCCUPIED cells as obstacles**; UNKNOWN cells (the first
metre in front of the robot that the camera cannot see, everything behind it) and
cells off the grid are passable. That is how a classical local planner with a
local obstacle map behaves, and what lets it start moving at all from a pose whose
surroundings it cannot see. A planner therefore never returns a path through an
OCCUPIED cell, but may return one through unknown space.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from ..outcomes import Outcome
from ..errors import UsageError
from ..geometry import OCCUPIED, Pose2D
from ..ppg.path import pad_mask, segments_free


def _origin() -> np.ndarray:
    return np.zeros((1, 2))


@dataclass
class LocalPlan:
    """The outcome of one local plan, in ``pb`` metres.

    ``path`` (N >= 1, 2) always starts at the robot, (0, 0). When ``ok`` it is the
    path to follow: it ends within the goal tolerance when ``reason`` is '' and is a
    partial path otherwise (``reason`` then starts with 'partial:' and says why it
    stops short, e.g. 'partial: local minimum'), or it is just the robot's position
    with reason 'at goal'. When not ``ok`` it must not be followed; ``reason`` says
    why ('invalid goal', 'invalid velocity', 'local minimum', 'blocked', 'start in
    obstacle', 'no admissible velocity', ...). ``command`` is the velocity (v, w)
    the planner chose itself (DWA only, (0, 0) when not ok; None for APF).
    """

    ok: bool
    path: np.ndarray = field(default_factory=_origin)
    reason: str = ""
    command: tuple[float, float] | None = None
    code: Outcome = Outcome.OK  # why not ok, typed (s2p2_edge.outcomes)


def parse_goal(goal) -> Pose2D | None:
    """A ``Pose2D`` from a Pose2D or an (x, y[, theta]) sequence; None when malformed or not finite."""
    if isinstance(goal, Pose2D):
        vals = [goal.x, goal.y, goal.theta]
    else:
        try:
            vals = [float(v) for v in np.asarray(goal, dtype=np.float64).reshape(-1)]
        except (TypeError, ValueError):
            return None
        if len(vals) == 2:
            vals.append(0.0)
    if len(vals) != 3 or not all(math.isfinite(float(v)) for v in vals):
        return None
    return Pose2D(float(vals[0]), float(vals[1]), float(vals[2]))


def _parse_velocity(velocity) -> tuple[float, float] | None:
    try:
        vals = [float(v) for v in np.asarray(velocity, dtype=np.float64).reshape(-1)]
    except (TypeError, ValueError):
        return None
    if len(vals) != 2 or not all(math.isfinite(v) for v in vals):
        return None
    return vals[0], vals[1]


class LocalPlanner:
    """Base class of the classical local planners: subclasses set ``name`` and implement :meth:`_plan`.

    ``gives_command``: whether the planner chooses a velocity itself (then every
    failure carries the stop command (0, 0)).
    """

    name = "local"
    gives_command = False

    def plan(self, costmap, goal, velocity=(0.0, 0.0)) -> LocalPlan:
        """Plan from the robot (the origin of ``pb``) towards ``goal`` (Pose2D or (x, y[, theta]) in ``pb``).

        ``velocity`` is the robot's current (v, w). The goal's heading is not used.
        A non-finite or malformed goal gives ok False 'invalid goal', a bad velocity
        'invalid velocity'; a costmap that is not a Costmap raises UsageError.
        """
        if not (hasattr(costmap, "grid") and hasattr(costmap, "cells")):
            raise UsageError(f"costmap must be a Costmap, got {type(costmap).__name__}")
        stop = (0.0, 0.0) if self.gives_command else None
        parsed = parse_goal(goal)
        if parsed is None:
            return LocalPlan(False, reason="invalid goal", command=stop, code=Outcome.INVALID_GOAL)
        vel = _parse_velocity(velocity)
        if vel is None:
            return LocalPlan(False, reason="invalid velocity", command=stop, code=Outcome.INVALID_START)
        return self._plan(costmap, parsed, vel)

    def _plan(self, costmap, goal: Pose2D, velocity: tuple[float, float]) -> LocalPlan:
        raise NotImplementedError

    def __repr__(self) -> str:
        opts = ", ".join(f"{k}={v!r}" for k, v in vars(self).items())
        return f"{type(self).__name__}({opts})"


class ObstacleField:
    """The OCCUPIED cells of a costmap as the classical planners see them (see the module docstring).

    ``passable`` is the padded mask for ``ppg.path.segments_free``: True for every
    cell that is not OCCUPIED and for cells off the grid. :meth:`nearest` gives the
    distance to the nearest OCCUPIED cell, from ``cv2.distanceTransformWithLabels``
    (each cell's nearest OCCUPIED cell, 5x5 mask), then measured exactly from the
    query point to that cell's square.
    """

    def __init__(self, costmap) -> None:
        self.grid = costmap.grid
        occupied = np.asarray(costmap.cells) == OCCUPIED
        self.passable = pad_mask(~occupied, outside=True)
        self.has_obstacles = bool(occupied.any())
        self._near_row = self._near_col = None
        if self.has_obstacles:
            _, labels = cv2.distanceTransformWithLabels(
                (~occupied).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_5, labelType=cv2.DIST_LABEL_PIXEL
            )
            rows, cols = np.nonzero(occupied)
            lut_r = np.zeros(int(labels.max()) + 1, dtype=np.int64)
            lut_c = np.zeros_like(lut_r)
            lut_r[labels[rows, cols]], lut_c[labels[rows, cols]] = rows, cols
            self._near_row, self._near_col = lut_r[labels], lut_c[labels]

    def segments_free(self, a, b) -> np.ndarray:
        """Whether each segment a[i] -> b[i] ((N, 2) metres) crosses no OCCUPIED cell."""
        return segments_free(self.passable, self.grid, np.asarray(a).reshape(-1, 2), np.asarray(b).reshape(-1, 2))

    def nearest(self, points) -> tuple[np.ndarray, np.ndarray]:
        """Distance (m) from each (N, 2) point to its nearest OCCUPIED cell, and the nearest point of that cell.

        The cell is the one nearest to the grid cell holding the point (the border cell
        for points off the grid). 0 inside an OCCUPIED cell; inf (and NaN points) when
        the costmap has no OCCUPIED cell.
        """
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        if not self.has_obstacles:
            return np.full(len(pts), np.inf), np.full(pts.shape, np.nan)
        lo = self._nearest_corner(pts)
        q = np.clip(pts, lo, lo + self.grid.resolution)
        return np.hypot(*(pts - q).T), q

    def nearest_centre(self, points) -> np.ndarray:
        """The centre (N, 2) of the OCCUPIED cell :meth:`nearest` measures to (NaN without obstacles)."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        if not self.has_obstacles:
            return np.full(pts.shape, np.nan)
        return self._nearest_corner(pts) + 0.5 * self.grid.resolution

    def _nearest_corner(self, pts: np.ndarray) -> np.ndarray:
        g = self.grid
        assert self._near_row is not None and self._near_col is not None  # callers return early without obstacles
        rows, cols = g.to_cells(pts)
        rows, cols = np.clip(rows, 0, g.rows - 1), np.clip(cols, 0, g.cols - 1)
        return np.stack(
            [g.x_min + self._near_row[rows, cols] * g.resolution, g.y_min + self._near_col[rows, cols] * g.resolution],
            axis=1,
        )
