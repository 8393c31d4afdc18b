"""Every path message serve sends goes out through one :class:`PathPublisher`: on the s2p2 path topic, on
the ROS 2 path topic when that profile is on, into the live view, one message at a time and in one order on
all of them; it keeps the counters status reports and the watchdog's deadline counts from, under its lock.

It knows nothing of zenoh: ``put`` and ``ros_put`` take the encoded bytes (a zenoh publisher's ``put``, or a
list's ``append`` in a test).
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Callable, cast

import numpy as np

from ..messages import STOP_SEQ, Codec, PathMessage, encode_ros_path
from ..outcomes import Outcome

if TYPE_CHECKING:
    from ..live_view import LiveView


@dataclass(frozen=True)
class Published:
    """The publisher's counters at one instant: how many paths went out, the last one's outcome code, and
    when (monotonic s) the last valid one did (or the publisher was made)."""

    count: int
    last_code: str
    last_valid: float


class PathPublisher:
    def __init__(
        self,
        codec: Codec,
        model: str,
        put: Callable[[bytes], object] | None = None,
        ros_put: Callable[[bytes], object] | None = None,
    ) -> None:
        self.codec, self.model = codec, model
        self.put, self.ros_put = put, ros_put
        # the Foxglove live view / MCAP recording, which records every path that goes out
        self.live: LiveView | None = None
        self._lock = threading.Lock()  # one message at a time on every topic, and the counters
        self._count, self._last_code, self._last_valid = 0, "", time.monotonic()

    def attach(self, put: Callable[[bytes], object], ros_put: Callable[[bytes], object] | None = None) -> None:
        """Where the encoded messages go (once the session is open)."""
        with self._lock:
            self.put, self.ros_put = put, ros_put

    def counters(self) -> Published:
        with self._lock:
            return Published(self._count, self._last_code, self._last_valid)

    def encode(self, msg: PathMessage) -> bytes:
        return self.codec.encode(msg)

    def send(self, msg: PathMessage, payload: bytes) -> None:
        """``msg``, already stamped and encoded as ``payload``, on every topic, then counted."""
        with self._lock:
            if self.put is None:
                raise RuntimeError("the path publisher is not attached to a session")
            self.put(payload)
            ros = payload if self.codec.encode is encode_ros_path else None
            if self.ros_put is not None:
                ros = ros or encode_ros_path(msg)
                self.ros_put(ros)
            live = self.live  # (set to None at shutdown, maybe while a late watchdog stop goes out)
            if live is not None:
                live.record_path(msg, ros)
            self._count += 1
            self._last_code = msg.code
            if msg.valid:
                self._last_valid = time.monotonic()

    def publish(self, msg: PathMessage) -> None:
        """``msg`` stamped with the time now, encoded and sent."""
        msg.publish_ns = time.time_ns()
        self.send(msg, self.encode(msg))

    def stamp_and_encode(self, msg: PathMessage, age_s: float, deadline_s: float) -> bytes:
        """``msg`` with its publication time and its frame's age, encoded: taken as late as possible, just
        before :meth:`send`; a valid path whose frame has grown older than the deadline goes out invalid."""
        if msg.valid and age_s > deadline_s:
            msg.valid, msg.points = False, np.zeros((0, 3), np.float32)
            msg.reason = f"frame too old after planning: {age_s:.2f} s > deadline {deadline_s:.2f} s"
            msg.code = Outcome.STALE_FRAME.value
        msg.age_ns, msg.publish_ns = int(age_s * 1e9), time.time_ns()
        return self.encode(msg)

    def stop(self, reason: str, code: Outcome, goal=(0.0, 0.0, 0.0)) -> None:
        """A stop that belongs to no frame (the deadline, a failure): ``STOP_SEQ``, invalid."""
        self.publish(
            PathMessage(
                seq=STOP_SEQ,
                capture_ns=time.time_ns(),
                publish_ns=0,
                goal=cast("tuple[float, float, float]", tuple(map(float, goal))),  # (x, y, theta)
                valid=False,
                reason=reason,
                model=self.model,
                code=code.value,
            )
        )

    def invalid(self, seq: int, capture_ns: int, reason: str, code: Outcome, age_ns: int = 0) -> None:
        """A frame's path message, invalid (the controller stops), with the reason and its code."""
        self.publish(
            PathMessage(
                seq=seq,
                capture_ns=capture_ns,
                publish_ns=0,
                goal=(0.0, 0.0, 0.0),
                valid=False,
                reason=reason,
                model=self.model,
                age_ns=age_ns,
                code=code.value,
            )
        )
