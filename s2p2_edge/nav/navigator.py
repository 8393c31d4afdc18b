"""Routes for a world goal: global path -> Algorithm 2's intermediate goals -> one local goal at a time.

The framework of S2P2 Sec. III-D, as serve's ``--route`` mode and the closed-loop simulation use it:
given the robot's world pose, a world goal and the camera (intrinsics and mounting, for Visible),
:meth:`Navigator.plan` plans a global path on the map (:class:`~.global_planner.GlobalPlanner`),
cuts it into intermediate goals that each lie in the camera's view from the previous one
(:func:`~.route.plan_route`, Algorithm 2, run from the start position facing along the path: see
:func:`departure_heading`) and returns a :class:`Route`, whose
:meth:`Route.update` gives, for every new robot pose, the current goal in the projected body
frame (the local planner's input).

Without a map the global path is the straight line from the robot to the goal: Algorithm 2 still
keeps every local goal within the camera's range and view, and the local planner (which sees the
obstacles) goes around what lies on the line.

Bounded and typed: :meth:`Navigator.plan` raises nothing but :class:`RouteError`, for any start
and goal (finite or not, near or absurdly far, with or without a map), and returns or raises
within about the global planner's time budget (``GlobalPlanner(time_limit_s=2.0)``), allocating
memory bounded by the map and ``max_route_points``, never by the goal's distance. Each failure is
a subclass a caller can tell apart (and ``RouteError.code``, the same as a word):

=====================  ==============  ===================================================
class                  code            when
=====================  ==============  ===================================================
:class:`InvalidPose`   invalid_pose    a start or goal that is not a finite Pose2D
:class:`GoalTooFar`    goal_too_far    the goal lies beyond ``max_distance_m`` of the start
:class:`GoalOffMap`    goal_off_map    the goal lies outside the map
:class:`GoalOccupied`  goal_occupied   the goal is in an obstacle, in unknown space or
                                       within the robot's radius of an obstacle
:class:`StartOffMap`   start_off_map   the robot stands outside the map
:class:`StartBlocked`  start_blocked   the robot stands in an obstacle or cannot leave its spot
:class:`NoRouteFound`  no_route        the map holds no way from the start to the goal
:class:`PlannerTimedOut`  timed_out    the global planner ran out of its time budget
:class:`RouteTooLong`  route_too_long  the path would need more than ``max_route_points``
(RouteError itself)    internal        a bug; logged with its traceback
=====================  ==============  ===================================================

Frames and units: world frame for poses and paths, projected body frame for ``goal_pb``; metres,
radians.
"""

from __future__ import annotations

import logging
import math
import numbers
from dataclasses import dataclass

import numpy as np

from ..errors import S2P2Error, UsageError
from ..geometry import Extrinsics, Intrinsics, Pose2D
from .global_planner import GlobalPath, GlobalPlanner, format_xy
from .maps import OccupancyMap
from .route import DEFAULT_RANGE_M, RouteFollower, RouteState, Visibility, plan_route

log = logging.getLogger(__name__)

#: The default bound on |goal - start|, metres (serve passes its ``max_world_goal_m``, also 200 m).
DEFAULT_MAX_DISTANCE_M = 200.0
#: The default cap on the densified global path's points (and so on the intermediate goals):
#: 2 km of path at the default 0.25 m spacing, Algorithm 2 in well under a second.
DEFAULT_MAX_ROUTE_POINTS = 8000


class RouteError(S2P2Error):
    """A route that cannot be planned; the base of every failure :meth:`Navigator.plan` raises.

    ``code`` names the kind of failure in a word (see the module docstring); subclasses set it.
    """

    code = "internal"


class InvalidPose(RouteError):
    """The start or the goal is not a finite Pose2D (NaN, infinite, or not a pose at all)."""

    code = "invalid_pose"


class GoalTooFar(RouteError):
    """The goal lies farther from the start than the navigator's ``max_distance_m``."""

    code = "goal_too_far"


class GoalOffMap(RouteError):
    """The goal lies outside the map."""

    code = "goal_off_map"


class GoalOccupied(RouteError):
    """The goal is not free space: inside an obstacle, in unknown space or within the robot's radius of one."""

    code = "goal_occupied"


class StartOffMap(RouteError):
    """The robot's pose lies outside the map (odometry and map frames disagree?)."""

    code = "start_off_map"


class StartBlocked(RouteError):
    """The robot stands inside an obstacle, or no free space it could move onto is within reach."""

    code = "start_blocked"


class NoRouteFound(RouteError):
    """The map has no collision-free way from the start to the goal (or the planner found none)."""

    code = "no_route"


class PlannerTimedOut(RouteError):
    """The global planner used up its time budget without a path."""

    code = "timed_out"


class RouteTooLong(RouteError):
    """The global path is too long to cut into intermediate goals within ``max_route_points``."""

    code = "route_too_long"


#: GlobalPath.code -> the RouteError subclass it becomes.
_FAILURES = {
    "invalid_start": InvalidPose,
    "invalid_goal": InvalidPose,
    "start_off_map": StartOffMap,
    "start_occupied": StartBlocked,
    "start_blocked": StartBlocked,
    "goal_off_map": GoalOffMap,
    "goal_occupied": GoalOccupied,
    "goal_unknown": GoalOccupied,
    "goal_near_obstacle": GoalOccupied,
    "no_path": NoRouteFound,
    "timed_out": PlannerTimedOut,
}


@dataclass
class Route:
    """A planned route: the global path, the goals Algorithm 2 chose (the final goal last) and progress."""

    global_path: np.ndarray  # (N, 2) world metres, from the start to the goal
    goals: list[Pose2D]
    follower: RouteFollower

    def update(self, robot: Pose2D) -> RouteState:
        """The current goal for the robot's world pose (advancing past reached goals)."""
        return self.follower.update(robot)

    @property
    def length_m(self) -> float:
        """The global path's length, metres."""
        return float(np.sum(np.hypot(*np.diff(self.global_path, axis=0).T)))

    @property
    def done(self) -> bool:
        return self.follower.done

    def progress(self, state: RouteState) -> dict:
        """What serve's status topic reports about the route."""
        return {
            "goal_index": state.index,
            "goals": state.count,
            "done": state.done,
            "distance_to_goal_m": round(state.distance_to_goal, 3),
            "goal_world": [
                round(state.goal_world.x, 3),
                round(state.goal_world.y, 3),
                round(state.goal_world.theta, 4),
            ],
            "global_path_m": round(self.length_m, 3),
        }


class Navigator:
    """Plans routes on an optional map; see the module docstring.

    ``range_m`` is Algorithm 2's r (the camera's range, 10 m in the paper); ``reach_m`` /
    ``final_reach_m`` how near the robot must come to an intermediate / the final goal;
    ``spacing`` the densification of the global path before Algorithm 2.

    Bounds (see the module docstring): ``max_distance_m`` (default 200 m; ``math.inf`` for
    none) refuses goals farther from the start in a straight line (:class:`GoalTooFar`);
    ``max_route_points`` caps the densified global path, and so the intermediate goals
    (:class:`RouteTooLong`). The time budget is the global planner's
    (``GlobalPlanner(time_limit_s=...)``, 2 s by default; :class:`PlannerTimedOut`).
    """

    # set by __init__ (declared for the type checker, which cannot infer them past its numbers.Real checks)
    map: OccupancyMap | None
    planner: GlobalPlanner
    range_m: float
    reach_m: float
    final_reach_m: float
    spacing: float
    max_distance_m: float
    max_route_points: int

    def __init__(
        self,
        occupancy_map: OccupancyMap | None = None,
        planner: GlobalPlanner | None = None,
        range_m: float = DEFAULT_RANGE_M,
        reach_m: float = 0.5,
        final_reach_m: float = 0.5,
        spacing: float = 0.25,
        max_distance_m: float = DEFAULT_MAX_DISTANCE_M,
        max_route_points: int = DEFAULT_MAX_ROUTE_POINTS,
    ) -> None:
        if occupancy_map is not None and not isinstance(occupancy_map, OccupancyMap):
            raise UsageError(f"Navigator needs an OccupancyMap or None, got {type(occupancy_map).__name__}")
        for name, value in (
            ("range_m", range_m),
            ("reach_m", reach_m),
            ("final_reach_m", final_reach_m),
            ("spacing", spacing),
        ):
            if not (isinstance(value, numbers.Real) and 0 < value < math.inf):
                raise UsageError(f"{name} must be positive and finite, got {value!r}")
        if not (isinstance(max_distance_m, numbers.Real) and max_distance_m > 0):
            raise UsageError(f"max_distance_m must be positive (math.inf for no bound), got {max_distance_m!r}")
        if not (isinstance(max_route_points, numbers.Integral) and max_route_points >= 2):
            raise UsageError(f"max_route_points must be an integer >= 2, got {max_route_points!r}")
        self.map = occupancy_map
        self.planner = planner if planner is not None else GlobalPlanner("prm")
        self.range_m, self.reach_m, self.final_reach_m, self.spacing = range_m, reach_m, final_reach_m, spacing
        self.max_distance_m, self.max_route_points = float(max_distance_m), int(max_route_points)

    def global_path(self, start: Pose2D, goal: Pose2D) -> np.ndarray:
        """(N, 2) world path from the start to the goal: planned on the map, else the straight line.

        Raises the :class:`RouteError` subclass of the planner's failure (see the module docstring).
        """
        if self.map is None:
            return np.array([[start.x, start.y], [goal.x, goal.y]])
        result = self.planner.plan(self.map, start, goal)
        if not result.ok:
            raise self._failure(result, goal)
        return result.points

    def _failure(self, result: GlobalPath, goal: Pose2D) -> RouteError:
        cls = _FAILURES.get(result.code, RouteError)
        if cls is PlannerTimedOut:
            return cls(
                f"global planner timed out: {result.planner or 'the planner'} found no path to "
                f"{format_xy(goal.x, goal.y)} within its time budget ({result.reason})"
            )
        return cls(f"no global path to {format_xy(goal.x, goal.y)}: {result.reason}")

    def plan(self, start: Pose2D, goal: Pose2D, intrinsics: Intrinsics, mount: Extrinsics) -> Route:
        """A route from the robot's world pose ``start`` to the world ``goal`` for this camera.

        Raises only :class:`RouteError` (a subclass saying why; see the module docstring).
        """
        try:
            return self._plan(start, goal, intrinsics, mount)
        except RouteError:
            raise
        except Exception as err:  # noqa: BLE001 - the route thread must get a RouteError, never die
            log.exception("route planning failed unexpectedly")
            raise RouteError(f"internal error while planning the route: {type(err).__name__}: {err}") from err

    def _plan(self, start: Pose2D, goal: Pose2D, intrinsics: Intrinsics, mount: Extrinsics) -> Route:
        for name, pose in (("start", start), ("goal", goal)):
            if not isinstance(pose, Pose2D):
                raise InvalidPose(f"the {name} must be a Pose2D, got {type(pose).__name__}")
            if not all(_finite(v) for v in (pose.x, pose.y, pose.theta)):
                raise InvalidPose(
                    f"start and goal must be finite poses; the {name} is "
                    f"({pose.x!r:.40}, {pose.y!r:.40}, {pose.theta!r:.40})"
                )
        # floats from here on (a Python int may be too large for one: _finite refused those)
        start, goal = (
            p if all(type(v) is float for v in (p.x, p.y, p.theta)) else Pose2D(float(p.x), float(p.y), float(p.theta))
            for p in (start, goal)
        )
        distance = math.hypot(goal.x - start.x, goal.y - start.y)  # inf when the difference overflows
        if not distance <= self.max_distance_m:
            raise GoalTooFar(
                f"the goal {format_xy(goal.x, goal.y)} is {_amount(distance)} m from the robot, "
                f"farther than the {self.max_distance_m:g} m a route may span (max_distance_m)"
            )
        path = self.global_path(start, goal)
        points = route_points(path, self.spacing)  # counted in floats, before anything is allocated
        if points > self.max_route_points:
            with np.errstate(over="ignore"):
                length = float(np.sum(np.hypot(*np.diff(path, axis=0).T)))
            raise RouteTooLong(
                f"the global path is {_amount(length)} m long: {_count(points)} points at "
                f"{self.spacing:g} m spacing, more than max_route_points={self.max_route_points}"
            )
        aligned = Pose2D(start.x, start.y, departure_heading(path, start.theta))
        goals = plan_route(path, aligned, goal, Visibility(intrinsics, mount, self.range_m), self.range_m, self.spacing)
        return Route(path, goals, RouteFollower(goals, self.reach_m, self.final_reach_m))


def _amount(value: float) -> str:
    """A length or count for a message: one decimal when modest, 3 significant digits when absurd."""
    return f"{value:.1f}" if value < 1e6 else f"{value:.3g}"


def _count(value: float) -> str:
    return f"{value:.0f}" if value < 1e9 else f"{value:.3g}"


def _finite(value) -> bool:
    """A real number that is finite as a float (a 400-digit int is not)."""
    if not isinstance(value, numbers.Real):
        return False
    try:
        return math.isfinite(float(value))
    except OverflowError:
        return False


def route_points(path: np.ndarray, spacing: float) -> float:
    """How many points :func:`~.route.densify` makes of ``path`` at ``spacing``, as a float (inf when absurd),
    computed without making them."""
    pts = np.asarray(path, dtype=np.float64)
    with np.errstate(over="ignore", invalid="ignore"):
        per_segment = np.ceil(np.hypot(*np.diff(pts, axis=0).T) / spacing - 1e-9)
    return 1.0 + float(np.sum(np.maximum(per_segment, 1.0)))


def departure_heading(path: np.ndarray, fallback: float, ahead_m: float = 1.0) -> float:
    """The direction from the path's start to its point ``ahead_m`` metres along it (radians, world frame).

    Algorithm 2 runs from the start pose *facing along the global path*: from a robot that faces away
    from its route nothing on the path is Visible, and the algorithm would emit only goals beyond the
    range. The robot turns to this heading first (the sim and serve's controller turn in place toward a
    goal outside the view), which is what a wheelchair does before setting off.
    """
    pts = np.asarray(path, dtype=np.float64)
    d = np.hypot(pts[:, 0] - pts[0, 0], pts[:, 1] - pts[0, 1])
    far = np.flatnonzero(d >= ahead_m)
    target = pts[far[0]] if len(far) else pts[-1]
    if np.allclose(target, pts[0]):
        return float(fallback)
    return float(math.atan2(target[1] - pts[0, 1], target[0] - pts[0, 0]))
