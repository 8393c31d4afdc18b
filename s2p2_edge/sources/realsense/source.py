"""RealSense frames from a live camera or a recording, through pyrealsense2."""

from __future__ import annotations

import time
import weakref
from typing import Any

import cv2
import numpy as np

from ...frame import Frame
from ...geometry import Intrinsics, depth_from_raw, register_depth
from ..base import END_OF_STREAM, EndOfStream, FrameSource, SourceError, SourceInfo, SourceUnavailable
from ._sdk import import_pyrealsense2, sdk_message
from .config import PLAYBACK_SUFFIXES, RealSenseConfig
from .live import LiveCamera, find_device, select_profiles
from .playback import PlaybackReader


class _FrameDecoder:
    """Turns depth and colour frames of one stream configuration into :class:`Frame`.

    Depth is filtered first (the SDK's recommendation), then registered to colour:
    by ``rs.align`` on a live frameset, or with :func:`geometry.register_depth` for a
    recording's separate frames. Depth already registered (same intrinsics, identity
    extrinsics, as ``record`` writes it) is used as is, so its values stay exact.
    """

    def __init__(self, rs, depth_profile, colour_profile, config: RealSenseConfig) -> None:
        self._max_range = config.max_range_m
        self.colour_format = colour_profile.format()
        self.depth_format = depth_profile.format()
        self.intrinsics = Intrinsics.from_realsense(colour_profile.get_intrinsics())
        self.depth_intrinsics = Intrinsics.from_realsense(depth_profile.get_intrinsics())
        self.fps = float(colour_profile.fps())
        self._align = rs.align(rs.stream.color)
        self._registered, self._extrinsics = _registration(depth_profile, colour_profile)
        self._filters = _make_filters(rs, config.filters)
        self._convert = _colour_converter(rs, self.colour_format)

    @property
    def aligns(self) -> bool:
        return not self._registered

    def decode_frameset(self, frameset, seq: int) -> Frame:
        """A live frameset: filter, align with the SDK, convert."""
        for block in self._filters:
            frameset = block.process(frameset).as_frameset()
        if not self._registered:
            frameset = self._align.process(frameset)
        return self._convert_pair(
            frameset.get_depth_frame(), frameset.get_color_frame(), frameset.get_timestamp(), seq, registered=True
        )

    def decode_pair(self, depth_frame, colour_frame, timestamp_ms: float, seq: int) -> Frame:
        """A recording's depth and colour frames: filter, register, convert."""
        for block in self._filters:
            depth_frame = block.process(depth_frame)
        return self._convert_pair(depth_frame, colour_frame, timestamp_ms, seq, registered=self._registered)

    def _convert_pair(self, depth_frame, colour_frame, timestamp_ms: float, seq: int, registered: bool) -> Frame:
        if not colour_frame or not depth_frame:
            raise SourceError("a RealSense frameset arrived without both colour and depth")
        units = float(depth_frame.as_depth_frame().get_units())
        depth = depth_from_raw(np.asanyarray(depth_frame.get_data()), units, self._max_range)
        if not registered:
            rotation, translation = self._extrinsics
            depth = register_depth(
                depth, self.depth_intrinsics, self.intrinsics, rotation, translation, self._max_range
            )
        image = self._convert(np.asanyarray(colour_frame.get_data()))
        if depth.shape != image.shape[:2]:
            raise SourceError(f"depth {depth.shape[::-1]} and colour {image.shape[1::-1]} differ in size")
        return Frame(
            image=image,
            depth=depth,
            intrinsics=self.intrinsics,
            timestamp_ns=int(round(timestamp_ms * 1e6)),
            seq=seq,
            depth_scale=units,
        )


def _registration(depth, colour) -> tuple[bool, tuple[np.ndarray, np.ndarray]]:
    """Whether depth is already pixel-registered to colour, and the depth-to-colour extrinsics."""
    try:
        ext = depth.get_extrinsics_to(colour)
        rotation = np.asarray(ext.rotation, dtype=np.float64).reshape(3, 3).T  # the SDK stores it column-major
        translation = np.asarray(ext.translation, dtype=np.float64)
    except RuntimeError:
        rotation, translation = np.eye(3), np.zeros(3)  # recordings without extrinsics: assume co-located
    d, c = depth.get_intrinsics(), colour.get_intrinsics()
    same = (d.width, d.height, d.fx, d.fy, d.ppx, d.ppy) == (c.width, c.height, c.fx, c.fy, c.ppx, c.ppy)
    registered = same and np.allclose(rotation, np.eye(3)) and np.allclose(translation, 0.0)
    return registered, (rotation, translation)


def _make_filters(rs, names: tuple[str, ...]) -> list:
    """The SDK's processing blocks for ``names``, in the SDK's documented order."""
    blocks = []
    needs_disparity = any(n in ("spatial", "temporal") for n in names)
    if needs_disparity:
        blocks.append(rs.disparity_transform(True))
    if "spatial" in names:
        blocks.append(rs.spatial_filter())
    if "temporal" in names:
        blocks.append(rs.temporal_filter())
    if needs_disparity:
        blocks.append(rs.disparity_transform(False))
    if "hole_filling" in names:
        blocks.append(rs.hole_filling_filter())
    return blocks


def _colour_converter(rs, fmt):
    """A function from the colour frame's pixels to a BGR uint8 image that owns its memory.

    (A view would keep the SDK's frame alive, and the SDK aborts the process if frames
    outlive their device at exit.)
    """
    conversions = {
        rs.format.bgr8: lambda px: px.copy(),
        rs.format.rgb8: lambda px: cv2.cvtColor(px, cv2.COLOR_RGB2BGR),
        rs.format.bgra8: lambda px: cv2.cvtColor(px, cv2.COLOR_BGRA2BGR),
        rs.format.rgba8: lambda px: cv2.cvtColor(px, cv2.COLOR_RGBA2BGR),
        rs.format.yuyv: lambda px: cv2.cvtColor(px, cv2.COLOR_YUV2BGR_YUYV),
    }
    if fmt not in conversions:
        raise SourceError(f"unsupported RealSense colour format {fmt}; use bgr8, rgb8, bgra8, rgba8 or yuyv")
    return conversions[fmt]


class RealSenseSource(FrameSource):
    """A live RealSense camera, or a ``.db3``/``.bag`` recording when ``config.file`` is set."""

    def __init__(self, config: RealSenseConfig, device=None) -> None:
        """``device``: a ``pyrealsense2.device`` to use instead of looking one up by serial (tests, embedding)."""
        super().__init__()
        self.config = config
        self.kind = "file" if config.file is not None else "realsense"
        self.live = self.host_clock = config.file is None  # a recording keeps the time it was recorded
        self.paces_itself = config.file is None or config.realtime  # a camera's rate; the SDK's real-time playback
        self._device = device
        self._rs: Any = None  # the pyrealsense2 module, once open
        self._camera: LiveCamera | None = None
        self._reader: PlaybackReader | None = None
        self._reader_finalizer: weakref.finalize | None = None
        self._decoder: _FrameDecoder | None = None
        self._device_info: dict = {}
        self._seq = 0
        self._ended = False
        # live reconnection state
        self.reconnects = 0
        self._backoff_s = config.reconnect_initial_s
        self._next_attempt = 0.0

    # -- open / close ---------------------------------------------------------

    def _open_impl(self) -> None:
        self._rs = import_pyrealsense2()
        self._seq = 0
        self._ended = False
        if self.config.file is not None:
            self._start_file()
        else:
            self._start_live()

    def _close_impl(self) -> None:
        self._disconnect()
        if self._reader is not None:
            self._reader.close()
            self._reader = None

    # -- recordings -------------------------------------------------------------

    def _start_file(self) -> None:
        path = self.config.file
        assert path is not None  # only a recording's source starts a file
        if path.suffix.lower() not in PLAYBACK_SUFFIXES:
            raise SourceError(f"{path}: RealSense recordings end in {' or '.join(PLAYBACK_SUFFIXES)}")
        if not path.is_file():
            raise SourceError(f"recording {path} does not exist")
        reader = PlaybackReader(
            self._rs, path, realtime=self.config.realtime, stall_timeout_s=self.config.file_stall_timeout_s
        )
        try:
            (_, depth), (_, colour) = reader.profiles["depth"], reader.profiles["colour"]
            self._decoder = _FrameDecoder(self._rs, depth, colour, self.config)
            reader.start()
        except SourceError as err:
            reader.close()
            raise SourceError(f"recording {path}: {err}") from None
        self._reader = reader
        # frames must not outlive the playback device, or the SDK aborts the process at exit; one finalizer
        # for the reader now open (a looped recording reopens at every end: one per reopening would keep
        # every closed reader alive until the source goes)
        if self._reader_finalizer is not None:
            self._reader_finalizer.detach()
        self._reader_finalizer = weakref.finalize(self, reader.close)
        self._device_info = {
            "file": str(path),
            "duration_s": reader.playback.get_duration().total_seconds(),
            **_camera_info(self._rs, reader.playback),
        }

    def _read_file(self) -> Frame | EndOfStream:
        assert self._decoder is not None and self._reader is not None  # set by _start_file (open)
        tolerance_ms = 500.0 / max(self._decoder.fps, 1.0)  # half a frame period
        pair = self._reader.next_pair(tolerance_ms)
        if pair is None and self.config.loop and self._seq > 0:
            self._reader.close()
            self._start_file()
            pair = self._reader.next_pair(tolerance_ms)
        if pair is None:
            self._ended = True
            return END_OF_STREAM
        try:
            frame = self._decoder.decode_pair(pair.depth, pair.colour, pair.timestamp_ms, self._seq)
        except RuntimeError as err:
            raise SourceError(f"cannot decode a frame of {self.config.file}: {sdk_message(err)}") from None
        self._seq += 1
        return frame

    # -- live camera -------------------------------------------------------------

    def _start_live(self) -> None:
        try:
            self._connect()
        except SourceUnavailable as err:  # at start-up a missing camera is an error, not a wait
            raise SourceError(str(err)) from None

    def _connect(self) -> None:
        rs, c = self._rs, self.config
        device = self._device if self._device is not None else find_device(rs, c.serial)
        profiles = select_profiles(rs, device, (c.width, c.height), c.depth_size, c.fps)
        (_, depth), (_, colour) = profiles["depth"], profiles["colour"]
        decoder = _FrameDecoder(rs, depth, colour, c)
        self._camera = LiveCamera(rs, device, profiles)
        self._decoder = decoder
        self._device_info = _camera_info(rs, device)
        self._backoff_s = c.reconnect_initial_s

    def _disconnect(self) -> None:
        if self._camera is not None:
            self._camera.stop()
            self._camera = None

    def _reconnect(self) -> None:
        """One reconnection attempt, after waiting out the back-off; raises SourceUnavailable on failure."""
        delay = self._next_attempt - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        try:
            self._connect()
        except SourceError as err:
            self._backoff_s = min(self._backoff_s * 2.0, self.config.reconnect_max_s)
            self._next_attempt = time.monotonic() + self._backoff_s
            raise SourceUnavailable(
                f"RealSense camera still unavailable, next attempt in {self._backoff_s:.1f} s: {err}"
            ) from None
        self.reconnects += 1

    def _read_live(self) -> Frame:
        if self._camera is None:
            self._reconnect()
        assert self._camera is not None and self._decoder is not None  # _connect sets both (or raises)
        frameset = self._camera.wait(int(self.config.frame_timeout_s * 1000))
        if frameset is None:
            self._disconnect()
            self._next_attempt = time.monotonic() + self._backoff_s
            raise SourceUnavailable(
                f"the RealSense camera delivered no frame for {self.config.frame_timeout_s} s; reconnecting"
            )
        try:
            frame = self._decoder.decode_frameset(frameset, self._seq)
        except RuntimeError as err:
            raise SourceError(f"cannot decode a RealSense frame: {sdk_message(err)}") from None
        self._seq += 1
        return frame

    # -- reading -------------------------------------------------------------------

    def _read_impl(self) -> Frame | EndOfStream:
        if self._ended:
            return END_OF_STREAM
        return self._read_file() if self.config.file is not None else self._read_live()

    @property
    def connected(self) -> bool:
        return self._camera is not None or self._reader is not None

    def _info_impl(self) -> SourceInfo:
        d = self._decoder
        assert d is not None  # set when the source opened
        if self.config.file is not None:
            description = f"RealSense recording {self.config.file.name}"
        else:
            description = f"RealSense {self._device_info.get('name', '')} {self._device_info.get('serial', '')}".strip()
        return SourceInfo(
            kind=self.kind,
            description=description,
            width=d.intrinsics.width,
            height=d.intrinsics.height,
            intrinsics=d.intrinsics,
            depth_scale=self._depth_scale(),
            fps=d.fps,
            frames=None,
            endless=self.config.file is None or self.config.loop,
            extra={
                **self._device_info,
                "colour_format": str(d.colour_format),
                "depth_format": str(d.depth_format),
                "registered_here": d.aligns,
                "filters": list(self.config.filters),
            },
        )

    def _depth_scale(self) -> float:
        rs = self._rs
        device = (
            self._reader.playback
            if self._reader is not None
            else (self._camera.device if self._camera is not None else None)
        )
        try:
            # (device None: the AttributeError below answers the default)
            return float(device.first_depth_sensor().get_option(rs.option.depth_units))  # type: ignore[union-attr]
        except (RuntimeError, AttributeError):
            return 0.001


def _camera_info(rs, device) -> dict:
    info = {}
    for key, field_ in (
        ("name", rs.camera_info.name),
        ("serial", rs.camera_info.serial_number),
        ("firmware", rs.camera_info.firmware_version),
        ("usb", rs.camera_info.usb_type_descriptor),
    ):
        if device.supports(field_):
            info[key] = device.get_info(field_)
    return info
