"""The one RGB-D frame type every source produces and every consumer reads."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Protocol

import numpy as np

from .geometry import Extrinsics, GridSpec, Intrinsics

#: Semantic label values (the GMRPD convention).
LABEL_OTHER = 0
LABEL_DRIVABLE = 1
LABEL_OBSTACLE = 2


class GroundTruth(Protocol):
    """What a simulated source knows about the world around the camera."""

    def occupancy(self, grid: GridSpec) -> np.ndarray:
        """Ground-truth occupancy (geometry.FREE / OCCUPIED, int8) on ``grid`` in the projected body frame."""
        ...


@dataclass
class Frame:
    """One registered RGB-D frame.

    ``image`` is **BGR**, uint8, (H, W, 3) — OpenCV's order, used everywhere in the
    project; convert only at the edges that need RGB. ``depth`` is float32 metres,
    (H, W), registered to ``image``; 0.0 means no measurement.
    """

    image: np.ndarray
    depth: np.ndarray
    intrinsics: Intrinsics
    timestamp_ns: int
    seq: int
    label: np.ndarray | None = None  # (H, W) uint8: LABEL_OTHER / LABEL_DRIVABLE / LABEL_OBSTACLE
    extrinsics: Extrinsics | None = None  # the camera mounting, when the source knows it
    depth_scale: float = 0.001  # metres per raw depth unit of the source (for recording back)
    truth: GroundTruth | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        h, w = self.intrinsics.height, self.intrinsics.width
        if self.image.shape != (h, w, 3) or self.image.dtype != np.uint8:
            raise ValueError(f"image must be uint8 ({h}, {w}, 3), got {self.image.dtype} {self.image.shape}")
        if self.depth.shape != (h, w) or self.depth.dtype != np.float32:
            raise ValueError(f"depth must be float32 ({h}, {w}), got {self.depth.dtype} {self.depth.shape}")
        if self.label is not None and (self.label.shape != (h, w) or self.label.dtype != np.uint8):
            raise ValueError(f"label must be uint8 ({h}, {w}), got {self.label.dtype} {self.label.shape}")

    def resized(self, width: int, height: int) -> "Frame":
        """The frame at another size: area-averaged image, nearest-neighbour depth and label
        (so no depth is invented between a foreground and a background surface)."""
        if (width, height) == (self.width, self.height):
            return self
        import cv2

        return replace(
            self,
            image=cv2.resize(self.image, (width, height), interpolation=cv2.INTER_AREA),
            depth=cv2.resize(self.depth, (width, height), interpolation=cv2.INTER_NEAREST),
            label=None
            if self.label is None
            else cv2.resize(self.label, (width, height), interpolation=cv2.INTER_NEAREST),
            intrinsics=self.intrinsics.scaled(width, height),
        )

    @property
    def width(self) -> int:
        return self.intrinsics.width

    @property
    def height(self) -> int:
        return self.intrinsics.height
