"""How well a segmentation sees what matters to a wheelchair: every obstacle, and only ground as drivable.

A segmentation is scored on a labelled frame (a real frame's hand labels, the synthetic world's truth)
as the safety check uses it: the frame without its label, at processing width, segmented, then Algorithm
1's obstacle cells built from it (the cells the chair's body may never touch). Per labelled obstacle
object (8-connected pixels of the label's obstacle class):

* its **footprint**: the ground cells it stands on, from where its lowest pixel in each image column
  meets the ground plane (the object's contact with the ground, known even where it has no depth) and
  from its own points with depth, projected onto the ground;
* its **coverage**: the fraction of those cells within ``near_m`` (0.2 m) of a perceived obstacle cell;
  an object within ``max_range_m`` (5 m) is *detected* when its coverage is at least 0.7.

Per pixel (at processing width): obstacle recall (of the labelled obstacle pixels of objects within
range), drivable precision (of the pixels segmented drivable, the fraction the label calls drivable) and
drivable recall. The mounting the segmentation plans with is what a camera gives: the frame's own
extrinsics when its source knows them, else fitted to its depth without the label; the footprints use
the ground plane fitted to the label's drivable pixels (or the source's extrinsics).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, cast

import cv2
import numpy as np

from ..frame import LABEL_DRIVABLE, LABEL_OBSTACLE, Frame
from ..geometry import Extrinsics, GridSpec, camera_to_body, depth_to_point_cloud, ground_under_pixels
from .build import CostmapConfig, build_costmap, disk
from .segmentation import SegmentationConfig, segment

if TYPE_CHECKING:
    from ..world.scene import WorldTruth

#: Labelled obstacle blobs smaller than this (pixels at processing width) are label noise, not objects.
MIN_OBJECT_PX = 8
#: The segmentation's time on a frame is the median of this many runs.
TIMING_RUNS = 3
#: An object's points with depth count for its footprint from this height above the road.
OBJECT_POINT_MIN_M = 0.03
#: ... and up to this far behind where it meets the road (the labelled anomalies are small objects).
OBJECT_DEPTH_M = 0.5


@dataclass(frozen=True)
class ObjectScore:
    pixels: int  # labelled pixels at processing width
    range_m: float  # distance from the camera to its contact with the ground
    footprint_cells: int
    coverage: float  # fraction of its footprint cells within near_m of a perceived obstacle cell
    pixel_recall: float  # fraction of its pixels segmented obstacle
    depth_fraction: float  # fraction of its pixels with depth

    def detected(self, min_coverage: float = 0.7) -> bool:
        return self.coverage >= min_coverage


@dataclass
class FrameScore:
    name: str
    objects: list[ObjectScore]
    obstacle_recall: float  # pixels of objects within range
    drivable_precision: float
    drivable_recall: float
    seconds: float  # the segmentation's time on this frame, the mounting given
    mount_seconds: float = 0.0  # fitting the mounting to the frame's depth (0 when its source knows it)
    max_range_m: float = 5.0
    label: np.ndarray | None = field(default=None, repr=False)  # the prediction, for pictures
    occupied: np.ndarray | None = field(default=None, repr=False)  # Algorithm 1's obstacle cells from it

    def in_range(self) -> list[ObjectScore]:
        return [o for o in self.objects if o.range_m <= self.max_range_m]


def _ratio(num: int, den: int) -> float:
    return float(num) / den if den else float("nan")


def object_masks(label: np.ndarray, min_px: int = MIN_OBJECT_PX) -> list[np.ndarray]:
    """The label's obstacle objects (8-connected), each a boolean mask, largest first."""
    n, comp, stats, _ = cv2.connectedComponentsWithStats((label == LABEL_OBSTACLE).astype(np.uint8), connectivity=8)
    keep = [k for k in range(1, n) if stats[k, cv2.CC_STAT_AREA] >= min_px]
    keep.sort(key=lambda k: -stats[k, cv2.CC_STAT_AREA])
    return [comp == k for k in keep]


def object_footprint(mask: np.ndarray, frame: Frame, mount: Extrinsics, grid: GridSpec) -> tuple[np.ndarray, float]:
    """The flat cell indices an object stands on, and its range (m) from the camera (see the module docstring)."""
    ground_xy, ground_t = ground_under_pixels(frame.intrinsics, mount)
    cols = np.flatnonzero(mask.any(axis=0))
    bottom = mask.shape[0] - 1 - np.argmax(mask[::-1, cols], axis=0)  # the lowest object pixel per column
    # (where that is the image's last rows, the object goes on below the image: that is no contact)
    ok = (ground_t[bottom, cols] > 0) & (bottom < mask.shape[0] - 2)
    contact = ground_xy[bottom[ok], cols[ok]]
    cloud = depth_to_point_cloud(frame.depth, frame.intrinsics, mask=mask)
    body = camera_to_body(cloud.points, mount)
    # Its own points: above the road (a label's edge pixels see the ground around it), in its lower part (the
    # top of a tall thing may overhang its base) and no farther than OBJECT_DEPTH_M behind where it meets the
    # road (edge pixels also see what stands behind it).
    cam = mount.translation[:2]
    own = (body[:, 2] > OBJECT_POINT_MIN_M) & (body[:, 2] < 0.5)
    if len(contact):
        rng = float(np.median(np.hypot(*(contact - cam).T)))
        own &= np.hypot(*(body[:, :2] - cam).T) <= rng + OBJECT_DEPTH_M
    xy = np.concatenate([contact, body[own, :2]])
    if not len(xy):
        return np.zeros(0, np.int64), float("inf")
    if not len(contact):
        rng = float(np.median(np.hypot(*(xy - cam).T)))
    rows, cc = grid.to_cells(xy)
    inside = grid.contains(rows, cc)
    return np.unique(rows[inside] * grid.cols + cc[inside]), rng


def world_objects(frame: Frame, grid: GridSpec) -> list[tuple[np.ndarray, float]] | None:
    """For a synthetic frame, each object of its world in view: the cells of its true footprint where the camera
    sees its surface (within a cell of the label's obstacle points), and its range; None for other frames.

    The label merges objects that touch in the image (a box in front of a wall) and its edge pixels see
    what lies behind, so the world's own objects are the better instances where they are known."""
    world, pose = getattr(frame.truth, "world", None), getattr(frame.truth, "robot_pose", None)
    if world is None or pose is None or frame.label is None:
        return None
    from ..world.shapes import overlaps_cells

    mount = cast("WorldTruth", frame.truth).extrinsics  # a synthetic frame's truth (it has a world and a pose)
    cloud = depth_to_point_cloud(frame.depth, frame.intrinsics, mask=frame.label == LABEL_OBSTACLE)
    body = camera_to_body(cloud.points, mount)
    body = body[body[:, 2] > OBJECT_POINT_MIN_M]
    rows, cols = grid.to_cells(body[:, :2])
    inside = grid.contains(rows, cols)
    surface: np.ndarray = np.zeros(grid.shape, np.uint8)
    surface[rows[inside], cols[inside]] = 1
    surface = cv2.dilate(surface, np.ones((3, 3), np.uint8)) > 0
    centres = grid.all_centres()
    cam = mount.translation[:2]
    out = []
    for obj in world.objects:
        cells = overlaps_cells(obj.in_frame(pose), centres, grid.resolution / 2.0) & surface
        if cells.any():
            r, c = np.nonzero(cells)
            out.append((r * grid.cols + c, float(np.min(np.hypot(*(centres[r, c] - cam).T)))))
    return out


def score_frame(
    frame: Frame,
    truth_mount: Extrinsics,
    segmentation: SegmentationConfig,
    name: str = "",
    max_range_m: float = 5.0,
    near_m: float = 0.2,
    costmap: CostmapConfig | None = None,
) -> FrameScore:
    """Score ``segmentation`` on the labelled ``frame`` (already at processing width) against its label."""
    from ..planner import frame_mounting
    from ..safety import SAFETY_COSTMAP

    truth = cast(np.ndarray, frame.label)  # a labelled frame (see above)
    unlabelled = replace(frame, label=None)
    t0 = time.perf_counter()
    mount = frame_mounting(unlabelled)
    t1 = time.perf_counter()
    # (origin 'label' scores Algorithm 1 on the label itself: the best the costmap can do)
    source = frame if segmentation.origin == "label" else unlabelled
    times = []
    net = None
    if segmentation.origin == "fused":
        from .learned_segmentation import load_segnet

        assert segmentation.net is not None  # SegmentationConfig requires it for this origin
        net = load_segnet(segmentation.net)
    for _ in range(TIMING_RUNS):  # the median of a few runs: the first pays for caches and imports
        if net is not None:
            net.forget()  # each run pays for the network (serve's second caller on a frame does not)
        t = time.perf_counter()
        predicted = segment(source, segmentation, mount)
        times.append(time.perf_counter() - t)
    seconds = float(np.median(times))
    built = build_costmap(unlabelled, predicted.label, mount, costmap or SAFETY_COSTMAP, depth=predicted.depth)
    grid = built.costmap.grid
    near = cv2.dilate(built.occupied_raw.astype(np.uint8), disk(near_m / grid.resolution)).ravel() > 0
    objects, obs_hit, obs_all = [], 0, 0
    known = world_objects(frame, grid)
    if known is not None:
        objects = [
            ObjectScore(
                pixels=0,
                range_m=rng,
                footprint_cells=len(cells),
                coverage=float(near[cells].mean()),
                pixel_recall=float("nan"),
                depth_fraction=float("nan"),
            )
            for cells, rng in known
        ]
    for mask in object_masks(truth):
        cells, rng = object_footprint(mask, frame, truth_mount, grid)
        hit = int((predicted.label[mask] == LABEL_OBSTACLE).sum())
        if known is None:
            objects.append(
                ObjectScore(
                    pixels=int(mask.sum()),
                    range_m=rng,
                    footprint_cells=len(cells),
                    coverage=float(near[cells].mean()) if len(cells) else 0.0,
                    pixel_recall=hit / int(mask.sum()),
                    depth_fraction=float((frame.depth[mask] > 0).mean()),
                )
            )
        if rng <= max_range_m:
            obs_hit, obs_all = obs_hit + hit, obs_all + int(mask.sum())
    pred_drv, true_drv = predicted.label == LABEL_DRIVABLE, truth == LABEL_DRIVABLE
    both = int((pred_drv & true_drv).sum())
    return FrameScore(
        name=name,
        objects=objects,
        obstacle_recall=_ratio(obs_hit, obs_all),
        drivable_precision=_ratio(both, int(pred_drv.sum())),
        drivable_recall=_ratio(both, int(true_drv.sum())),
        seconds=seconds,
        mount_seconds=t1 - t0,
        max_range_m=max_range_m,
        label=predicted.label,
        occupied=built.occupied_raw,
    )


def summary(scores: list[FrameScore], min_coverage: float = 0.7) -> dict:
    """Totals over frames: objects detected within range, pixel rates pooled by frame means, time per frame."""
    objects = [o for s in scores for o in s.in_range()]

    def mean(values):
        values = [v for v in values if v == v]
        return float(np.mean(values)) if values else float("nan")

    return {
        "frames": len(scores),
        "objects": len(objects),
        "detected": sum(o.detected(min_coverage) for o in objects),
        "min_coverage": min((o.coverage for o in objects), default=float("nan")),
        "obstacle_recall": mean(s.obstacle_recall for s in scores),
        "drivable_precision": mean(s.drivable_precision for s in scores),
        "drivable_recall": mean(s.drivable_recall for s in scores),
        "ms_p50": 1e3 * float(np.median([s.seconds for s in scores])) if scores else float("nan"),
        "mount_ms_p50": 1e3 * float(np.median([s.mount_seconds for s in scores])) if scores else float("nan"),
    }


def format_scores(scores: list[FrameScore], origin: str) -> str:
    lines = [
        f"segmentation '{origin}':",
        f"{'frame':<14} {'objects in 5 m':>14} {'min coverage':>12} {'obstacle px':>11} "
        f"{'drivable P':>10} {'drivable R':>10} {'seg ms':>7} {'fit ms':>7}",
    ]
    for s in scores:
        inr = s.in_range()
        cover = min((o.coverage for o in inr), default=float("nan"))
        lines.append(
            f"{s.name[:14]:<14} {sum(o.detected() for o in inr):>7}/{len(inr):<6} {cover:>12.2f} "
            f"{s.obstacle_recall:>11.2f} {s.drivable_precision:>10.3f} {s.drivable_recall:>10.3f} "
            f"{1e3 * s.seconds:>7.1f} {1e3 * s.mount_seconds:>7.1f}"
        )
    t = summary(scores)
    lines.append(
        f"{'all':<14} {t['detected']:>7}/{t['objects']:<6} {t['min_coverage']:>12.2f} "
        f"{t['obstacle_recall']:>11.2f} {t['drivable_precision']:>10.3f} {t['drivable_recall']:>10.3f} "
        f"{t['ms_p50']:>7.1f} {t['mount_ms_p50']:>7.1f} (p50)"
    )
    lines.append(
        "(seg ms: the segmentation, its mounting given; fit ms: fitting the mounting to the frame's depth, "
        "which a calibrated camera does not need)"
    )
    return "\n".join(lines)


def score_picture(frame: Frame, score: FrameScore) -> np.ndarray:
    """Image | truth | prediction | misses: labelled obstacle pixels not segmented obstacle in red, pixels
    segmented drivable that the label does not call drivable in magenta."""
    from ..viz import colorize_label

    # a labelled frame, and a score from score_frame (which keeps its prediction)
    truth, pred = cast(np.ndarray, frame.label), cast(np.ndarray, score.label)
    miss = frame.image.copy() // 2
    miss[(truth == LABEL_OBSTACLE) & (pred != LABEL_OBSTACLE)] = (0, 0, 255)
    miss[(pred == LABEL_DRIVABLE) & (truth != LABEL_DRIVABLE)] = (255, 0, 255)
    return np.hstack([frame.image, colorize_label(truth, truth.shape), colorize_label(pred, pred.shape), miss])
