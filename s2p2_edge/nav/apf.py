"""The artificial potential field local planner (Khatib 1986), the paper's APF baseline.

Frames and units: the projected body frame ``pb`` (x forward, y left, metres; the
robot at the origin facing +x). Obstacles are the costmap's OCCUPIED cells only;
UNKNOWN and off-grid cells are passable (see ``nav.local``).

The potential is U = U_att + U_rep:

* attractive: quadratic ``k_att |p - g|^2 / 2`` within ``conic_radius_m`` of the goal
  g, conic ``k_att * rho * |p - g|`` (minus a constant) beyond, so the pull is
  ``k_att (g - p)`` near the goal and of constant size ``k_att * rho`` far away;
* repulsive: ``k_rep (1/d - 1/d0)^2 / 2`` where d < d0, with d the distance to the
  nearest OCCUPIED cell (from a distance transform of the costmap); its push is
  ``k_rep (1/d - 1/d0) / d^2`` away from that cell.

The path is gradient descent on U from the origin with a fixed step length (the
step follows the force's direction). It ends at the goal (within the tolerance), or
where it stops making progress: a local minimum (the force vanishes, or the best
distance to the goal did not improve by ``stall_progress_m`` within
``stall_window`` steps), a step that would enter an OCCUPIED cell ('blocked': the
step is not taken) or ``max_steps``. A path that stops short is cut at its point
nearest the goal and returned with ok True (reason 'partial: ...') when that point
is at least ``min_progress_m`` nearer the goal than the robot, else ok False.
Every step is checked with ``ppg.path.segments_free``: the path never crosses an
OCCUPIED cell.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..outcomes import Outcome
from ..errors import UsageError
from ..geometry import Pose2D
from .local import LocalPlan, LocalPlanner, ObstacleField


@dataclass(frozen=True)
class APFConfig:
    """Parameters of :class:`APF` (metres; gains are unitless scale factors of the forces)."""

    attractive_gain: float = 1.0
    conic_radius_m: float = 2.0
    repulsive_gain: float = 0.2
    influence_m: float = 1.0  # d0: obstacles farther than this do not push
    step_m: float = 0.1
    max_steps: int = 300
    goal_tolerance_m: float = 0.3
    stall_window: int = 30  # steps
    stall_progress_m: float = 0.1
    min_progress_m: float = 0.5

    def __post_init__(self) -> None:
        for name in (
            "attractive_gain",
            "conic_radius_m",
            "repulsive_gain",
            "influence_m",
            "step_m",
            "goal_tolerance_m",
            "stall_progress_m",
        ):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise UsageError(f"APFConfig.{name} must be finite and > 0, got {value!r}")
        if not (math.isfinite(self.min_progress_m) and self.min_progress_m >= 0):
            raise UsageError(f"APFConfig.min_progress_m must be finite and >= 0, got {self.min_progress_m!r}")
        for name in ("max_steps", "stall_window"):
            value = getattr(self, name)
            if not (isinstance(value, int) and not isinstance(value, bool) and value >= 1):
                raise UsageError(f"APFConfig.{name} must be an integer >= 1, got {value!r}")


class APF(LocalPlanner):
    """Gradient descent on an attractive + repulsive potential; see the module docstring."""

    name = "apf"

    def __init__(self, config: APFConfig = APFConfig()) -> None:
        if not isinstance(config, APFConfig):
            raise UsageError(f"config must be an APFConfig, got {type(config).__name__}")
        self.config = config

    def force(self, field: ObstacleField, p: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """The force -grad U (2,) at the point ``p`` (pb metres) for the goal point ``goal``."""
        cfg = self.config
        to_goal = goal - p
        dist = float(np.hypot(*to_goal))
        if dist <= cfg.conic_radius_m:
            f = cfg.attractive_gain * to_goal
        else:
            f = cfg.attractive_gain * cfg.conic_radius_m * to_goal / dist
        d_arr, q_arr = field.nearest(p[None, :])
        d = float(d_arr[0])
        if d < cfg.influence_m:
            # Away from the nearest point of the obstacle cell (from its centre when on its boundary).
            away = p - q_arr[0] if d > 1e-9 else p - field.nearest_centre(p[None, :])[0]
            norm = float(np.hypot(*away))
            if norm > 0.0:
                d_eff = max(d, 1e-3)
                f = f + cfg.repulsive_gain * (1.0 / d_eff - 1.0 / cfg.influence_m) / d_eff**2 * away / norm
        return f

    def _plan(self, costmap, goal: Pose2D, velocity) -> LocalPlan:
        cfg = self.config
        g = np.array([goal.x, goal.y])
        start_dist = float(np.hypot(*g))
        if start_dist <= cfg.goal_tolerance_m:
            return LocalPlan(True, reason="at goal")
        field = ObstacleField(costmap)
        origin = np.zeros(2)
        if not field.segments_free(origin, origin)[0]:
            return LocalPlan(False, reason="start in obstacle", code=Outcome.START_NOT_CONNECTED)

        p = origin
        path = [p]
        best_dist, best_index = start_dist, 0  # the nearest approach so far
        mark_dist, mark_step = start_dist, 0  # the last time the distance improved by stall_progress_m
        why = "max steps"
        for k in range(1, cfg.max_steps + 1):
            to_goal = g - p
            dist = float(np.hypot(*to_goal))
            if dist <= cfg.step_m:
                q = g.copy()
            else:
                f = self.force(field, p, g)
                norm = float(np.hypot(*f))
                if norm < 1e-9:
                    why = "local minimum"
                    break
                q = p + cfg.step_m * f / norm
            if not field.segments_free(p, q)[0]:
                why = "blocked"
                break
            p = q
            path.append(p)
            dist = float(np.hypot(*(g - p)))
            if dist < best_dist:
                best_dist, best_index = dist, len(path) - 1
            if dist <= cfg.goal_tolerance_m:
                return LocalPlan(True, path=np.array(path))
            if dist < mark_dist - cfg.stall_progress_m:
                mark_dist, mark_step = dist, k
            elif k - mark_step >= cfg.stall_window:
                why = "local minimum"
                break
        if start_dist - best_dist >= cfg.min_progress_m:
            return LocalPlan(True, path=np.array(path[: best_index + 1]), reason=f"partial: {why}")
        return LocalPlan(False, path=np.array(path[: best_index + 1]), reason=why, code=Outcome.NO_PATH)
