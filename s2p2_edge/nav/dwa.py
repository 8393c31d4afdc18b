"""The dynamic window approach (Fox, Burgard & Thrun 1997), the paper's DWA baseline.

Frames and units: the projected body frame ``pb`` (x forward, y left, metres; the
robot at the origin facing +x); velocities (v m/s, w rad/s); times in seconds.
Obstacles are the costmap's OCCUPIED cells only; UNKNOWN and off-grid cells are
passable (see ``nav.local``).

One plan:

1. The dynamic window: the velocities reachable from the current one within one
   control period ``dt`` under the model's velocity and acceleration limits
   (``RobotModel.window``, the same clamp ``DiffDrive.step`` applies), sampled on a
   ``v_samples`` x ``w_samples`` grid. Near the goal the speeds are capped at
   ``sqrt(2 max_accel (d_goal - tol / 2))`` so the robot can stop there; when the
   goal's bearing exceeds ``rotate_in_place_rad`` (behind the robot) only the
   window's speed nearest to 0 is kept (braking, 0 once reachable): the robot turns
   in place towards the goal.
2. Each (v, w) is simulated at constant velocity for ``horizon_s`` (exact arcs,
   sampled every ``dt``). A trajectory is discarded when a segment touches an
   OCCUPIED cell (``ppg.path.segments_free``), when it comes closer than
   ``min_clearance_m`` to one (or, when the robot is already closer, closer than it
   is now), or when it is not admissible: ``v <= sqrt(2 d max_accel)`` with d the
   distance along the curvature to its first OCCUPIED cell (followed beyond the
   horizon, see :meth:`DWA.arc_distance`).
3. Score (Fox et al.'s objective, each term min-max normalised over the admissible
   set, a term that does not vary scoring 0): ``heading_weight`` * heading (pi
   minus the goal's bearing from the trajectory's end pose; pi for a trajectory
   passing within the goal tolerance) + ``clearance_weight`` * dist (Fox's: the
   distance along the curvature to the first OCCUPIED cell, capped at
   ``clearance_cap_m``; a turn in place meets nothing, but scores 0 here so that standing
   still never wins on clearance) + ``velocity_weight`` * v.
   Ties go to the first candidate (lowest v, then lowest w).

The chosen trajectory is the plan's path ((T + 1, 2) positions every dt from the
origin; all at the origin when turning in place) and its (v, w) the plan's command.
No admissible trajectory gives ok False 'no admissible velocity' with command (0, 0).
Within ``goal_tolerance_m`` of the goal the plan is ok with reason 'at goal' and
command (0, 0). DWA is a velocity controller: a caller executes ``command`` for one
``dt`` (with ``DiffDrive.step`` it is reproduced exactly) and replans; the path is
only the horizon's arc (|v| * horizon_s long, 0.16 m from rest), not a path to track.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..outcomes import Outcome
from ..errors import UsageError
from ..geometry import Pose2D
from .local import LocalPlan, LocalPlanner, ObstacleField
from .robot import RobotModel, arc_offsets


@dataclass(frozen=True)
class DWAConfig:
    """Parameters of :class:`DWA` (metres, seconds; weights are unitless)."""

    model: RobotModel = RobotModel()
    dt: float = 0.1  # the control period and the simulation step
    horizon_s: float = 2.0
    v_samples: int = 11
    w_samples: int = 21
    heading_weight: float = 0.8
    clearance_weight: float = 0.2
    velocity_weight: float = 0.1
    min_clearance_m: float = 0.1  # Euclidean, trajectory to OCCUPIED cells
    clearance_cap_m: float = 2.0  # dist beyond this scores like no obstacle
    goal_tolerance_m: float = 0.3
    rotate_in_place_rad: float = math.pi / 2.0

    def __post_init__(self) -> None:
        if not isinstance(self.model, RobotModel):
            raise UsageError(f"DWAConfig.model must be a RobotModel, got {type(self.model).__name__}")
        for name in ("dt", "horizon_s", "clearance_cap_m", "goal_tolerance_m"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise UsageError(f"DWAConfig.{name} must be finite and > 0, got {value!r}")
        for name in ("heading_weight", "clearance_weight", "velocity_weight", "min_clearance_m"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise UsageError(f"DWAConfig.{name} must be finite and >= 0, got {value!r}")
        for name in ("v_samples", "w_samples"):
            value = getattr(self, name)
            if not (isinstance(value, int) and not isinstance(value, bool) and value >= 1):
                raise UsageError(f"DWAConfig.{name} must be an integer >= 1, got {value!r}")
        if self.horizon_s < self.dt:
            raise UsageError(f"DWAConfig.horizon_s ({self.horizon_s}) must be at least dt ({self.dt})")
        if not (0.0 < self.rotate_in_place_rad <= math.pi):
            raise UsageError(f"DWAConfig.rotate_in_place_rad must lie in (0, pi], got {self.rotate_in_place_rad!r}")

    @property
    def horizon_steps(self) -> int:
        return max(1, int(round(self.horizon_s / self.dt)))


def _normalised(values: np.ndarray) -> np.ndarray:
    """Min-max normalisation to [0, 1]; all zeros when the values do not differ."""
    span = float(values.max() - values.min())
    return (values - values.min()) / span if span > 1e-12 else np.zeros_like(values)


class DWA(LocalPlanner):
    """The dynamic window approach; see the module docstring. :meth:`plan` needs the current velocity."""

    name = "dwa"
    gives_command = True

    def __init__(self, config: DWAConfig = DWAConfig()) -> None:
        if not isinstance(config, DWAConfig):
            raise UsageError(f"config must be a DWAConfig, got {type(config).__name__}")
        self.config = config

    def candidates(self, velocity, goal_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The sampled (v, w) of the dynamic window from ``velocity`` for the goal point ``goal_xy`` (pb)."""
        cfg, model = self.config, self.config.model
        v_lo, v_hi, w_lo, w_hi = model.window(velocity, cfg.dt)
        goal_dist = float(np.hypot(*goal_xy))
        cap = math.sqrt(2.0 * model.max_accel * max(goal_dist - 0.5 * cfg.goal_tolerance_m, 0.0))
        v_hi = max(v_lo, min(v_hi, cap))
        if abs(math.atan2(goal_xy[1], goal_xy[0])) > cfg.rotate_in_place_rad:
            v_lo = v_hi = min(max(0.0, v_lo), v_hi)  # the window's speed nearest to standing still
        vs = np.unique(np.linspace(v_lo, v_hi, cfg.v_samples))
        ws = np.unique(np.linspace(w_lo, w_hi, cfg.w_samples))
        v, w = np.meshgrid(vs, ws, indexing="ij")
        return v.ravel(), w.ravel()

    def arc_distance(self, field: ObstacleField, v: np.ndarray, w: np.ndarray) -> np.ndarray:
        """Distance (m) along each (v, w) curvature to its first OCCUPIED cell; inf when none is met.

        The arcs are followed (in arc-length steps of one cell) as far as the larger of
        ``clearance_cap_m`` and the stopping distance from the model's top speed; a
        turn in place (v = 0) never meets anything (inf). The distance is measured to
        the start of the first blocked step, so it errs on the short side.
        """
        cfg, model = self.config, self.config.model
        ds = field.grid.resolution
        s_max = max(cfg.clearance_cap_m, max(model.max_speed, model.max_reverse) ** 2 / (2.0 * model.max_accel))
        s = np.arange(int(math.ceil(s_max / ds)) + 1) * ds
        moving = np.abs(v) > 1e-12
        speed = np.where(moving, np.abs(v), 1.0)
        x, y, _ = arc_offsets(np.sign(v)[:, None], (w / speed)[:, None], s[None, :])
        pts = np.stack([x, y], axis=-1)
        blocked = ~field.segments_free(pts[:, :-1].reshape(-1, 2), pts[:, 1:].reshape(-1, 2)).reshape(len(v), -1)
        hit = blocked.any(axis=1) & moving
        return np.where(hit, blocked.argmax(axis=1) * ds, np.inf)

    def _plan(self, costmap, goal: Pose2D, velocity) -> LocalPlan:
        cfg, model = self.config, self.config.model
        g = np.array([goal.x, goal.y])
        if float(np.hypot(*g)) <= cfg.goal_tolerance_m:
            return LocalPlan(True, reason="at goal", command=(0.0, 0.0))
        field = ObstacleField(costmap)
        v, w = self.candidates(velocity, g)

        # The trajectories: constant (v, w) over the horizon, sampled every dt.
        n_h = cfg.horizon_steps
        t = np.arange(n_h + 1) * cfg.dt
        x, y, theta = arc_offsets(v[:, None], w[:, None], t[None, :])  # (K, n_h + 1)
        horizon_pts = np.stack([x, y], axis=-1)
        k = len(v)
        touches = ~field.segments_free(horizon_pts[:, :-1].reshape(-1, 2), horizon_pts[:, 1:].reshape(-1, 2)).reshape(
            k, n_h
        ).all(axis=1)
        dist = self.arc_distance(field, v, w)
        clearance = field.nearest(horizon_pts.reshape(-1, 2))[0].reshape(k, n_h + 1).min(axis=1)
        start_clearance = float(field.nearest(np.zeros((1, 2)))[0][0])
        min_clear = min(cfg.min_clearance_m, start_clearance - 1e-9)
        admissible = ~touches & (clearance >= min_clear)
        admissible &= np.abs(v) <= np.sqrt(2.0 * dist * model.max_accel)
        if not admissible.any():
            return LocalPlan(False, reason="no admissible velocity", command=(0.0, 0.0), code=Outcome.NO_PATH)

        idx = np.flatnonzero(admissible)
        end = horizon_pts[idx, -1]
        local = g[None, :] - end
        bearing = np.arctan2(local[:, 1], local[:, 0]) - theta[idx, n_h]
        heading = math.pi - np.abs((bearing + math.pi) % (2.0 * math.pi) - math.pi)
        reaches = (np.hypot(*(horizon_pts[idx] - g).transpose(2, 0, 1)) <= cfg.goal_tolerance_m).any(axis=1)
        heading = np.where(reaches, math.pi, heading)
        # A turn in place meets nothing but makes no progress: it scores the lowest dist, so that
        # standing still never wins on clearance over moving on a free arc.
        dist_score = np.where(np.abs(v[idx]) > 1e-12, np.minimum(dist[idx], cfg.clearance_cap_m), 0.0)
        score = (
            cfg.heading_weight * _normalised(heading)
            + cfg.clearance_weight * _normalised(dist_score)
            + cfg.velocity_weight * _normalised(v[idx])
        )
        best = int(idx[int(np.argmax(score))])
        return LocalPlan(True, path=horizon_pts[best].copy(), command=(float(v[best]), float(w[best])))
