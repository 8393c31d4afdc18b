"""serve's route tracking (Algorithm 2): a world goal becomes, frame by frame, a local goal in the camera's
view. The route is planned on a worker thread, one at a time; until it is there, and whenever the robot's
pose is stale or the next goal lies behind it, the frame gets no plannable goal but a :class:`Hold` (the
reason its path goes out invalid)."""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass
from typing import Callable

from ..frame import Frame
from ..geometry import Extrinsics, GeometryError, Pose2D
from ..nav.navigator import Navigator, RouteError
from ..outcomes import Outcome
from .state import ServeState

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Hold:
    """No goal to plan toward on this frame: what status shows, and the reason and code of the frame's
    invalid path (a stop); ``note``: a status note to send at once."""

    state: str
    reason: str
    code: Outcome
    note: str | None = None


class RouteTracker:
    """``odometry()`` is the robot's fresh pose in the world or None; ``mounting(frame)`` the camera's
    mounting (raises GeometryError when unknown); ``note(text)`` a status note (from any thread)."""

    def __init__(
        self,
        state: ServeState,
        navigator: Navigator,
        odometry: Callable[[], Pose2D | None],
        mounting: Callable[[Frame], Extrinsics],
        note: Callable[[str], None],
        stale_reason: str,
    ) -> None:
        self.state, self.navigator, self.odometry, self.mounting = state, navigator, odometry, mounting
        self.note, self.stale_reason = note, stale_reason

    def local_goal(self, frame: Frame, world_goal: Pose2D) -> Pose2D | Hold:
        """This frame's local goal (projected body frame) on the route to ``world_goal``, or why there is none."""
        robot = self.odometry()
        if robot is None:
            return Hold("no odometry", self.stale_reason, Outcome.NO_ODOMETRY)
        route = self.state.route()
        if route is None:
            if self.state.route_job() is None:  # plan on a worker, one at a time: a PRM on a big map takes seconds
                try:
                    mount = self.mounting(frame)
                except GeometryError as err:
                    why = f"no camera mounting: {err}"
                    self.failed(world_goal, why, Outcome.NO_MOUNTING.value)
                    return Hold("route failed", f"route failed: {why}", Outcome.NO_MOUNTING)
                worker = threading.Thread(
                    target=self._plan, args=(robot, world_goal, frame.intrinsics, mount), name="route", daemon=True
                )
                self.state.start_route_job(world_goal, worker)
                worker.start()
            return Hold("planning route", "planning the route", Outcome.ROUTE_PLANNING)
        progress = route.update(robot)
        self.state.set_route_status(route.progress(progress))
        if progress.done:
            self.state.end_world_goal()
            return Hold("goal reached", "goal reached", Outcome.GOAL_REACHED, note="goal reached")
        goal = progress.goal_pb
        if goal.x <= 0.0:  # behind or beside the robot: the controller turns toward it first
            return Hold(
                "turn toward the route",
                f"route's local goal not plannable: ({goal.x:.2f}, {goal.y:.2f}) is behind the robot; turn toward it",
                Outcome.GOAL_BEHIND,
            )
        # A goal ahead but a little beyond the window (Algorithm 2 spaces goals by the camera's range) is
        # planned toward: the planner moves it to the nearest ground it saw, and the check still applies.
        return goal

    def _plan(self, robot: Pose2D, world_goal: Pose2D, intrinsics, mount) -> None:
        """The route thread: global path and Algorithm 2; the result counts only if the goal still holds.
        Whatever goes wrong is reported as a failed route, never a silent thread death."""
        try:
            self._plan_job(robot, world_goal, intrinsics, mount)
        finally:  # the next goal's route may start (the planning loop starts it on its next frame)
            self.state.end_route_job(threading.current_thread())

    def _plan_job(self, robot: Pose2D, world_goal: Pose2D, intrinsics, mount) -> None:
        try:
            route = self.navigator.plan(robot, world_goal, intrinsics, mount)
        except RouteError as err:
            self.failed(world_goal, str(err), getattr(err, "code", "internal"))
            return
        except Exception as err:  # noqa: BLE001 - a bug or resource error: the goal is dropped, and said so
            log.exception("route planning failed")
            self.failed(world_goal, f"internal error: {type(err).__name__}: {err}", "internal")
            return
        if self.state.set_route(world_goal, route):  # (a new goal that arrived meanwhile is planned next)
            self.note(f"route planned: {len(route.goals)} goals over {route.length_m:.1f} m")

    def failed(self, world_goal: Pose2D, why: str, code: str = "internal") -> None:
        """The goal is dropped and status says why (``route.failed``: the typed outcome's code)."""
        if not self.state.end_world_goal(world_goal, {"done": False, "failed": code, "reason": why}):
            return
        self.state.set_state("route failed", f"route failed: {why}")
        self.note(f"route failed: {why}")
