"""A RealSense camera made of ``pyrealsense2.software_device``, streaming from a thread.

It lets the live-camera code run through the real SDK (sensors, syncer, align,
filters) without hardware, and lets a test pull the plug (``pause``) and put it back.
"""

import threading
import time

import numpy as np
import pyrealsense2 as rs


def _intrinsics(width, height, f):
    intr = rs.intrinsics()
    intr.width, intr.height = width, height
    intr.fx = intr.fy = f
    intr.ppx, intr.ppy = (width - 1) / 2.0, (height - 1) / 2.0
    intr.model = rs.distortion.none
    intr.coeffs = [0.0] * 5
    return intr


def _stream(kind, uid, fmt, bpp, intr, fps):
    s = rs.video_stream()
    s.type, s.index, s.uid = kind, 0, uid
    s.width, s.height, s.fps, s.bpp, s.fmt = intr.width, intr.height, fps, bpp, fmt
    s.intrinsics = intr
    return s


class SoftwareCamera:
    """Colour at ``width`` x ``height``; depth at half that resolution (so alignment has work to do).

    Depth is a constant ``depth_mm + i`` for frame i, colour is constant ``i % 256``.
    """

    def __init__(self, width=64, height=48, fps=30, depth_mm=1500, serial="SW-LIVE-1"):
        self.width, self.height, self.fps, self.depth_mm = width, height, fps, depth_mm
        self.device = rs.software_device()
        self.device.register_info(rs.camera_info.name, "software D4xx")
        self.device.register_info(rs.camera_info.serial_number, serial)
        self._depth_sensor = self.device.add_sensor("Stereo Module")
        self._colour_sensor = self.device.add_sensor("RGB Camera")
        d_intr = _intrinsics(width // 2, height // 2, 0.5 * width)
        c_intr = _intrinsics(width, height, 1.0 * width)
        self._depth_profile = self._depth_sensor.add_video_stream(
            _stream(rs.stream.depth, 0, rs.format.z16, 2, d_intr, fps)
        ).as_video_stream_profile()
        self._colour_profile = self._colour_sensor.add_video_stream(
            _stream(rs.stream.color, 1, rs.format.bgr8, 3, c_intr, fps)
        ).as_video_stream_profile()
        identity = rs.extrinsics()
        identity.rotation = [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0]
        identity.translation = [0.0, 0.0, 0.0]
        self._depth_profile.register_extrinsics_to(self._colour_profile, identity)
        self._depth_sensor.add_read_only_option(rs.option.depth_units, 0.001)
        self.device.create_matcher(rs.matchers.dlr_c)
        self.sent = 0
        self._streaming = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def start(self):
        self._streaming.set()
        self._thread.start()
        return self

    def pause(self):
        """The camera stops delivering, as when its cable is pulled."""
        self._streaming.clear()

    def resume(self):
        self._streaming.set()

    def stop(self):
        self._stop.set()
        self._thread.join(timeout=2)

    def _run(self):
        period = 1.0 / self.fps
        while not self._stop.is_set():
            if not self._streaming.wait(timeout=0.05):
                continue
            i = self.sent
            ms = time.time() * 1000.0
            depth = np.full((self.height // 2, self.width // 2), self.depth_mm + i, np.uint16)
            colour = np.full((self.height, self.width, 3), i % 256, np.uint8)
            for sensor, profile, pixels, bpp in (
                (self._depth_sensor, self._depth_profile, depth, 2),
                (self._colour_sensor, self._colour_profile, colour, 3),
            ):
                frame = rs.software_video_frame()
                frame.pixels = pixels
                frame.stride = pixels.shape[1] * bpp
                frame.bpp = bpp
                frame.timestamp = ms
                frame.domain = rs.timestamp_domain.system_time
                frame.frame_number = i
                frame.profile = profile
                if bpp == 2:
                    frame.depth_units = 0.001
                try:
                    sensor.on_video_frame(frame)
                except RuntimeError:
                    pass  # the sensor is not streaming (stopped by the source); the camera keeps going
            self.sent += 1
            time.sleep(period)
