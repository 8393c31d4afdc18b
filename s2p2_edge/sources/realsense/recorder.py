"""Write frames into a genuine RealSense recording (rosbag2 ``.db3``) without a camera.

A ``pyrealsense2.software_device`` with a depth and a colour sensor stands in for
the camera and ``pyrealsense2.recorder`` records what it emits, so the file is
exactly what the SDK writes for a real device and plays back through
``config.enable_device_from_file`` like one.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ...errors import UsageError
from ...frame import Frame
from ...geometry import Intrinsics, depth_to_raw
from ..base import SourceError
from ._sdk import import_pyrealsense2, sdk_message


class RealSenseRecorder:
    """Records frames of one size into ``path``. Use as a context manager; ``close`` finalises the file.

    Depth is written as z16 in ``depth_scale`` metres per unit (default: the first
    frame's ``depth_scale``), registered to colour (identical intrinsics, identity
    extrinsics), colour as bgr8. Timestamps are the frames' capture times (host clock,
    milliseconds in the SDK) and must increase.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        fps: int = 30,
        depth_scale: float | None = None,
        name: str = "s2p2-edge software camera",
        serial: str = "S2P2-SOFTWARE",
    ) -> None:
        self.path = Path(path)
        if self.path.suffix.lower() != ".db3":
            raise UsageError(f"RealSense recordings are written as rosbag2 .db3 files; got {self.path.name}")
        if not self.path.parent.is_dir():
            raise UsageError(f"folder {self.path.parent} does not exist")
        self.fps = int(fps)
        self.depth_scale = depth_scale
        self._name, self._serial = name, serial
        self._rs: Any = None  # the pyrealsense2 module, once recording
        # ((depth sensor, profile), (colour sensor, profile)) once recording
        self._sensors: tuple[tuple[Any, Any], tuple[Any, Any]] | None = None
        self._intrinsics: Intrinsics | None = None
        self._last_ms = -np.inf
        self.frames_written = 0

    def __enter__(self) -> "RealSenseRecorder":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _start(self, frame: Frame) -> None:
        rs = self._rs = import_pyrealsense2()
        if self.depth_scale is None:
            self.depth_scale = frame.depth_scale
        self._intrinsics = k = frame.intrinsics
        intr = rs.intrinsics()
        intr.width, intr.height = k.width, k.height
        intr.fx, intr.fy, intr.ppx, intr.ppy = k.fx, k.fy, k.cx, k.cy
        intr.model = rs.distortion.none
        intr.coeffs = [0.0] * 5

        device = rs.software_device()
        device.register_info(rs.camera_info.name, self._name)
        device.register_info(rs.camera_info.serial_number, self._serial)
        depth_sensor = device.add_sensor("Depth")
        colour_sensor = device.add_sensor("Color")
        depth_profile = depth_sensor.add_video_stream(self._stream(rs.stream.depth, 0, rs.format.z16, 2, intr))
        colour_profile = colour_sensor.add_video_stream(self._stream(rs.stream.color, 1, rs.format.bgr8, 3, intr))
        identity = rs.extrinsics()
        identity.rotation = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
        identity.translation = [0.0, 0.0, 0.0]
        depth_profile.register_extrinsics_to(colour_profile, identity)
        depth_sensor.add_read_only_option(rs.option.depth_units, float(self.depth_scale))

        if self.path.exists():
            self.path.unlink()
        try:
            # compression off: the SDK compresses colour lossily, and a recording must keep every value
            self._recorder = rs.recorder(str(self.path), device, False)
            depth_sensor.open(depth_profile)
            colour_sensor.open(colour_profile)
            depth_sensor.start(lambda f: None)
            colour_sensor.start(lambda f: None)
        except RuntimeError as err:
            raise SourceError(f"cannot record to {self.path}: {sdk_message(err)}") from None
        self._device = device
        self._sensors = (
            (depth_sensor, depth_profile.as_video_stream_profile()),
            (colour_sensor, colour_profile.as_video_stream_profile()),
        )

    def _stream(self, kind, uid: int, fmt, bpp: int, intr):
        s = self._rs.video_stream()
        s.type, s.index, s.uid = kind, 0, uid
        s.width, s.height, s.fps, s.bpp, s.fmt = intr.width, intr.height, self.fps, bpp, fmt
        s.intrinsics = intr
        return s

    def write(self, frame: Frame) -> None:
        if self._sensors is None:
            self._start(frame)
        elif frame.intrinsics != self._intrinsics:
            raise SourceError(
                f"frame {frame.seq} has intrinsics {frame.intrinsics} but the recording holds "
                f"{self._intrinsics}; a recording keeps one camera model"
            )
        rs = self._rs
        ms = frame.timestamp_ns / 1e6
        if ms <= self._last_ms:
            raise SourceError(f"frame {frame.seq} has timestamp {ms:.3f} ms, not after the previous frame's")
        self._last_ms = ms
        assert self._sensors is not None and self.depth_scale is not None  # set by _start
        (depth_sensor, depth_profile), (colour_sensor, colour_profile) = self._sensors
        raw = depth_to_raw(frame.depth, self.depth_scale)
        for sensor, profile, pixels, bpp in (
            (depth_sensor, depth_profile, raw, 2),
            (colour_sensor, colour_profile, np.ascontiguousarray(frame.image), 3),
        ):
            out = rs.software_video_frame()
            out.pixels = pixels
            out.stride = frame.width * bpp
            out.bpp = bpp
            out.timestamp = ms
            out.domain = rs.timestamp_domain.system_time
            out.frame_number = self.frames_written
            out.profile = profile
            if bpp == 2:
                out.depth_units = float(self.depth_scale)
            sensor.on_video_frame(out)
        self.frames_written += 1

    def close(self) -> None:
        """Stop the software sensors and finalise the file (idempotent)."""
        if self._sensors is None:
            return
        for sensor, _ in self._sensors:
            sensor.stop()
            sensor.close()
        self._sensors = None
        # The recorder writes and closes the file when it is destroyed.
        self._recorder = None
        self._device = None
