"""Configuration of the RealSense backend (live camera or recorded file)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ...geometry import DEFAULT_MAX_RANGE_M

#: Post-processing filters the backend can run, listed in the order the SDK
#: documents for them (depth->disparity, spatial, temporal, disparity->depth,
#: hole filling). Decimation is left out on purpose: it changes the depth
#: resolution and would break registration with the colour image.
FILTER_ORDER = ("spatial", "temporal", "hole_filling")

#: Extensions librealsense plays back; 2.59 records only rosbag2 ``.db3``.
PLAYBACK_SUFFIXES = (".db3", ".bag")


@dataclass
class RealSenseConfig:
    """A live camera (``serial`` optional) or, when ``file`` is set, a recording.

    Live: colour and depth at ``width`` x ``height`` and ``fps``, depth aligned to
    colour, a frame queue of depth 1 (the newest frame wins), and reconnection with
    exponential back-off (``reconnect_initial_s`` doubling up to ``reconnect_max_s``)
    after the camera disappears.

    File: every frame in order by default; ``realtime`` plays at the recorded pace
    and drops frames like a live camera; ``loop`` restarts at the end.
    """

    serial: str | None = None
    file: Path | None = None
    width: int = 640
    height: int = 480
    fps: int = 30
    depth_width: int | None = None  # default: the colour size (depth is aligned to colour either way)
    depth_height: int | None = None
    filters: tuple[str, ...] = ()
    realtime: bool = False
    loop: bool = False
    frame_timeout_s: float = 1.0  # live: no frame for this long means the camera is gone
    file_stall_timeout_s: float = 5.0  # file: no frame and not at the end for this long is an error
    reconnect_initial_s: float = 0.5
    reconnect_max_s: float = 8.0
    max_range_m: float = DEFAULT_MAX_RANGE_M

    def __post_init__(self) -> None:
        unknown = [f for f in self.filters if f not in FILTER_ORDER]
        if unknown:
            raise ValueError(f"unknown RealSense filter(s) {', '.join(unknown)}; choose from {', '.join(FILTER_ORDER)}")
        # Run the filters in the SDK's order whatever order the user listed them in.
        self.filters = tuple(f for f in FILTER_ORDER if f in self.filters)
        if self.file is not None:
            self.file = Path(self.file)

    @property
    def depth_size(self) -> tuple[int, int]:
        return (self.depth_width or self.width, self.depth_height or self.height)
