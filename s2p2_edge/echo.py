"""``s2p2-edge echo``'s listener: a reference controller side that prints what a planner publishes and keeps
the deadline a real controller must keep itself (a valid path counts only while its frame is younger than
the deadline; STOP when none arrived within it)."""

from __future__ import annotations

import threading
import time
from typing import Callable

from .messages import MessageError, codec_for
from .ros2 import ADMIN_SPACE, Ros2Options, RosPathCheck
from .transport import Topics


def describe_path(data: bytes, encoding: str, deadline_s: float) -> tuple[str, bool]:
    """One line for a sample on the s2p2 path topic, and whether it is a fresh valid path.

    As a controller must: a valid path counts only when its frame was younger than the deadline at
    publication (``age_ns``; -1, a publisher that did not say, does not count). No clocks are compared."""
    try:
        codec = codec_for(encoding)
        msg = codec.decode(data) if codec is not None and codec.decode is not None else None
    except MessageError as err:
        return f"path: malformed ({err})", False
    if msg is None:
        return f"path: {len(data)} bytes of {encoding}", False
    age_s = msg.age_ns / 1e9 if msg.age_ns >= 0 else None
    fresh = msg.valid and age_s is not None and age_s <= deadline_s
    end = f" -> ({msg.points[-1][0]:.2f}, {msg.points[-1][1]:.2f})" if msg.valid else ""
    age = f" age {age_s * 1e3:.0f} ms" if age_s is not None else " age ?"
    state = "VALID" if fresh else "STALE" if msg.valid else "invalid"
    return f"path {msg.seq}: {state}{end}{age} {msg.reason}".rstrip(), fresh


class Echo:
    """Listens on ``session`` for ``topics``' path and status (or, with ``ros2``, the ROS 2 path topic as an
    rmw_zenoh subscriber reads it) and says each as a line through ``say``."""

    def __init__(
        self, session, topics: Topics, deadline_s: float, say: Callable[[str], None], ros2: Ros2Options | None = None
    ) -> None:
        self.session, self.topics, self.deadline_s, self.say, self.ros2 = session, topics, deadline_s, say, ros2
        self._lock = threading.Lock()
        self._last_valid = time.monotonic()

    def _fresh(self) -> None:
        with self._lock:
            self._last_valid = time.monotonic()

    def since_valid(self) -> float:
        with self._lock:
            return time.monotonic() - self._last_valid

    def _on_path(self, sample) -> None:
        line, fresh = describe_path(sample.payload.to_bytes(), str(sample.encoding), self.deadline_s)
        if fresh:
            self._fresh()
        self.say(line)

    def _subscribe_ros2(self, options: Ros2Options) -> list:
        """nav_msgs/Path on the path topic's rmw_zenoh key, read as an rmw_zenoh subscriber reads it (a sample
        without the attachment is dropped), and checked further: the publisher is in the graph (its GID is that
        of a publisher token of the topic), its sequence numbers run on without gaps. A path counts as valid
        while its header.stamp (the capture time) is younger than the deadline on this host's clock."""
        check = RosPathCheck(options)
        subs = [
            self.session.liveliness().declare_subscriber(
                f"{ADMIN_SPACE}/{options.domain_id}/**", check.on_token, history=True
            )
        ]

        def on_path(sample):
            note, msg, trusted = check.on_sample(sample)
            if msg is None:
                self.say(f"path: {note}")
                return
            stamp_ns, points = msg
            age_s = (time.time_ns() - stamp_ns) / 1e9
            # a stamp from the future (another clock, a forged message) is no fresher than an old one
            fresh = trusted and len(points) > 0 and 0.0 <= age_s <= self.deadline_s
            if fresh:
                self._fresh()
            end = f" -> ({points[-1][0]:.2f}, {points[-1][1]:.2f})" if len(points) else ""
            state = (
                "VALID"
                if fresh
                else "STALE"
                if trusted and len(points)
                else "NOT TRUSTED"
                if len(points)
                else "stop (no poses)"
            )
            self.say(f"path {note}: {state}{end} age {age_s * 1e3:.0f} ms".rstrip())

        subs.append(self.session.declare_subscriber(check.key, on_path))
        return subs

    def run(self, seconds: float, closed: threading.Event) -> None:
        """Listens for ``seconds`` (or until ``closed``: the output went away), saying STOP once each time no
        valid path arrived within the deadline."""
        if self.ros2 is not None:
            subs = self._subscribe_ros2(self.ros2)
        else:

            def on_status(sample) -> None:
                self.say("status " + sample.payload.to_bytes().decode(errors="replace"))

            subs = [
                self.session.declare_subscriber(self.topics.path, self._on_path),
                self.session.declare_subscriber(self.topics.status, on_status),
            ]
        end = time.monotonic() + seconds
        stopped = False
        try:
            while time.monotonic() < end and not closed.is_set():
                time.sleep(0.05)
                late = self.since_valid() > self.deadline_s
                if late and not stopped:
                    self.say(f"STOP: no valid path for {self.deadline_s} s")
                stopped = late
        finally:
            for s in subs:
                s.undeclare()
