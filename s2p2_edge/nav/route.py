"""From a global world path to the local planner's goals: S2P2's Algorithm 2 and a route follower.

Frames and units: world frame (x, y on the ground, z up) unless a name says ``pb``
(the projected body frame: x forward, y left, robot at the origin); metres, radians.

The paper (Sec. III-D) plans a global path P^w = {p_s, p_1, ..., p_M, p_g} and turns
it into intermediate goal poses G^w that lie within the camera's field of view, so the
mapless local planner always gets a goal it can see:

    G = []; cur = p_s
    for i = 1..M:
        if (Visible(p_i, cur) and not Visible(p_{i+1}, cur)) or Dist(p_{i+1}, cur) > r:
            G.insert(p_i); cur = p_i
    G.insert(p_g)                                   (p_{M+1} is p_g)

:func:`intermediate_goals` implements exactly this. A goal pose needs a heading (and so
does ``cur``, for Visible): an intermediate goal p_i faces along the path (p_i -> p_{i+1});
the start pose keeps ``start.theta`` and the final goal ``goal.theta``.

The algorithm only ever picks path vertices, so **the caller densifies the global path
first** (a PRM path has few, long edges: a goal must not jump from one vertex to another
10 m away); :func:`plan_route` densifies (:func:`densify`) and then runs Algorithm 2.
With a spacing below r every intermediate goal lies within r of the previous one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..errors import UsageError
from ..geometry import Extrinsics, Intrinsics, Pose2D, in_image, project_body_points, projected_to_body

#: The paper's r: the camera's distance measurement range, metres.
DEFAULT_RANGE_M = 10.0

VisibleFn = Callable[[np.ndarray, Pose2D], bool]


def _as_path(points, name: str = "path") -> np.ndarray:
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) == 0:
        raise UsageError(f"{name} must be an (N, 2) array of points with N >= 1, got shape {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise UsageError(f"{name} holds non-finite points")
    return pts


def densify(points: np.ndarray, spacing: float = 0.25) -> np.ndarray:
    """(N, 2) polyline -> (M, 2): every original vertex (the ends included) plus evenly spaced points
    on each segment so that no gap exceeds ``spacing`` metres. Repeated vertices are kept as given."""
    pts = _as_path(points)
    if not (spacing > 0 and math.isfinite(spacing)):
        raise UsageError(f"spacing must be positive and finite, got {spacing}")
    out = [pts[:1]]
    for a, b in zip(pts[:-1], pts[1:]):
        n = max(int(math.ceil(math.dist(a, b) / spacing - 1e-9)), 1)
        t = np.arange(1, n + 1)[:, None] / n
        seg = a + t * (b - a)
        seg[-1] = b  # the vertex itself, not an interpolation of it
        out.append(seg)
    return np.vstack(out)


class Visibility:
    """``Visible(m, n)`` of Algorithm 2 for a mounted camera.

    A world ground point (z = 0) is visible from a robot pose when it lies in front of the
    camera (optical z > 0), projects inside the image and is within ``range_m`` of the
    robot (ground-plane distance to the robot's reference point). Ground right in front of
    the robot usually falls below the image (the blind zone) and is *not* visible.
    """

    def __init__(self, intrinsics: Intrinsics, extrinsics: Extrinsics, range_m: float = DEFAULT_RANGE_M) -> None:
        if not (range_m > 0 and math.isfinite(range_m)):
            raise UsageError(f"range_m must be positive and finite, got {range_m}")
        self.intrinsics, self.extrinsics, self.range_m = intrinsics, extrinsics, float(range_m)

    def visible_many(self, points_w: np.ndarray, robot: Pose2D) -> np.ndarray:
        """(N,) bool for (N, 2) world ground points seen from ``robot`` (a world pose)."""
        local = robot.to_local(np.atleast_2d(np.asarray(points_w, dtype=np.float64)))  # pb
        u, v, z = project_body_points(projected_to_body(local), self.extrinsics, self.intrinsics)
        near = np.hypot(local[:, 0], local[:, 1]) <= self.range_m
        return (z > 0) & in_image(u, v, self.intrinsics) & near

    def __call__(self, point_w: np.ndarray, robot: Pose2D) -> bool:
        return bool(self.visible_many(np.asarray(point_w, dtype=np.float64).reshape(1, 2), robot)[0])


def path_headings(points: np.ndarray, last_heading: float) -> np.ndarray:
    """Heading (radians) at each point along the (N, 2) path: the direction to the next point.

    A point that coincides with its successor takes the direction of the next segment of
    non-zero length; where none follows (the end), the previous one, else ``last_heading``.
    """
    pts = _as_path(points)
    n = len(pts)
    out = np.full(n, float(last_heading))
    d = np.diff(pts, axis=0)
    moving = np.hypot(d[:, 0], d[:, 1]) > 1e-12
    angles = np.arctan2(d[:, 1], d[:, 0])
    ahead: list = [None] * n  # direction of the first non-zero segment from point i on
    direction = None
    for i in range(n - 2, -1, -1):
        if moving[i]:
            direction = angles[i]
        ahead[i] = direction
    behind = None  # direction of the last non-zero segment before point i
    for i in range(n):
        if i > 0 and moving[i - 1]:
            behind = angles[i - 1]
        heading = ahead[i] if ahead[i] is not None else behind
        if heading is not None:
            out[i] = heading
    return out


def intermediate_goals(
    path_w: np.ndarray, start: Pose2D, goal: Pose2D, visible: VisibleFn, range_m: float = DEFAULT_RANGE_M
) -> list[Pose2D]:
    """S2P2's Algorithm 2 (exactly; see the module docstring): the goal poses for the local planner.

    ``path_w`` (N >= 2, 2): the global path from the start to the goal, world metres,
    **already densified** (see :func:`plan_route`). Its first and last points stand for
    p_s and p_g, which are taken from ``start`` and ``goal``; p_1..p_M = ``path_w[1:-1]``.
    ``visible(point_w, robot_pose) -> bool`` is Visible (e.g. a :class:`Visibility`);
    Dist is the Euclidean distance; ``range_m`` is r. Returns the intermediate goals, each
    facing along the path, then ``goal`` itself (always last).
    """
    pts = _as_path(path_w, "path_w")
    if len(pts) < 2:
        raise UsageError("path_w must hold at least the start and the goal")
    if not (range_m > 0 and math.isfinite(range_m)):
        raise UsageError(f"range_m must be positive and finite, got {range_m}")
    chain = pts.copy()
    chain[0] = (start.x, start.y)  # p_s
    chain[-1] = (goal.x, goal.y)  # p_g = p_{M+1}
    headings = path_headings(chain, goal.theta)
    goals: list[Pose2D] = []
    cur = Pose2D(start.x, start.y, start.theta)
    for i in range(1, len(chain) - 1):  # i = 1..M
        p_i, p_next = chain[i], chain[i + 1]
        leaving_view = visible(p_i, cur) and not visible(p_next, cur)
        if leaving_view or math.hypot(p_next[0] - cur.x, p_next[1] - cur.y) > range_m:
            cur = Pose2D(float(p_i[0]), float(p_i[1]), float(headings[i]))
            goals.append(cur)
    goals.append(goal)
    return goals


def plan_route(
    global_path_w: np.ndarray,
    start: Pose2D,
    goal: Pose2D,
    visibility: VisibleFn,
    range_m: float = DEFAULT_RANGE_M,
    spacing: float = 0.25,
) -> list[Pose2D]:
    """Densify the global path (``spacing`` metres) and run Algorithm 2 on it; see :func:`intermediate_goals`."""
    return intermediate_goals(densify(global_path_w, spacing), start, goal, visibility, range_m)


# --------------------------------------------------------------------------- following


@dataclass(frozen=True)
class RouteState:
    """Where the robot stands on its route after :meth:`RouteFollower.update`.

    ``index``: the current goal (0-based) of ``count``; ``goal_world`` that goal (world
    frame), ``goal_pb`` the same in the robot's projected body frame (what the local
    planner takes); ``distance_to_goal`` metres from the robot to it; ``done`` once the
    final goal has been reached (then the current goal is the final one).
    """

    index: int
    count: int
    goal_world: Pose2D
    goal_pb: Pose2D
    done: bool
    distance_to_goal: float


class RouteFollower:
    """Hands the local planner one goal at a time along a list of world goal poses.

    An intermediate goal counts as reached within ``reach_m`` metres of the robot, the final
    goal within ``final_reach_m``. Each :meth:`update` advances past every reached goal:
    when a later intermediate goal is already within reach, the ones before it are skipped.
    Reaching the final goal ends the route (``done`` stays True). Positions only: headings
    are not checked. Deterministic: the state depends only on the poses given so far.
    """

    def __init__(self, goals: list[Pose2D], reach_m: float = 0.5, final_reach_m: float = 0.5) -> None:
        goals = list(goals)
        if not goals:
            raise UsageError("a route needs at least one goal")
        if not all(isinstance(g, Pose2D) for g in goals):
            raise UsageError("route goals must be Pose2D world poses")
        for name, value in (("reach_m", reach_m), ("final_reach_m", final_reach_m)):
            if not (value > 0 and math.isfinite(value)):
                raise UsageError(f"{name} must be positive and finite, got {value}")
        self.goals, self.reach_m, self.final_reach_m = goals, float(reach_m), float(final_reach_m)
        self.index = 0
        self.done = False

    @property
    def count(self) -> int:
        return len(self.goals)

    def update(self, robot: Pose2D) -> RouteState:
        """Advance along the route for the robot's world pose and return the current goal."""
        last = len(self.goals) - 1
        if not self.done:
            for j in range(last - 1, self.index - 1, -1):  # the farthest reached intermediate goal
                if self._distance(robot, self.goals[j]) <= self.reach_m:
                    self.index = j + 1
                    break
            if self._distance(robot, self.goals[last]) <= self.final_reach_m:
                self.index, self.done = last, True
        goal = self.goals[self.index]
        return RouteState(
            index=self.index,
            count=len(self.goals),
            goal_world=goal,
            goal_pb=robot.relative(goal),
            done=self.done,
            distance_to_goal=self._distance(robot, goal),
        )

    @staticmethod
    def _distance(robot: Pose2D, goal: Pose2D) -> float:
        return math.hypot(goal.x - robot.x, goal.y - robot.y)
