"""Reading RealSense recordings frame by frame, with no frame lost.

The SDK's pipeline keeps only the newest frame of each stream and starts playing a
file before ``set_real_time(False)`` can take effect, so it drops frames of a
recording at random. This reader instead loads the file as a playback device,
switches real time off *before* any sensor starts, and receives every frame of the
depth and colour sensors in callbacks that block while the consumer is behind
(back-pressure), then pairs depth and colour by timestamp. In real-time mode the
callbacks never block and only the newest frames are kept, like a live camera.

The end of a recording is the playback's status turning from playing to stopped
(the pipeline would report it as a timeout).
"""

from __future__ import annotations

import collections
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from ..base import SourceError
from ._sdk import sdk_message

#: Frames (both streams together) buffered between the SDK's threads and the reader.
_BUFFER = 4
#: After the playback stops, frames still on their way are awaited this long.
_END_GRACE_S = 0.2


@dataclass
class StreamPair:
    """One depth and one colour frame (``pyrealsense2.frame``, kept) from the same instant."""

    depth: object
    colour: object
    timestamp_ms: float


class PlaybackReader:
    def __init__(self, rs, path: Path, *, realtime: bool, stall_timeout_s: float) -> None:
        self._rs = rs
        self._path = path
        self._realtime = realtime
        self._stall_timeout_s = stall_timeout_s
        self._cond = threading.Condition()
        self._incoming: collections.deque = collections.deque()
        self._pending: dict[str, collections.deque] = {
            "depth": collections.deque(maxlen=30),
            "colour": collections.deque(maxlen=30),
        }
        self._played = False
        self._ended = False
        self._closing = False
        self.dropped = 0
        self._resumer: threading.Thread | None = None
        try:
            self._device = rs.context().load_device(str(path))
        except RuntimeError as err:
            raise SourceError(f"cannot play recording {path}: {_tail(err)}") from None
        self.playback = self._device.as_playback()
        self.playback.set_real_time(realtime)
        self.playback.set_status_changed_callback(self._on_status)
        self.profiles = self._find_profiles()

    def _find_profiles(self) -> dict:
        rs = self._rs
        wanted = {rs.stream.depth: "depth", rs.stream.color: "colour"}
        found: dict = {}
        for sensor in self._device.query_sensors():
            for profile in sensor.get_stream_profiles():
                name = wanted.get(profile.stream_type())
                if name is not None and name not in found:
                    found[name] = (sensor, profile.as_video_stream_profile())
        for name in ("depth", "colour"):
            if name not in found:
                raise SourceError(f"recording {self._path} holds no {name} stream")
        return found

    def start(self) -> None:
        by_sensor: dict = {}
        for sensor, profile in self.profiles.values():
            by_sensor.setdefault(id(sensor), (sensor, []))[1].append(profile)
        self._sensors = [s for s, _ in by_sensor.values()]
        try:
            # Hold the playback until every sensor streams, or the first sensor started would
            # get frames whose partners the others are not yet there to receive.
            self.playback.pause()
            for sensor, profiles in by_sensor.values():
                sensor.open(profiles)
                sensor.start(self._on_frame)
        except RuntimeError as err:
            raise SourceError(f"cannot start playing {self._path}: {sdk_message(err)}") from None
        # resume() may deliver frames in the calling thread, and our callbacks block until the
        # reader takes them: resume from a thread of its own so the reader is never the one blocked.
        self._resumer = threading.Thread(target=self.playback.resume, name="s2p2-playback-resume", daemon=True)
        self._resumer.start()

    def close(self) -> None:
        with self._cond:
            self._closing = True
            self._cond.notify_all()
        if self._resumer is not None:
            self._resumer.join(timeout=2.0)
            self._resumer = None
        for sensor in getattr(self, "_sensors", []):
            for call in (sensor.stop, sensor.close):
                try:
                    call()
                except RuntimeError:
                    pass  # not started, or already stopped at the end of the file
        self._sensors = []
        with self._cond:  # drop every frame reference: frames must not outlive the device
            self._incoming.clear()
            for pending in self._pending.values():
                pending.clear()
        # Destroy the playback device now, while Python still runs: destroyed at interpreter exit,
        # its threads call back into a finalising interpreter and the SDK aborts the process.
        self.profiles = {}
        self.playback = None
        self._device = None

    # -- SDK threads ----------------------------------------------------------------

    def _on_status(self, status) -> None:
        with self._cond:
            if status == self._rs.playback_status.playing:
                self._played = True
            elif status == self._rs.playback_status.stopped and self._played:
                self._ended = True
            self._cond.notify_all()

    def _on_frame(self, frame) -> None:
        frame.keep()
        name = "depth" if frame.get_profile().stream_type() == self._rs.stream.depth else "colour"
        with self._cond:
            if self._realtime:
                while len(self._incoming) >= _BUFFER:  # newest wins
                    self._incoming.popleft()
                    self.dropped += 1
            else:
                while len(self._incoming) >= _BUFFER and not self._closing:
                    self._cond.wait(0.1)  # back-pressure: the playback waits for the reader
            self._incoming.append((name, frame))
            self._cond.notify_all()

    # -- reader ---------------------------------------------------------------------

    def next_pair(self, tolerance_ms: float) -> StreamPair | None:
        """The next depth+colour pair, or None at the end of the recording."""
        while True:
            pair = self._match(tolerance_ms)
            if pair is not None:
                return pair
            item = self._take()
            if item is None:
                return None
            name, frame = item
            self._pending[name].append(frame)

    def _match(self, tolerance_ms: float) -> StreamPair | None:
        depth, colour = self._pending["depth"], self._pending["colour"]
        while depth and colour:
            td, tc = depth[0].get_timestamp(), colour[0].get_timestamp()
            if abs(td - tc) <= tolerance_ms:
                return StreamPair(depth.popleft(), colour.popleft(), tc)
            (depth if td < tc else colour).popleft()  # its partner never came
            self.dropped += 1
        return None

    def _take(self):
        deadline = time.monotonic() + self._stall_timeout_s
        ended_at = None
        with self._cond:
            while not self._incoming:
                now = time.monotonic()
                if self._ended:
                    ended_at = ended_at or now
                    if now - ended_at >= _END_GRACE_S:
                        return None
                elif now > deadline:
                    raise SourceError(
                        f"recording {self._path} stopped delivering frames before its end (truncated or corrupt?)"
                    )
                self._cond.wait(0.05)
            item = self._incoming.popleft()
            self._cond.notify_all()
            return item


def _tail(err: Exception) -> str:
    text = sdk_message(err)
    return text.split("Reason: ", 1)[-1]
