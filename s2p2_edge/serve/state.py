"""What more than one of serve's threads reads or writes, in one place under one lock.

The zenoh callbacks (goals, odometry), the capture thread, the route thread, the watchdog and the planning
loop share only this object (and the path publisher's own counters, :mod:`.publisher`). Every method takes
the lock; a caller never holds it across anything slow.
"""

from __future__ import annotations

import math
import threading
import time
from collections import Counter
from dataclasses import dataclass

from ..geometry import Pose2D
from ..messages import PoseMessage
from .config import REJECT_NOTE_PERIOD_S, SAME_CLOCK_S

#: How many reasons of rejected messages status keeps (a flood of distinct reasons stays bounded).
MAX_REJECT_REASONS = 64


@dataclass(frozen=True)
class Goals:
    """The goal serve plans toward now: one in the projected body frame, or one in the world (a route), or
    neither (status says 'no goal')."""

    local: Pose2D | None = None
    world: Pose2D | None = None

    @property
    def active(self) -> bool:
        return self.local is not None or self.world is not None


class ServeState:
    def __init__(self, goal: Pose2D | None = None, world_goal: Pose2D | None = None) -> None:
        self._lock = threading.RLock()
        self._goals = Goals(goal, world_goal if goal is None else None)
        self._odom: tuple[PoseMessage, float] | None = None  # the latest pose and its arrival (monotonic s)
        self._route = None  # the current route (s2p2_edge.nav.navigator.Route), once planned
        self._route_job: tuple[Pose2D, threading.Thread] | None = None  # the goal being planned for, its thread
        self._route_status: dict | None = None
        self._mounting: dict | None = None  # the mounting tracker's stats (None with --mount)
        self._state, self._reason = "starting", ""
        self._rejected: Counter = Counter()  # rejected messages by topic and reason
        self._last_note: dict[str, float] = {}  # when a rate-limited status note of each kind last went out
        self._failure: str | None = None  # a thread that failed: serve stops, exit 1 (systemd restarts it)
        self._dropped = 0

    # -- goals and the route -----------------------------------------------------------

    def goals(self) -> Goals:
        with self._lock:
            return self._goals

    def set_goals(self, local: Pose2D | None, world: Pose2D | None) -> None:
        """A new goal replaces the old one and any route to it (a route still being planned finishes, then is
        ignored)."""
        with self._lock:
            self._goals = Goals(local, world)
            self._route, self._route_status = None, None

    def end_world_goal(self, world: Pose2D | None = None, status: dict | None = None) -> bool:
        """Drops the world goal (reached, or its route failed with ``status``); with ``world``, only if it is
        still the goal. Whether it was dropped."""
        with self._lock:
            if world is not None and self._goals.world != world:
                return False
            self._goals = Goals(self._goals.local, None)
            if status is not None:
                self._route_status = status
            return True

    def route(self):
        with self._lock:
            return self._route

    def route_job(self) -> tuple[Pose2D, threading.Thread] | None:
        with self._lock:
            return self._route_job

    def start_route_job(self, world: Pose2D, thread: threading.Thread) -> None:
        with self._lock:
            self._route_job = (world, thread)

    def end_route_job(self, thread: threading.Thread) -> None:
        """The route thread ``thread`` is done: the next goal's route may start."""
        with self._lock:
            if self._route_job is not None and self._route_job[1] is thread:
                self._route_job = None

    def set_route(self, world: Pose2D, route) -> bool:
        """The route planned for ``world``; kept only if that is still the goal. Whether it was kept."""
        with self._lock:
            if self._goals.world != world:
                return False
            self._route = route
            return True

    def set_route_status(self, status: dict | None) -> None:
        with self._lock:
            self._route_status = status

    # -- odometry ----------------------------------------------------------------------

    def set_odometry(self, pose: PoseMessage, arrived: float | None = None) -> None:
        with self._lock:
            self._odom = (pose, time.monotonic() if arrived is None else arrived)

    def fresh_odometry(self, timeout_s: float) -> Pose2D | None:
        """The latest pose if it is younger than ``timeout_s`` by its arrival and, when its stamp is on this
        host's clock (:data:`SAME_CLOCK_S`), by its stamp (relayed or replayed poses are stale)."""
        with self._lock:
            odom = self._odom
        if odom is None:
            return None
        pose, arrived = odom
        age = time.monotonic() - arrived
        if pose.stamp_ns is not None:
            stamp_age = (time.time_ns() - pose.stamp_ns) / 1e9
            if abs(stamp_age) <= SAME_CLOCK_S:
                age = max(age, stamp_age)
        if age > timeout_s:
            return None
        return Pose2D(pose.x, pose.y, pose.theta)

    # -- what status says --------------------------------------------------------------

    def set_state(self, state: str | None, reason: str | None = None) -> None:
        with self._lock:
            if state is not None:
                self._state = state
            if reason is not None:
                self._reason = reason

    def set_mounting(self, stats: dict) -> None:
        with self._lock:
            self._mounting = stats

    def count_dropped(self) -> None:
        with self._lock:
            self._dropped += 1

    def reject(self, topic: str, why: str) -> bool:
        """Counts a rejected message; whether a status note about it may go out now (rate-limited)."""
        key = f"{topic}: {why.split(':')[0][:80]}"
        with self._lock:
            self._rejected[key] += 1
            if len(self._rejected) > MAX_REJECT_REASONS:
                self._rejected = Counter(dict(self._rejected.most_common(MAX_REJECT_REASONS // 2)))
            return self.note_due(topic)

    def note_due(self, kind: str) -> bool:
        """Whether a status note of this kind may go out now: at most one per REJECT_NOTE_PERIOD_S."""
        now = time.monotonic()
        with self._lock:
            if now - self._last_note.get(kind, -math.inf) < REJECT_NOTE_PERIOD_S:
                return False
            self._last_note[kind] = now
            return True

    def fail(self, why: str) -> None:
        """The first failure of a thread is the one serve reports (and exits 1 for)."""
        with self._lock:
            if self._failure is None:
                self._failure = why

    @property
    def failure(self) -> str | None:
        with self._lock:
            return self._failure

    @property
    def state(self) -> str:
        with self._lock:
            return self._state

    @property
    def reason(self) -> str:
        with self._lock:
            return self._reason

    @property
    def dropped(self) -> int:
        with self._lock:
            return self._dropped

    def snapshot(self) -> dict:
        """Status's fields that this state holds, taken at one instant (``mounting`` and ``route`` as they
        are: the caller says what a missing one means)."""
        with self._lock:
            return {
                "state": self._state,
                "reason": self._reason,
                "dropped_frames": self._dropped,
                "rejected": dict(self._rejected),
                "rejected_total": sum(self._rejected.values()),
                "failure": self._failure,
                "mounting": self._mounting,
                "route": self._route_status,
            }
