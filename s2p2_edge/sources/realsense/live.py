"""A live RealSense camera at sensor level: depth and colour streams into an SDK syncer of depth 1.

Working with the sensors (rather than ``rs.pipeline``) keeps one code path for a
camera found by serial number and for a device handed in directly, such as a
``pyrealsense2.software_device`` in the tests, so the real SDK code runs without
hardware. The syncer holds one frameset: the newest frame wins and latency never
piles up in buffers.
"""

from __future__ import annotations

import time

from ..base import SourceError, SourceUnavailable
from ._sdk import sdk_message


def find_device(rs, serial: str | None):
    """The connected camera with ``serial`` (or the first one), or a SourceUnavailable saying what is there."""
    try:
        devices = list(rs.context().query_devices())
    except RuntimeError as err:
        raise SourceUnavailable(f"cannot list RealSense cameras: {sdk_message(err)}") from None
    if not devices:
        raise SourceUnavailable("no RealSense camera found (is it plugged in, and are the udev rules installed?)")
    if serial is None:
        return devices[0]
    for device in devices:
        if device.get_info(rs.camera_info.serial_number) == serial:
            return device
    found = ", ".join(d.get_info(rs.camera_info.serial_number) for d in devices)
    raise SourceUnavailable(f"no RealSense camera with serial {serial}; found {found}")


def select_profiles(rs, device, colour_size: tuple[int, int], depth_size: tuple[int, int], fps: int) -> dict:
    """{'depth': (sensor, profile), 'colour': (sensor, profile)} for z16 depth and bgr8 colour at the modes asked."""
    wanted = {
        "depth": (rs.stream.depth, rs.format.z16, depth_size),
        "colour": (rs.stream.color, rs.format.bgr8, colour_size),
    }
    chosen: dict = {}
    modes: dict = {"depth": set(), "colour": set()}
    for sensor in device.query_sensors():
        for profile in sensor.get_stream_profiles():
            for name, (stream, fmt, size) in wanted.items():
                if profile.stream_type() != stream or profile.format() != fmt:
                    continue
                video = profile.as_video_stream_profile()
                mode = (video.width(), video.height(), video.fps())
                modes[name].add(mode)
                if mode == (*size, fps) and name not in chosen:
                    chosen[name] = (sensor, video)
    for name in ("depth", "colour"):
        if name not in chosen:
            (width, height), listed = wanted[name][2], ", ".join(f"{w}x{h}@{f}" for w, h, f in sorted(modes[name]))
            raise SourceError(
                f"the RealSense camera has no {name} stream at {width}x{height}@{fps}; it offers {listed or 'none'}"
            )
    return chosen


class LiveCamera:
    """Started sensors feeding one syncer; ``wait`` returns the newest complete frameset or None."""

    def __init__(self, rs, device, profiles: dict) -> None:
        self._rs = rs
        self.device = device
        self.profiles = profiles
        self.syncer = rs.syncer(1)
        by_sensor: dict = {}
        for sensor, profile in profiles.values():
            by_sensor.setdefault(id(sensor), (sensor, []))[1].append(profile)
        self._sensors = []
        try:
            for sensor, sensor_profiles in by_sensor.values():
                if sensor.supports(rs.option.global_time_enabled):
                    sensor.set_option(rs.option.global_time_enabled, 1)  # one host clock for both streams
                sensor.open(sensor_profiles)
                self._sensors.append(sensor)
                sensor.start(self.syncer)
        except RuntimeError as err:
            self.stop()
            raise SourceUnavailable(f"cannot start the RealSense camera: {sdk_message(err)}") from None

    def wait(self, timeout_ms: int):
        """The newest frameset holding depth and colour, or None when none came within ``timeout_ms``."""
        deadline = time.monotonic() + timeout_ms / 1000.0
        while True:
            remaining = int((deadline - time.monotonic()) * 1000)
            if remaining <= 0:
                return None
            try:
                frameset = self.syncer.wait_for_frames(remaining)
            except RuntimeError:
                return None
            if frameset.size() >= 2 and frameset.get_depth_frame() and frameset.get_color_frame():
                return frameset

    def stop(self) -> None:
        for sensor in self._sensors:
            for call in (sensor.stop, sensor.close):
                try:
                    call()
                except RuntimeError:
                    pass  # the device is gone or was never started
        self._sensors = []
        self.profiles = {}  # let the SDK objects go while Python still runs (see playback.close)
