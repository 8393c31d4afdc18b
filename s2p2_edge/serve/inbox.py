"""What serve takes from the network: goals and odometry, parsed, checked and put into the state. Called on
zenoh's callback threads with the payload's bytes; it never raises: every rejected message is counted by
reason (status's ``rejected``) with at most one note per topic every REJECT_NOTE_PERIOD_S, and none can stop
goal handling."""

from __future__ import annotations

import logging
import math
from typing import Callable

from ..geometry import Pose2D
from ..goals import GoalError, check_local_goal
from ..messages import GoalMessage, MessageError, parse_goal, parse_odometry
from .config import ServeConfig
from .state import ServeState

log = logging.getLogger(__name__)


class Inbox:
    """``note(text)`` sends a status note; ``odom_topic`` names the odometry topic in error messages."""

    def __init__(self, config: ServeConfig, state: ServeState, note: Callable[[str], None], odom_topic: str) -> None:
        self.config, self.state, self.note, self.odom_topic = config, state, note, odom_topic

    def goal(self, read: Callable[[], bytes], encoding: str) -> None:
        """``read()`` gives the payload (or raises MessageError: a put on another key, too big); ``encoding``
        is what the topic says it is."""
        try:
            self.accept_goal(parse_goal(read(), encoding))
        except (MessageError, GoalError) as err:
            self.reject("goal", str(err))
        except Exception as err:  # noqa: BLE001 - a bug must not silently kill goal handling
            log.exception("goal handling failed")
            self.reject("goal", f"internal error: {type(err).__name__}: {err}")

    def odometry(self, read: Callable[[], bytes], encoding: str) -> None:
        try:
            pose = parse_odometry(read(), encoding)
        except MessageError as err:
            self.reject("odometry", str(err))
            return
        except Exception as err:  # noqa: BLE001
            log.exception("odometry handling failed")
            self.reject("odometry", f"internal error: {type(err).__name__}: {err}")
            return
        self.state.set_odometry(pose)

    def reject(self, topic: str, why: str) -> None:
        if self.state.reject(topic, why):
            self.note(f"{topic} rejected: {why}")

    def accept_goal(self, goal: GoalMessage) -> None:
        """A parsed goal: a world goal (needs fresh odometry, within ``max_world_goal_m``; the same goal again
        does not restart its route) or a local one (inside the planning window). Raises MessageError or
        GoalError for one refused."""
        if goal.frame == "world":
            robot = self.state.fresh_odometry(self.config.odom_timeout_s)
            if robot is None:
                raise MessageError(
                    f"a world-frame goal needs the robot's pose on {self.odom_topic} "
                    f"(none newer than {self.config.odom_timeout_s:g} s)"
                )
            distance = math.hypot(goal.x - robot.x, goal.y - robot.y)
            if distance > self.config.max_world_goal_m:
                raise GoalError(
                    f"world goal is {distance:.0f} m from the robot, beyond the limit of "
                    f"{self.config.max_world_goal_m:g} m"
                )
            if distance < self.config.reach_m:
                raise GoalError(f"world goal is {distance:.2f} m from the robot: already reached")
            target = Pose2D(goal.x, goal.y, goal.theta)
            same = self.state.goals().world == target
            if not same:  # a controller re-sending its goal must not restart the route every time
                self.state.set_goals(None, target)
            self._accepted("world goal accepted" + (" (unchanged)" if same else ""))
            return
        local = Pose2D(goal.x, goal.y, goal.theta)
        check_local_goal(local, self.config.costmap.grid)
        self.state.set_goals(local, None)
        self._accepted("goal accepted")

    def _accepted(self, note: str) -> None:
        """A status note for an accepted goal, at most one per REJECT_NOTE_PERIOD_S (the goal itself takes
        effect at once)."""
        if self.state.note_due("accepted"):
            self.note(note)
