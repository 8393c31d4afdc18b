"""Configuration of the folder backend."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ...geometry import DEFAULT_MAX_RANGE_M

#: Image file types read from ``rgb/``; depth and labels are always 16-bit / 8-bit PNG.
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")


@dataclass
class DirectoryConfig:
    """A folder laid out like the GMRPD fixtures.

    ``rgb/NAME.png`` (8-bit BGR as OpenCV reads it), ``depth_u16/NAME.png``
    (uint16 depth units, 0 = none), optional ``label/NAME.png`` (uint8: 0 other,
    1 drivable, 2 obstacle) and ``camera.json`` (width, height, fx, fy, cx, cy,
    optional depth_scale_m, max_range_m and an ``extrinsics`` object with height,
    pitch, roll, yaw, x, y, for every frame) and optional ``extrinsics/NAME.json``
    (one frame's camera mounting). Frames are read in name order.
    """

    path: Path
    loop: bool = False
    fps: float = 30.0  # nominal, for timestamps and pacing
    max_range_m: float | None = None  # default: camera.json's max_range_m, else 10 m

    def __post_init__(self) -> None:
        self.path = Path(self.path)

    def resolved_max_range(self, camera: dict) -> float:
        if self.max_range_m is not None:
            return self.max_range_m
        return float(camera.get("max_range_m", DEFAULT_MAX_RANGE_M))
