"""Which goals the local planner accepts: the checks shared by serve's command line and its goal topic.

A goal in the projected body frame must lie inside the planning window, the part ahead of the robot of
the costmap grid the path is planned and checked on (x 0..10 m ahead, y -5..5 m to the sides by default:
:data:`s2p2_edge.safety.SAFETY_COSTMAP`, whose grid also reaches 1 m behind the robot for what the memory
remembers there; no camera frame shows a goal there), and at least :data:`MIN_GOAL_DISTANCE_M` from the
robot: a goal farther out has no path the planner can check, and a goal at the robot's own position has no
path worth driving.
"""

from __future__ import annotations

import math

from .geometry import GridSpec, Pose2D
from .messages import MAX_ABS_THETA, MessageError

#: Goals closer to the robot than this (metres, in the ground plane) are refused.
MIN_GOAL_DISTANCE_M = 0.3


class GoalError(MessageError, ValueError):
    """A goal the local planner cannot accept; the message says why (and the window, where it matters)."""


def planning_window(grid: GridSpec) -> str:
    """``"x 0..10 m, y -5..5 m"``: the part of ``grid`` ahead of the robot, in words."""
    return f"x {max(grid.x_min, 0.0) + 0.0:g}..{grid.x_max:g} m, y {grid.y_min + 0.0:g}..{grid.y_max:g} m"  # no -0


def check_local_goal(goal: Pose2D, grid: GridSpec, min_distance_m: float = MIN_GOAL_DISTANCE_M) -> None:
    """Raise :class:`GoalError` unless ``goal`` (projected body frame) is finite, inside the part of ``grid``
    ahead of the robot (the planning window, edges included) and at least ``min_distance_m`` from the robot
    (the origin)."""
    if not all(math.isfinite(v) for v in (goal.x, goal.y, goal.theta)):
        raise GoalError(f"goal ({goal.x}, {goal.y}, {goal.theta}) is not finite")
    if abs(goal.theta) > MAX_ABS_THETA:  # the goal topic's bound
        raise GoalError(f"goal heading {goal.theta:g} rad is implausible (|theta| <= 4 pi, as on the goal topic)")
    if not (max(grid.x_min, 0.0) <= goal.x <= grid.x_max and grid.y_min <= goal.y <= grid.y_max):
        raise GoalError(f"goal ({goal.x:g}, {goal.y:g}) is outside the planning window ({planning_window(grid)})")
    distance = math.hypot(goal.x, goal.y)
    if distance < min_distance_m:
        raise GoalError(
            f"goal ({goal.x:g}, {goal.y:g}) is {distance:.2f} m from the robot, closer than {min_distance_m:g} m"
        )


def parse_goal_text(text: str, flag: str = "--goal") -> Pose2D:
    """``x,y`` or ``x,y,theta`` (metres, radians; theta 0 when left out) -> Pose2D, the one text form of a goal
    (serve's ``--goal`` and ``--goal-world``, bench's ``--goal``); a :class:`GoalError` naming ``flag`` when it
    is malformed or not finite. Where a goal may lie is :func:`check_local_goal`'s to say."""
    parts = [p.strip() for p in str(text).split(",")]
    try:
        values = [float(p) for p in parts]
    except ValueError:
        values = []
    if len(values) not in (2, 3):
        raise GoalError(f"{flag} takes x,y or x,y,theta in metres and radians, e.g. 4,0,0; got '{text}'")
    if not all(math.isfinite(v) for v in values):
        raise GoalError(f"{flag} values must be finite, got '{text}'")
    return Pose2D(*values)
