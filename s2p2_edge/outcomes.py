"""Typed outcomes: why a frame's path is what it is, in a word a program can test (as Nav2's planner
results), beside the free-text reason a person reads. Every planner (PPG's, the learned models' decoding),
the safety check and serve say one of these; the path message and serve's status carry it as ``code``
(docs/messages.md lists them).

A valid path has one of the first four; an invalid one (a stop) any of the others.
"""

from __future__ import annotations

from enum import Enum


class Outcome(str, Enum):
    # -- a valid path -------------------------------------------------------------------------------------
    OK = "ok"  # the planner's path, checked safe
    SHORTENED = "shortened"  # a path cut short before where it first failed the check
    FALLBACK = "fallback"  # the planner's path failed the check; the fallback's reaches the goal
    GOAL_MOVED = "goal_moved"  # the fallback's path to the reachable ground nearest the goal
    # -- no path: the planner could not plan --------------------------------------------------------------
    INVALID_GOAL = "invalid_goal"  # not finite, or outside the planning window
    INVALID_START = "invalid_start"
    NO_FREE_SPACE = "no_free_space"  # the costmap has no traversable cell at all
    START_NOT_CONNECTED = "start_not_connected"  # no traversable cell near the robot
    NO_PATH = "no_path"  # start and goal are not connected (or the sampling budget ran out)
    MODEL_OUTPUT_INVALID = "model_output_invalid"  # a learned model's output does not decode to a path
    NO_MOUNTING = "no_mounting"  # the camera's mounting is unknown and the ground could not be fitted
    # -- no path: the safety check --------------------------------------------------------------------------
    NO_GROUND = "no_ground"  # the camera sees no ground free: nothing ahead is assumed free
    UNSAFE = "unsafe"  # every path (the planner's, the fallback's, their prefixes) failed the check
    # -- no path: serve -------------------------------------------------------------------------------------
    GOAL_REACHED = "goal_reached"  # a world goal's route is done
    STALE_FRAME = "stale_frame"  # the frame was older than the deadline when its turn came
    DEADLINE = "deadline"  # no valid path for the deadline: the watchdog's stop
    NO_ODOMETRY = "no_odometry"  # a world goal without a fresh odometry pose
    ROUTE_PLANNING = "route_planning"  # a world goal's route is being planned
    GOAL_BEHIND = "goal_behind"  # the route's next goal is behind the robot: turn toward it first
    INTERNAL = "internal"  # serve failed (a bug): the chair stops, the log says what, serve exits

    def __str__(self) -> str:
        return self.value

    @property
    def valid(self) -> bool:
        """Whether a path with this outcome is one the controller may follow."""
        return self in VALID


VALID = frozenset({Outcome.OK, Outcome.SHORTENED, Outcome.FALLBACK, Outcome.GOAL_MOVED})


def outcome_of(code: str) -> Outcome | None:
    """The outcome a message's ``code`` names, or None for one this version does not know (a newer serve)."""
    try:
        return Outcome(code)
    except ValueError:
        return None
