"""The safety check every published path passes, and the guarded planner serve and bench share.

:class:`GuardedPlanner` runs one frame through: calibration -> the planner (learned or classical)
-> the safety check against the **same frame's** costmap -> the fallback when the check fails.
serve publishes what it returns; bench times exactly this call, so its end-to-end figure is
serve's pipeline minus serialising and publishing.

The safety costmap (:data:`SAFETY_COSTMAP`) is PPG's Algorithm 1 with two changes, both
towards caution: free space only where drivable points landed (``free_fill="observed"``: no hulls
over occluded floor), and no statistical outlier removal (``sor_k=0``): every obstacle point is
kept, so the check sees at least the obstacles Algorithm 1 sees. Depth noise that outlier removal
would drop either is caught by the flying-pixel filter and the minimum cluster size, or makes the
check reject a path it could have accepted (measured on 263 synthetic paths: 205 accepted without
outlier removal, 209 with it), never the reverse. Outlier removal is the costliest step of
Algorithm 1 (about 20 ms of 22 ms at 320x224 on a 2-core CPU); without it the check takes about 3 ms.

With ``overlap`` (the default), the safety costmap is built on a worker thread while the planner
runs: it needs only the frame's depth and the camera mounting, and onnxruntime releases Python's
lock during inference, so on a GPU (a Jetson) the check costs only the segment test at the end.

Frames and units: paths are 25 x 3 metres in the body frame; the check uses their x, y in the
projected body frame, from the robot at the origin through every node.
"""

from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from .decode import DecodedPath
from .frame import Frame
from .geometry import OCCUPIED, Extrinsics, GeometryError, Pose2D
from .planner import ClassicalPlanner, PathPlanner, frame_costmap, frame_mounting
from .ppg.build import CostmapConfig
from .ppg.costmap import Costmap
from .ppg.path import pad_mask, segments_free

#: The run-time safety costmap: observed free space, every obstacle point kept (see the module docstring).
SAFETY_COSTMAP = CostmapConfig(free_fill="observed", sor_k=0)


def safety_costmap(frame: Frame, mount: Extrinsics, config: CostmapConfig = SAFETY_COSTMAP) -> Costmap:
    """The costmap a path is checked against: Algorithm 1 on this frame (at processing width)."""
    return frame_costmap(frame, mount, config).costmap


def check_path(costmap: Costmap, nodes: np.ndarray) -> tuple[bool, str]:
    """Whether the path from the robot (the origin) through ``nodes`` (N, >= 2; x, y in metres, projected
    body frame) avoids every OCCUPIED cell; off-grid and unknown cells are allowed (the camera's blind zone)."""
    chain = np.vstack([[0.0, 0.0], np.asarray(nodes, dtype=np.float64)[:, :2]])
    if not np.isfinite(chain).all():
        return False, "the path has non-finite points"
    clear = pad_mask(costmap.cells != OCCUPIED, outside=True)
    ok = segments_free(clear, costmap.grid, chain[:-1], chain[1:])
    if ok.all():
        return True, ""
    return False, f"segment {int(np.flatnonzero(~ok)[0]) + 1} crosses an obstacle"


@dataclass
class GuardedPlan:
    """One frame's outcome: ``path`` is set only when it passed the safety check (``valid``)."""

    path: DecodedPath | None
    reason: str  # why the planner's path was rejected or there is none; '' for a clean valid path
    timings: dict = field(default_factory=dict)  # seconds per stage
    extrinsics: Extrinsics | None = None

    @property
    def valid(self) -> bool:
        return self.path is not None


class GuardedPlanner:
    """A path planner, the safety check on the same frame, and a fallback (a PPG planner or none)."""

    def __init__(self, planner: PathPlanner, fallback: ClassicalPlanner | None = None,
                 costmap: CostmapConfig = SAFETY_COSTMAP, overlap: bool = True) -> None:
        self.planner, self.fallback, self.costmap_config = planner, fallback, costmap
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="safety") if overlap else None

    @property
    def name(self) -> str:
        return self.planner.name

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None

    def plan(self, frame: Frame, goal: Pose2D) -> GuardedPlan:
        timings: dict = {}
        t = time.perf_counter()
        try:
            mount = frame_mounting(frame, self.planner.extrinsics)
        except GeometryError as err:
            timings["calibration"] = time.perf_counter() - t
            return GuardedPlan(None, f"no camera mounting: {err}", timings)
        timings["calibration"] = time.perf_counter() - t

        def build() -> tuple[Costmap, float]:
            t0 = time.perf_counter()
            return safety_costmap(frame, mount, self.costmap_config), time.perf_counter() - t0

        pending = self._pool.submit(build) if self._pool is not None else None
        path = self.planner.plan_mounted(frame, goal, mount, timings)
        t = time.perf_counter()
        costmap, build_s = pending.result() if pending is not None else build()
        timings["safety_wait" if pending is not None else "safety_costmap"] = time.perf_counter() - t
        if pending is not None:
            timings["safety_costmap"] = build_s  # on the worker, overlapping the planner
        return self.check(frame, goal, mount, costmap, path, timings)

    def check(self, frame: Frame, goal: Pose2D, mount: Extrinsics, costmap: Costmap, path: DecodedPath,
              timings: dict | None = None) -> GuardedPlan:
        """The second half of :meth:`plan`: the planner's ``path`` against this frame's ``costmap``, and the
        fallback when it fails (bench's pipelined run calls it with a costmap built on another thread)."""
        timings = {} if timings is None else timings
        with _Stage(timings, "safety_check"):
            safe, why = check_path(costmap, path.points) if path.ok else (False, path.reason)
        if safe:
            return GuardedPlan(path, "", timings, mount)
        reason = f"path rejected: {why}" if path.ok else why
        if self.fallback is None:
            return GuardedPlan(None, reason, timings, mount)
        with _Stage(timings, "fallback"):
            backup = self.fallback.plan_mounted(frame, goal, mount)
            safe, why = check_path(costmap, backup.points) if backup.ok else (False, backup.reason)
        if safe:
            return GuardedPlan(backup, f"{reason}; fallback {self.fallback.name}", timings, mount)
        return GuardedPlan(None, f"{reason}; fallback {self.fallback.name}: {why}", timings, mount)


class _Stage:
    """Adds the seconds of a with-block to ``timings[name]``."""

    def __init__(self, timings: dict, name: str) -> None:
        self.timings, self.name = timings, name

    def __enter__(self):
        self.t = time.perf_counter()
        return self

    def __exit__(self, *exc):
        self.timings[self.name] = self.timings.get(self.name, 0.0) + time.perf_counter() - self.t
        return False
