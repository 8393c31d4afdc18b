"""Where PPG's drivable-area and obstacle pixels come from.

Five origins, chosen by :class:`SegmentationConfig.origin`:

* ``label``: the frame's own label (a dataset's hand labels, the synthetic ground truth);
* ``folder``: label PNGs made by any segmentation model, one per frame, named like the
  frame (``NNNNNN.png`` by sequence number, or the source's own names for ``dir:``);
* ``depth``: no network at all, from depth alone, as S2P2's reference SSLG makes its labels: the road's
  disparity model, thresholds from the D415's error model, and every region enclosed by the road that
  is not road an obstacle (:mod:`.depth_segmentation`). What a camera without labels uses;
* ``fused``: ``depth``, plus every pixel a learned RGB-D segmentation network (``net``, an exported
  ``segnet`` model) calls an obstacle (:mod:`.learned_segmentation`): what colour sees and depth cannot.
  What a camera uses when serve, bench or PPG is given ``--seg-model``;
* ``geometric``: the first depth heuristic, kept for comparison: points near the ground plane
  (within 4 cm plus 0.002 z^2) are drivable, points above it obstacles.

``noise`` > 0 passes the result through the synthetic world's perception-noise model
(the paper's "inaccurate perception" setting).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import cv2
import numpy as np

from ..errors import UsageError
from ..frame import LABEL_DRIVABLE, LABEL_OBSTACLE, LABEL_OTHER, Frame
from ..geometry import (
    Extrinsics,
    GeometryError,
    depth_to_point_cloud,
    estimate_ground_plane,
    ground_normal_from_extrinsics,
)

ORIGINS = ("label", "folder", "depth", "fused", "geometric")
#: What a frame without a label is segmented by: on a camera, in serve, bench and the safety check (``fused``
#: when a segmentation network is given).
CAMERA_ORIGIN = "depth"


class Segmented(NamedTuple):
    """A segmentation: the (H, W) uint8 label (0 other, 1 drivable, 2 obstacle) and the depth (metres) Algorithm 1
    builds the costmap from with it: the frame's own, except where the depth segmentation placed an obstacle
    that returned no depth at the road's depth under it."""

    label: np.ndarray
    depth: np.ndarray


@dataclass(frozen=True)
class SegmentationConfig:
    origin: str = "label"
    folder: Path | None = None  # for origin 'folder'
    noise: float = 0.0  # perception-noise strength in [0, 1]
    noise_seed: int = 0
    net: Path | None = None  # for origin 'fused': the segnet model
    # geometric segmentation
    ground_tolerance_m: float = 0.04  # |height| below this (plus the range term) is ground
    ground_tolerance_per_m2: float = 0.002  # grows with range squared, as stereo depth noise does
    obstacle_max_height_m: float = 1.8  # above this a point cannot hit a seated person's wheelchair

    def __post_init__(self) -> None:
        if self.origin not in ORIGINS:
            raise UsageError(f"unknown segmentation origin '{self.origin}'; choose from {', '.join(ORIGINS)}")
        if self.origin == "folder" and self.folder is None:
            raise UsageError("segmentation origin 'folder' needs a folder of label PNGs")
        if self.origin == "fused" and self.net is None:
            raise UsageError("segmentation origin 'fused' needs a segmentation model (--seg-model PATH)")
        if not 0.0 <= self.noise <= 1.0:
            raise UsageError(f"perception noise must be in [0, 1], got {self.noise}")


def camera_segmentation(frame: Frame, net: Path | None = None) -> SegmentationConfig:
    """How the runtime segments ``frame``: by its own label when its source has one, else from depth, fused
    with the segmentation network ``net`` when one is given."""
    if frame.label is not None:
        return SegmentationConfig(origin="label")
    return SegmentationConfig(origin="fused", net=net) if net is not None else SegmentationConfig(origin=CAMERA_ORIGIN)


def segment(
    frame: Frame, config: SegmentationConfig, extrinsics: Extrinsics | None = None, name: str | None = None
) -> Segmented:
    """The label (0 other, 1 drivable, 2 obstacle) PPG uses for ``frame``, and the depth to build with it."""
    depth = frame.depth
    if config.origin == "label":
        if frame.label is None:
            raise UsageError("this source has no labels; use --segmentation depth or folder:PATH")
        label = frame.label
    elif config.origin == "folder":
        assert config.folder is not None  # SegmentationConfig requires it for this origin
        label = _read_label(config.folder, name or f"{frame.seq:06d}", frame.depth.shape)
    elif config.origin in ("depth", "fused"):
        from .depth_segmentation import depth_segmentation

        learned = None
        if config.origin == "fused":
            from .learned_segmentation import load_segnet

            assert config.net is not None  # SegmentationConfig requires it for this origin
            learned = load_segnet(config.net).obstacles(frame.image, frame.depth)
        mount = extrinsics or frame.extrinsics
        if mount is None:
            try:
                mount = estimate_ground_plane(frame.depth, frame.intrinsics).to_extrinsics()
            except GeometryError:  # no ground visible: nothing is known to be drivable
                label = np.full(frame.depth.shape, LABEL_OTHER, np.uint8)
                if learned is not None:
                    label[learned] = LABEL_OBSTACLE
                return Segmented(label, depth)
        label, depth = depth_segmentation(frame, mount, learned=learned)
    else:
        label = geometric_segmentation(frame, extrinsics or frame.extrinsics, config)
    if config.noise > 0:
        from ..world.noise import perturb_labels

        label = perturb_labels(label, config.noise, np.random.default_rng([config.noise_seed, frame.seq]))
    return Segmented(label, depth)


def geometric_segmentation(frame: Frame, extrinsics: Extrinsics | None, config: SegmentationConfig) -> np.ndarray:
    """Drivable/obstacle labels from depth and the ground plane (fitted when extrinsics are unknown)."""
    label = np.full(frame.depth.shape, LABEL_OTHER, dtype=np.uint8)
    cloud = depth_to_point_cloud(frame.depth, frame.intrinsics)
    if len(cloud) == 0:
        return label
    if extrinsics is None:
        try:
            plane = estimate_ground_plane(frame.depth, frame.intrinsics)
        except GeometryError:
            return label  # no ground visible: nothing is known to be drivable
        normal, height = plane.normal, plane.height
    else:
        normal, height = ground_normal_from_extrinsics(extrinsics), extrinsics.height
    h = cloud.points @ normal + height
    z = cloud.points[:, 2]
    tolerance = config.ground_tolerance_m + config.ground_tolerance_per_m2 * z**2
    ground = np.abs(h) <= tolerance
    obstacle = (h > tolerance) & (h <= config.obstacle_max_height_m)
    label[cloud.v[ground], cloud.u[ground]] = LABEL_DRIVABLE
    label[cloud.v[obstacle], cloud.u[obstacle]] = LABEL_OBSTACLE
    return label


def _read_label(folder: Path, name: str, shape: tuple[int, int]) -> np.ndarray:
    path = Path(folder) / f"{name}.png"
    if not path.is_file():
        raise UsageError(f"no label {path} for frame {name}")
    label = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if label is None or label.ndim != 2:
        raise UsageError(f"{path} is not a single-channel label PNG")
    if label.shape != shape:
        label = cv2.resize(label, shape[::-1], interpolation=cv2.INTER_NEAREST)
    if label.max(initial=0) > LABEL_OBSTACLE:
        raise UsageError(f"{path} holds values above {LABEL_OBSTACLE}; labels are 0 other, 1 drivable, 2 obstacle")
    return label.astype(np.uint8)
