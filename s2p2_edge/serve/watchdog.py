"""serve's watchdog: a stop when no valid path went out within the deadline, and status every period.

It runs on its own thread, whose failure stops serve (:meth:`Server._thread`): the chair is never left on
its last valid path with nobody counting.
"""

from __future__ import annotations

import threading
import time
from typing import Callable

from ..outcomes import Outcome
from .publisher import PathPublisher
from .state import ServeState

#: How often the watchdog looks (seconds).
TICK_S = 0.02


class Watchdog:
    def __init__(
        self,
        state: ServeState,
        publisher: PathPublisher,
        deadline_s: Callable[[], float],
        stop: Callable[[str, Outcome], None],
        status: Callable[[], None],
        status_period_s: float,
    ) -> None:
        self.state, self.publisher, self.deadline_s = state, publisher, deadline_s
        self.publish_stop, self.publish_status, self.status_period_s = stop, status, status_period_s
        self.last_stop = -float("inf")
        self.next_status = time.monotonic()

    def tick(self, now: float | None = None) -> bool:
        """One look: a stop if a goal is active and neither a valid path nor a stop went out within the
        deadline; status when its period is due. Whether it stopped the chair."""
        now = time.monotonic() if now is None else now
        deadline = self.deadline_s()
        late = now - self.publisher.counters().last_valid > deadline and now - self.last_stop > deadline
        stopped = False
        if self.state.goals().active and late:
            self.publish_stop(f"no valid path for {deadline:.2f} s: stop", Outcome.DEADLINE)
            self.last_stop, stopped = now, True
        if now >= self.next_status:
            self.publish_status()
            self.next_status = now + self.status_period_s
        return stopped

    def run(self, stop: threading.Event) -> None:
        while not stop.wait(TICK_S):
            self.tick()
