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

Frames and units: world frame for poses and paths, projected body frame for ``goal_pb``; metres,
radians.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import S2P2Error
from ..geometry import Extrinsics, Intrinsics, Pose2D
from .global_planner import GlobalPlanner
from .maps import OccupancyMap
from .route import DEFAULT_RANGE_M, RouteFollower, RouteState, Visibility, plan_route


class RouteError(S2P2Error):
    """A route that cannot be planned (the goal off the map, in an obstacle, unreachable)."""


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
        return {"goal_index": state.index, "goals": state.count, "done": state.done,
                "distance_to_goal_m": round(state.distance_to_goal, 3),
                "goal_world": [round(state.goal_world.x, 3), round(state.goal_world.y, 3),
                               round(state.goal_world.theta, 4)],
                "global_path_m": round(self.length_m, 3)}


class Navigator:
    """Plans routes on an optional map; see the module docstring.

    ``range_m`` is Algorithm 2's r (the camera's range, 10 m in the paper); ``reach_m`` /
    ``final_reach_m`` how near the robot must come to an intermediate / the final goal;
    ``spacing`` the densification of the global path before Algorithm 2.
    """

    def __init__(self, occupancy_map: OccupancyMap | None = None, planner: GlobalPlanner | None = None,
                 range_m: float = DEFAULT_RANGE_M, reach_m: float = 0.5, final_reach_m: float = 0.5,
                 spacing: float = 0.25) -> None:
        self.map = occupancy_map
        self.planner = planner if planner is not None else GlobalPlanner("prm")
        self.range_m, self.reach_m, self.final_reach_m, self.spacing = range_m, reach_m, final_reach_m, spacing

    def global_path(self, start: Pose2D, goal: Pose2D) -> np.ndarray:
        """(N, 2) world path from the start to the goal: planned on the map, else the straight line."""
        if self.map is None:
            return np.array([[start.x, start.y], [goal.x, goal.y]])
        result = self.planner.plan(self.map, start, goal)
        if not result.ok:
            raise RouteError(f"no global path to ({goal.x:.2f}, {goal.y:.2f}): {result.reason}")
        return result.points

    def plan(self, start: Pose2D, goal: Pose2D, intrinsics: Intrinsics, mount: Extrinsics) -> Route:
        """A route from the robot's world pose ``start`` to the world ``goal`` for this camera."""
        if not all(math.isfinite(v) for v in (*start.as_array(), *goal.as_array())):
            raise RouteError("start and goal must be finite poses")
        path = self.global_path(start, goal)
        aligned = Pose2D(start.x, start.y, departure_heading(path, start.theta))
        goals = plan_route(path, aligned, goal, Visibility(intrinsics, mount, self.range_m), self.range_m,
                           self.spacing)
        return Route(path, goals, RouteFollower(goals, self.reach_m, self.final_reach_m))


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
