"""The wheelchair: its footprint and velocity limits, a differential-drive model and a pure-pursuit tracker.

Frames and units: metres, radians, seconds. A pose is a ``geometry.Pose2D`` in the
world frame (x, y on the ground, heading theta about z up); the footprint and
every path handed to :class:`PurePursuit` are in the projected body frame ``pb``
(x forward, y left, the robot's reference point at the origin facing +x). A
velocity is a pair ``(v, w)``: forward speed in m/s and yaw rate in rad/s
(positive = turning left, counter-clockwise).

The reference point is the point the pose refers to: midway between the drive
wheels, where a differential drive turns in place.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import UsageError
from ..footprint import DIRECTION_HOP_M, Footprint, segment_headings
from ..geometry import Pose2D

_W_EPS = 1e-9  # rad/s: below this a yaw rate counts as zero (a straight line)


def _positive(name: str, value: float, allow_zero: bool = False) -> None:
    ok = math.isfinite(value) and (value >= 0.0 if allow_zero else value > 0.0)
    if not ok:
        raise UsageError(f"{name} must be finite and {'>= 0' if allow_zero else '> 0'}, got {value!r}")


def _pair(name: str, value) -> tuple[float, float]:
    """A finite (v, w) pair of floats, or UsageError."""
    try:
        v, w = (float(x) for x in value)
    except (TypeError, ValueError):
        raise UsageError(f"{name} must be a pair (v, w), got {value!r}") from None
    if not (math.isfinite(v) and math.isfinite(w)):
        raise UsageError(f"{name} must be finite, got {value!r}")
    return v, w


@dataclass(frozen=True)
class RobotModel:
    """The wheelchair's body and limits (metres, m/s, rad/s, m/s^2, rad/s^2).

    The footprint is a ``length`` x ``width`` rectangle centred on the reference
    point. ``max_reverse`` is the largest backward speed (0: the model never reverses).
    """

    length: float = Footprint.length_m  # the footprint the safety check tests
    width: float = Footprint.width_m
    max_speed: float = 1.0
    max_reverse: float = 0.0
    max_yaw_rate: float = 1.2
    max_accel: float = 0.8
    max_yaw_accel: float = 2.5

    def __post_init__(self) -> None:
        for name in ("length", "width", "max_speed", "max_yaw_rate", "max_accel", "max_yaw_accel"):
            _positive(name, getattr(self, name))
        _positive("max_reverse", self.max_reverse, allow_zero=True)

    def footprint(self) -> np.ndarray:
        """The (4, 2) footprint polygon in ``pb`` metres, counter-clockwise from the rear right corner."""
        return Footprint(self.length, self.width, margin_m=0.0).corners()

    @property
    def circumradius(self) -> float:
        """The radius (m) of the smallest circle about the reference point that holds the footprint."""
        return math.hypot(self.length / 2.0, self.width / 2.0)

    def window(self, velocity, dt: float) -> tuple[float, float, float, float]:
        """The dynamic window ``(v_lo, v_hi, w_lo, w_hi)`` reachable from ``velocity`` within ``dt`` seconds.

        The velocity limits intersected with the acceleration limits. When the current
        velocity lies outside the limits (an external one), the window is the single
        value nearest to the limits that the acceleration limits allow (braking hard).
        """
        _positive("dt", dt)
        v0, w0 = _pair("velocity", velocity)
        dv, dw = self.max_accel * dt, self.max_yaw_accel * dt
        v_lo, v_hi = _intersect(-self.max_reverse, self.max_speed, v0 - dv, v0 + dv)
        w_lo, w_hi = _intersect(-self.max_yaw_rate, self.max_yaw_rate, w0 - dw, w0 + dw)
        return v_lo, v_hi, w_lo, w_hi

    def clamp(self, velocity, command, dt: float) -> tuple[float, float]:
        """``command`` clamped to the velocity limits and to what is reachable from ``velocity`` in ``dt``."""
        v_lo, v_hi, w_lo, w_hi = self.window(velocity, dt)
        v, w = _pair("command", command)
        return min(max(v, v_lo), v_hi), min(max(w, w_lo), w_hi)


def _intersect(limit_lo: float, limit_hi: float, reach_lo: float, reach_hi: float) -> tuple[float, float]:
    lo, hi = max(limit_lo, reach_lo), min(limit_hi, reach_hi)
    if lo <= hi:
        return lo, hi
    nearest = min(max(min(max(0.5 * (reach_lo + reach_hi), limit_lo), limit_hi), reach_lo), reach_hi)
    return nearest, nearest


def arc_offsets(v, w, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact motion at constant (v, w) for time t, in the start pose's frame: (dx, dy, dtheta).

    Broadcasts over ``v``, ``w`` and ``t`` (m/s, rad/s, s). Uses
    ``dx = v sin(w t) / w`` and ``dy = 2 v sin^2(w t / 2) / w`` (no cancellation for
    small turns), and the straight line ``dx = v t, dy = 0`` when ``|w| < 1e-9``.
    """
    v, w, t = np.broadcast_arrays(*(np.asarray(a, dtype=np.float64) for a in (v, w, t)))
    turning = np.abs(w) >= _W_EPS
    safe_w = np.where(turning, w, 1.0)
    a = w * t
    dx = np.where(turning, v * np.sin(a) / safe_w, v * t)
    dy = np.where(turning, 2.0 * v * np.sin(0.5 * a) ** 2 / safe_w, 0.0)
    return dx, dy, a


def integrate(pose: Pose2D, v: float, w: float, t: float) -> Pose2D:
    """The pose after driving at constant (v, w) for ``t`` seconds from ``pose`` (exact arc)."""
    dx, dy, dth = arc_offsets(v, w, t)
    return pose.compose(Pose2D(float(dx), float(dy), float(dth)))


class DiffDrive:
    """A differential-drive wheelchair: commands are clamped to the model's limits, then integrated.

    The new velocity is reached at once at the start of the step and held for the
    whole step (the model the dynamic window approach assumes), so the motion over
    a step is an exact circular arc (a straight line when w ~ 0).
    """

    def __init__(self, model: RobotModel = RobotModel()) -> None:
        if not isinstance(model, RobotModel):
            raise UsageError(f"model must be a RobotModel, got {type(model).__name__}")
        self.model = model

    def step(self, pose: Pose2D, velocity, command, dt: float) -> tuple[Pose2D, tuple[float, float]]:
        """One control period: ``(new pose, new velocity)`` after commanding ``command`` (v, w) for ``dt`` s.

        ``pose`` is in the world frame; ``velocity`` is the current (v, w). The command
        is clamped to [-max_reverse, max_speed] x [-max_yaw_rate, max_yaw_rate] and to
        the change max_accel * dt, max_yaw_accel * dt from ``velocity``.
        """
        v, w = self.model.clamp(velocity, command, dt)
        return integrate(pose, v, w, dt), (v, w)


def _followable(path_pb) -> np.ndarray | None:
    """A path for a follower: (N >= 2, 2) float metres without repeated points, or None when there is nothing
    to follow (empty, non-finite, one point); UsageError for the wrong shape."""
    pts = np.asarray(path_pb, dtype=np.float64)
    if pts.size == 0:
        return None
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise UsageError(f"path must have shape (N, 2), got {pts.shape}")
    if not np.all(np.isfinite(pts)):
        return None
    pts = pts[np.concatenate([[True], np.any(np.diff(pts, axis=0) != 0.0, axis=1)])]
    return pts if len(pts) >= 2 else None


@dataclass(frozen=True)
class PurePursuit:
    """Pure-pursuit path tracking (Coulter 1992) for a path in the robot's ``pb`` frame.

    ``lookahead_m``: the circle radius on which the target point is chosen;
    ``speed``: cruise speed (m/s); ``goal_tolerance_m``: on a final path the robot
    stops when the path's end is this close; ``rotate_in_place_rad``: a target whose
    bearing exceeds this is turned to in place (v = 0) at ``max_yaw_rate``;
    ``slowdown_m``: on a final path the speed falls linearly to ``min_speed`` over the
    last ``slowdown_m`` to the end. Commands never exceed ``max_yaw_rate``: when the
    curvature would ask for more, the speed is lowered so the arc is kept.
    """

    lookahead_m: float = 0.8
    speed: float = 0.8
    goal_tolerance_m: float = 0.3
    rotate_in_place_rad: float = 1.0
    max_yaw_rate: float = 1.2
    slowdown_m: float = 1.0
    min_speed: float = 0.1

    def __post_init__(self) -> None:
        for name in ("lookahead_m", "speed", "goal_tolerance_m", "max_yaw_rate", "slowdown_m"):
            _positive(name, getattr(self, name))
        _positive("min_speed", self.min_speed, allow_zero=True)
        if not (0.0 < self.rotate_in_place_rad <= math.pi):
            raise UsageError(f"rotate_in_place_rad must lie in (0, pi], got {self.rotate_in_place_rad!r}")
        if self.min_speed > self.speed:
            raise UsageError(f"min_speed ({self.min_speed}) must not exceed speed ({self.speed})")

    def command(self, path_pb, final: bool = False) -> tuple[float, float]:
        """The velocity (v, w) that tracks ``path_pb`` ((N, 2) metres in ``pb``, starting near the robot).

        The target is where the path, walked on from its point nearest the robot, first
        leaves the lookahead circle (the path's end when it stays inside; the nearest
        point itself when the robot is farther than the lookahead from the path). The
        path should not come back near the robot (the nearest point is taken over all
        of it). With ``final`` the path ends at the goal: the robot slows down and
        stops (0, 0) within ``goal_tolerance_m`` of the end. Empty, non-finite or
        zero-length paths give (0, 0).
        """
        pts = _followable(path_pb)
        if pts is None:
            return 0.0, 0.0
        dist_end = float(np.hypot(*pts[-1]))
        if final and dist_end <= self.goal_tolerance_m:
            return 0.0, 0.0
        target = self.target(pts)
        bearing = math.atan2(target[1], target[0])
        if abs(bearing) > self.rotate_in_place_rad:
            return 0.0, math.copysign(self.max_yaw_rate, bearing)
        d2 = float(target @ target)
        curvature = 2.0 * float(target[1]) / d2 if d2 > 0.0 else 0.0
        v = self.speed
        if final:
            v = min(v, max(self.min_speed, self.speed * dist_end / self.slowdown_m))
        w = v * curvature
        if abs(w) > self.max_yaw_rate:
            v, w = self.max_yaw_rate / abs(curvature), math.copysign(self.max_yaw_rate, curvature)
        return float(v), float(w)

    def turns_first(self, path_pb) -> bool:
        """Pure pursuit curves onto any path: it never turns in place first (see :class:`ContractFollower`)."""
        return False

    def target(self, pts: np.ndarray) -> np.ndarray:
        """The lookahead point (2,) on the (N >= 2, 2) polyline ``pts`` (see :meth:`command`)."""
        a, d = pts[:-1], np.diff(pts, axis=0)
        dd = np.einsum("ij,ij->i", d, d)
        with np.errstate(invalid="ignore", divide="ignore"):
            u = np.where(dd > 0.0, np.clip(-np.einsum("ij,ij->i", a, d) / dd, 0.0, 1.0), 0.0)
        near = a + u[:, None] * d
        k = int(np.argmin(np.einsum("ij,ij->i", near, near)))
        radius2 = self.lookahead_m**2
        if float(near[k] @ near[k]) >= radius2:
            return near[k]
        for j in range(k, len(d)):
            if dd[j] == 0.0:
                continue
            # |a + s d|^2 = L^2; the larger root is where the segment leaves the circle.
            b = float(a[j] @ d[j])
            c = float(a[j] @ a[j]) - radius2
            s = (-b + math.sqrt(max(b * b - dd[j] * c, 0.0))) / dd[j]
            if (u[k] if j == k else 0.0) <= s <= 1.0:
                return a[j] + s * d[j]
        return pts[-1]


@dataclass(frozen=True)
class ContractFollower:
    """A path follower that keeps the safety check's tracking contract (:class:`~s2p2_edge.footprint.Footprint`):
    the reference point near the path, the heading near the direction of the segment it is on, and turning in
    place where the path turns (the check tested exactly those poses, so a controller that keeps them drives
    only where the check looked). Pure pursuit cuts corners and curves onto a path that starts off its
    heading; this one does not.

    Each command: the point of the path nearest the robot and the direction of its segment
    (:func:`~s2p2_edge.footprint.segment_headings`, the check's rule); off that direction by more than
    ``turn_above_rad``, it turns in place; otherwise it drives, steering onto the path's direction and
    its line (``k_heading``, ``k_offset``), and slows so that it stops at the next node where the path turns
    by more than ``turn_above_rad`` (there it turns in place) and, on a final path, at the end. Paths in the
    robot's ``pb`` frame, metres, radians, seconds, as :class:`PurePursuit`."""

    speed: float = 0.8
    max_yaw_rate: float = 1.2
    max_accel: float = 0.8  # m/s^2: the braking it plans its stops with
    dt: float = 0.1  # the control period: it never plans to cover more than the distance left in one
    goal_tolerance_m: float = 0.3
    turn_above_rad: float = math.radians(6.0)  # inside the contract's 10 degrees, for the steering's lag
    k_heading: float = 2.0  # 1/s
    k_offset: float = 4.0  # rad/s per metre off the path's line
    min_len: float = DIRECTION_HOP_M  # hops shorter than a cell give no direction (the check's rule)
    at_node_m: float = 0.03  # this near a node where the path turns, the robot turns there

    def __post_init__(self) -> None:
        for name in (
            "speed",
            "max_yaw_rate",
            "max_accel",
            "dt",
            "goal_tolerance_m",
            "turn_above_rad",
            "k_heading",
            "k_offset",
            "min_len",
            "at_node_m",
        ):
            _positive(name, getattr(self, name))

    def turns_first(self, path_pb) -> bool:
        """Whether following ``path_pb`` starts with a turn in place (its first direction is more than
        ``turn_above_rad`` off the robot's heading)."""
        pts = np.asarray(path_pb, dtype=np.float64)
        if pts.ndim != 2 or len(pts) < 2 or not np.all(np.isfinite(pts)):
            return False
        return abs(math.remainder(float(segment_headings(pts, self.min_len)[0]), math.tau)) > self.turn_above_rad

    def command(self, path_pb, final: bool = False) -> tuple[float, float]:
        """The velocity (v, w) that follows ``path_pb`` ((N, 2) metres in ``pb``, starting near the robot);
        (0, 0) for an empty, non-finite or zero-length path and, with ``final``, at its end."""
        pts = _followable(path_pb)
        if pts is None:
            return 0.0, 0.0
        if final and float(np.hypot(*pts[-1])) <= self.goal_tolerance_m:
            return 0.0, 0.0
        a, d = pts[:-1], np.diff(pts, axis=0)
        length = np.hypot(d[:, 0], d[:, 1])
        u = np.clip(-np.einsum("ij,ij->i", a, d) / length**2, 0.0, 1.0)
        near = a + u[:, None] * d
        k = int(np.argmin(np.hypot(near[:, 0], near[:, 1])))
        heading = segment_headings(pts, self.min_len)
        to_end = length[k] * (1.0 - u[k])
        if to_end <= self.at_node_m and k + 1 < len(d):  # at the node ending its segment: on to the next one
            k, to_end = k + 1, length[k + 1]
        error = math.remainder(float(heading[k]), math.tau)  # the robot faces +x
        if abs(error) > self.turn_above_rad:
            return 0.0, math.copysign(min(self.max_yaw_rate, max(0.3, 2.0 * abs(error))), error)
        # the distance along the path to the next node where it turns by more than turn_above_rad (node j + 1
        # ends segment j), where the robot must stop to turn in place
        left = to_end + np.concatenate([[0.0], np.cumsum(length[k + 1 :])])  # to the nodes ending k, k+1, ...
        stop = [
            float(left[j - k])
            for j in range(k, len(d) - 1)
            if abs(math.remainder(float(heading[j + 1] - heading[j]), math.tau)) > self.turn_above_rad
        ][:1]
        if final:
            stop.append(float(left[-1]))  # the path's end
        v = self.speed
        if stop:
            gap = max(0.0, min(stop))
            v = min(v, math.sqrt(2.0 * self.max_accel * gap), gap / self.dt)
        # the path's own turn rate there (a gentle curve of nodes, each turning less than ``turn_above_rad``)
        curvature = 0.0
        if k + 1 < len(d):
            span = 0.5 * (length[k] + length[k + 1])
            curvature = math.remainder(float(heading[k + 1] - heading[k]), math.tau) / span if span > 0 else 0.0
        if curvature:
            v = min(v, 0.8 * self.max_yaw_rate / abs(curvature))
        t = np.array([math.cos(heading[k]), math.sin(heading[k])])
        offset = float(t[0] * -near[k][1] - t[1] * -near[k][0])  # > 0: the robot is left of the path
        w = v * curvature + self.k_heading * error - self.k_offset * offset
        w = max(-self.max_yaw_rate, min(self.max_yaw_rate, w))
        return float(v), float(w)
