"""serve's planning loop: one frame at a time, its goal (fixed, or the route's), the guarded plan and its
path message, stamped and sent as late as possible, and the frame's stage timings."""

from __future__ import annotations

import queue
import threading
import time
from typing import TYPE_CHECKING, Callable, cast

import numpy as np

from ..frame import Frame
from ..geometry import Pose2D
from ..messages import PathMessage
from ..outcomes import Outcome
from ..profiling import FrameProfiler, FrameTimer
from ..safety import GuardedPlanner
from .capture import Arrival
from .publisher import PathPublisher
from .route import Hold, RouteTracker
from .state import ServeState

if TYPE_CHECKING:
    from ..decode import DecodedPath


def latency_origin(capture_ns: int, read_ns: int, max_age_ns: int = 5_000_000_000) -> int:
    """Where end-to-end latency starts: the frame's capture time when it is on this host's clock (live
    cameras and synthetic frames arrive within milliseconds of it), else the moment the frame was read
    (a recording's timestamps are when it was recorded, minutes or days ago)."""
    return capture_ns if 0 <= read_ns - capture_ns <= max_age_ns else read_ns


class Planning:
    """``odometry()`` is the robot's fresh pose or None; ``deadline_s()`` the deadline now; ``note(text)`` a
    status note."""

    def __init__(
        self,
        state: ServeState,
        guard: GuardedPlanner,
        route: RouteTracker,
        publisher: PathPublisher,
        profiler: FrameProfiler,
        odometry: Callable[[], Pose2D | None],
        deadline_s: Callable[[], float],
        note: Callable[[str], None],
    ) -> None:
        self.state, self.guard, self.route, self.publisher = state, guard, route, publisher
        self.profiler, self.odometry, self.deadline_s, self.note = profiler, odometry, deadline_s, note

    def run(self, frames: queue.Queue, stop: threading.Event) -> None:
        """Plans every frame the capture queues until its end (None) or ``stop``."""
        while not stop.is_set():
            t_wait = time.perf_counter()
            try:
                item = frames.get(timeout=0.1)
            except queue.Empty:
                continue
            if item is None:
                break
            frame, arrival = item
            self.step(frame, time.perf_counter() - t_wait, arrival)

    def step(self, frame: Frame, capture_wait_s: float, arrival: Arrival) -> None:
        goals = self.state.goals()
        timer = FrameTimer()
        timer.add("capture_wait", capture_wait_s)
        deadline = self.deadline_s()
        age = arrival.age_s(frame)
        if goals.active and age > deadline:
            # A frame older than the deadline (a frozen process, a stalled loop, a camera's stale buffer) is
            # not what the camera sees now: never planned on as valid.
            self._hold(
                frame,
                Hold("stale frame", f"frame too old: {age:.2f} s > deadline {deadline:.2f} s", Outcome.STALE_FRAME),
                arrival,
            )
            return
        goal = goals.local
        if goals.world is not None:
            with timer.stage("route"):
                local = self.route.local_goal(frame, goals.world)
            if isinstance(local, Hold):
                self._hold(frame, local, arrival)
                return
            goal = local
        if goal is None:
            self.state.set_state("no goal")
            return
        plan = self.guard.plan(frame, goal, self.odometry())
        if self.guard.mounts is not None:  # taken here, on the planning thread; read by the watchdog's status
            self.state.set_mounting(self.guard.mounts.stats())
        for stage, seconds in plan.timings.items():
            timer.add(stage, seconds)
        valid = plan.path is not None
        msg = PathMessage(
            seq=frame.seq,
            capture_ns=frame.timestamp_ns,
            publish_ns=0,
            goal=(goal.x, goal.y, goal.theta),
            valid=valid,
            reason=plan.reason,
            model=self.publisher.model,
            points=cast("DecodedPath", plan.path).points.astype(np.float32)
            if valid  # valid: a path
            else np.zeros((0, 3), np.float32),
            code=plan.code.value,
        )
        with timer.stage("serialise"):
            payload = self.publisher.stamp_and_encode(msg, arrival.age_s(frame), deadline)
        with timer.stage("publish"):
            self.publisher.send(msg, payload)
        self.state.set_state("planning" if msg.valid else "blocked", msg.reason)
        origin = latency_origin(frame.timestamp_ns, arrival.read_ns)
        timer.add("end_to_end", max(0.0, (msg.publish_ns - origin) / 1e9))
        self.profiler.record(timer.durations, seq=frame.seq, valid=msg.valid)
        live = self.publisher.live
        if live is not None:
            live.offer(
                frame,
                msg,
                plan.extrinsics,
                self.guard.last_map,
                {k: round(v * 1e3, 3) for k, v in timer.durations.items()},
            )

    def _hold(self, frame: Frame, hold: Hold, arrival: Arrival) -> None:
        """This frame's path goes out invalid with the hold's reason and code (the controller stops)."""
        self.state.set_state(hold.state, hold.reason)
        self.publisher.invalid(frame.seq, frame.timestamp_ns, hold.reason, hold.code, int(arrival.age_s(frame) * 1e9))
        if hold.note is not None:
            self.note(hold.note)
