"""serve's capture thread: reads the frame source into a one-frame queue for the planning loop."""

from __future__ import annotations

import queue
import threading
import time
from dataclasses import dataclass
from typing import cast

from ..frame import Frame
from ..sources import END_OF_STREAM, FrameSource, SourceError, SourceUnavailable
from .state import ServeState


@dataclass(frozen=True)
class Arrival:
    """When serve read a frame: wall clock (ns since the epoch) and monotonic (s)."""

    read_ns: int
    read_mono: float
    capture_clock: bool = False  # the frame's timestamp is this host's clock (a live camera, rendered frames)

    def age_s(self, frame: Frame) -> float:
        """How old ``frame`` is now: since it was queued for planning and, when its timestamp is this host's
        clock, since it was captured (a live camera's stale buffer counts from its capture)."""
        age = time.monotonic() - self.read_mono
        if self.capture_clock:
            age = max(age, (time.time_ns() - frame.timestamp_ns) / 1e9)
        return age


class Capture:
    """Reads ``source`` until it ends, ``max_frames`` were read or ``stop`` is set, then puts None (the end).

    The newest frame wins (a live source, or ``realtime``: a dropped frame is counted in ``state``), or every
    frame waits its turn (a recording); with ``realtime`` a source that does not pace itself is read at
    ``period_s``. A camera that is unavailable is retried (status says so); a source that fails
    (:class:`~s2p2_edge.sources.SourceError`) ends the capture and is kept in ``error``.
    """

    def __init__(
        self,
        source: FrameSource,
        frames: queue.Queue,
        state: ServeState,
        stop: threading.Event,
        period_s: float,
        realtime: bool = False,
        max_frames: int | None = None,
    ) -> None:
        self.source, self.frames, self.state, self.stop = source, frames, state, stop
        self.period_s, self.realtime, self.max_frames = period_s, realtime, max_frames
        self.error: SourceError | None = None

    def run(self) -> None:
        drop = self.realtime or self.source.live
        pace = self.realtime and not self.source.paces_itself
        host_clock = self.source.host_clock
        next_at = time.monotonic()
        count = 0
        try:
            while not self.stop.is_set():
                if pace:
                    next_at += self.period_s
                    self.stop.wait(max(0.0, next_at - time.monotonic()))
                try:
                    item = self.source.read()
                except SourceUnavailable as err:  # the source reconnects with its own back-off; status says so
                    self.state.set_state("camera unavailable", str(err))
                    self.stop.wait(0.05)
                    continue
                except SourceError as err:  # a corrupt recording, an undecodable frame: stop serving, say why
                    self.error = err
                    break
                if item is END_OF_STREAM:
                    break
                # Stamped as it enters the queue: a recording's frame that waited for room (every frame in turn)
                # is as old as its wait for the planner, not as its read.
                self._offer(cast(Frame, item), host_clock, drop)  # not END_OF_STREAM (a singleton): a frame
                count += 1
                if self.max_frames is not None and count >= self.max_frames:
                    break
        finally:
            self._end()

    def _end(self) -> None:
        """None (the end of the stream) into the queue, also when this thread fails; once serve is stopping
        nobody may take it, and this thread must not wait for ever."""
        while True:
            try:
                self.frames.put(None, timeout=0.1)
                return
            except queue.Full:
                if self.stop.is_set():
                    return

    def _offer(self, frame: Frame, host_clock: bool, drop: bool) -> None:
        while not self.stop.is_set():
            try:
                self.frames.put(
                    (frame, Arrival(time.time_ns(), time.monotonic(), host_clock)), timeout=0.1 if not drop else 0
                )
                return
            except queue.Full:
                if drop:
                    try:
                        self.frames.get_nowait()
                        self.state.count_dropped()
                    except queue.Empty:
                        pass
