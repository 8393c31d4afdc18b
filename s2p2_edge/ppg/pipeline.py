"""PPG on one frame: segmentation -> costmap -> goals -> plans -> 25-node paths -> image labels."""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import asdict, dataclass, field

import numpy as np

from ..outcomes import Outcome
from ..errors import UsageError
from ..frame import LABEL_DRIVABLE, Frame
from ..geometry import OCCUPIED, Extrinsics, GeometryError, Pose2D, estimate_ground_plane, ground_under_pixels
from .build import CostmapBuild, CostmapConfig, build_costmap, truth_costmap
from .costmap import Costmap
from .labels import Footprint, LabelProjector
from .path import pad_mask, resample_path, segments_free
from .planners import PlanResult, make_planner
from .segmentation import SegmentationConfig, segment


@dataclass(frozen=True)
class GoalSampling:
    """Random goal poses per frame: most on traversable cells in view, some deliberately not.

    ``infeasible_fraction`` of the goals land on non-traversable cells in the camera's view
    (occupied or unknown) to exercise the paper's nearest-free-cell fallback. Headings point
    roughly away from the robot: the bearing to the goal plus a uniform offset of at most
    ``heading_spread_deg``.

    ``detour_fraction`` of the feasible goals are drawn, where there are any, from the traversable cells
    that a straight line from the robot cannot reach (it crosses an occupied cell): goals behind and
    beside obstacles, whose path must bend, so that a planner has to look at the scene to reach them.
    """

    min_distance_m: float = 1.5
    max_distance_m: float = 9.5
    infeasible_fraction: float = 0.2
    heading_spread_deg: float = 60.0
    detour_fraction: float = 0.0

    def __post_init__(self) -> None:
        for name in ("infeasible_fraction", "detour_fraction"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"{name} must lie in 0..1, got {value!r}")


@dataclass(frozen=True)
class PPGConfig:
    width: int = 320  # the model's input size; frames are resized to it before anything else
    height: int = 224
    planner: str = "astar"
    planner_options: dict = field(default_factory=dict)
    goals_per_frame: int = 4
    seed: int = 0
    #: How far the start may be snapped to free space: the camera's blind zone in front of the
    #: robot (about 1 m for a D415 at 0.5 m height pitched 10 degrees down) plus Algorithm 1's
    #: 0.5 m constriction, with room for obstacles right at the edge of the view.
    start_snap_m: float = 3.0
    costmap: CostmapConfig = CostmapConfig()
    segmentation: SegmentationConfig = SegmentationConfig()
    goals: GoalSampling = GoalSampling()
    footprint: Footprint = Footprint()
    #: Plan on the runtime safety check's traversable cells (ground seen free this frame, the robot's
    #: footprint on it, the blind zone ahead; :mod:`s2p2_edge.safety`) instead of Algorithm 1's free
    #: cells, so that every label is a path serve's check accepts and a model learns paths it will publish.
    safe_labels: bool = False
    #: Plan first with this much room (metres) to the obstacles, then, where that finds no path to the goal
    #: itself (or, with ``safe_labels``, none the check accepts), without it: a shortest path otherwise runs
    #: along the very edge of the inflated obstacles (of the check's traversable cells with ``safe_labels``),
    #: and a model's small deviations from such a label enter them. Without ``safe_labels`` the room is to
    #: Algorithm 1's occupied cells (:meth:`~s2p2_edge.ppg.costmap.Costmap.with_margin`); 0: the paper's labels.
    label_margin_m: float = 0.2
    #: Consecutive frames that share a split (train/val/test); see :func:`~s2p2_edge.ppg.dataset.split_of`.
    split_group: int = 1

    def to_dict(self) -> dict:
        data = asdict(self)
        data["segmentation"]["folder"] = str(self.segmentation.folder) if self.segmentation.folder else None
        data["segmentation"]["net"] = str(self.segmentation.net) if self.segmentation.net else None
        return data


@dataclass
class Sample:
    goal: np.ndarray  # (3,) x, y, theta: the input goal pose in the projected body frame
    ok: bool
    reason: str
    nodes: np.ndarray  # (25, 2) metres, projected body frame (NaN when not ok)
    goal_used: np.ndarray  # (2,) where the planner actually planned to
    goal_replaced: bool
    path_label: np.ndarray | None  # (H, W) uint8 0/1
    goal_label: np.ndarray  # (H, W) uint8 0/1
    plan_time_s: float
    path: np.ndarray  # (M, 2) the planner's own path before resampling (empty when not ok)
    planner: str = ""  # who planned the label: PPG's planner, or "body astar" (``safe_labels``); '' when not ok


@dataclass
class FrameResult:
    frame: Frame  # resized to the model's input size
    label: np.ndarray  # the segmentation PPG used
    extrinsics: Extrinsics
    build: CostmapBuild
    truth: Costmap | None  # for scoring paths (SR)
    reference: Costmap  # Algorithm 1 on the true labels, for the costmap distance (perception quality)
    samples: list[Sample]
    timings: dict


def frame_extrinsics(frame: Frame) -> Extrinsics:
    """The frame's camera mounting: the source's own, else fitted to the ground in its depth."""
    if frame.extrinsics is not None:
        return frame.extrinsics
    mask = (
        frame.label == LABEL_DRIVABLE
        if frame.label is not None and (frame.label == LABEL_DRIVABLE).sum() > 200
        else None
    )
    try:
        return estimate_ground_plane(frame.depth, frame.intrinsics, mask=mask).to_extrinsics()
    except GeometryError as err:
        raise GeometryError(f"frame {frame.seq}: no extrinsics and no ground plane in its depth ({err})") from None


def hidden_goal_cells(costmap: Costmap, cells: np.ndarray) -> np.ndarray:
    """The flat cell indices among ``cells`` whose straight line from the robot (the origin) crosses an
    occupied cell: reachable, if at all, only by a path that bends around something."""
    if not len(cells):
        return cells
    grid = costmap.grid
    rows, cols = np.unravel_index(cells, grid.shape)
    ends = grid.cell_centres(rows, cols)
    clear = pad_mask(costmap.cells != OCCUPIED, outside=True)
    return cells[~segments_free(clear, grid, np.zeros_like(ends), ends)]


def sample_goals(
    costmap: Costmap, intrinsics, extrinsics: Extrinsics, count: int, config: GoalSampling, rng: np.random.Generator
) -> list[Pose2D]:
    """``count`` goal poses in the camera's view (see :class:`GoalSampling`)."""
    grid = costmap.grid
    ground, depth = ground_under_pixels(intrinsics, extrinsics)
    rows, cols = grid.to_cells(ground[depth > 0])
    inside = grid.contains(rows, cols)
    in_view = np.zeros(grid.shape, dtype=bool)
    in_view[rows[inside], cols[inside]] = True
    centres = grid.all_centres()
    dist = np.hypot(centres[..., 0], centres[..., 1])
    ring = in_view & (dist >= config.min_distance_m) & (dist <= config.max_distance_m)
    feasible = np.flatnonzero((ring & costmap.traversable).ravel())
    infeasible = np.flatnonzero((ring & ~costmap.traversable).ravel())
    hidden = hidden_goal_cells(costmap, feasible) if config.detour_fraction > 0 else feasible[:0]
    goals = []
    for _ in range(count):
        pool = (
            infeasible
            if (rng.random() < config.infeasible_fraction and len(infeasible)) or not len(feasible)
            else feasible
        )
        if pool is feasible and len(hidden) and rng.random() < config.detour_fraction:
            pool = hidden
        if not len(pool):
            pool = np.flatnonzero(ring.ravel()) if ring.any() else np.arange(grid.rows * grid.cols)
        r, c = np.unravel_index(int(rng.choice(pool)), grid.shape)
        x, y = grid.cell_centres(r, c) + rng.uniform(-0.5, 0.5, 2) * grid.resolution
        spread = math.radians(config.heading_spread_deg)
        goals.append(Pose2D(float(x), float(y), float(math.atan2(y, x) + rng.uniform(-spread, spread))))
    return goals


def run_ppg(
    frame: Frame,
    config: PPGConfig,
    truth_occupancy: np.ndarray | None = None,
    name: str | None = None,
    index: int | None = None,
) -> FrameResult:
    """Everything PPG does for one frame.

    The ground-truth costmap for scoring comes from ``truth_occupancy`` (the simulator's, on
    ``config.costmap.grid``) or, when PPG works from other labels than the frame's own, from
    Algorithm 1 on the frame's labels, as the paper does; the latter is also the reference that
    perception quality (the costmap distance) is measured against. ``index`` seeds the goal sampling
    (default: the frame's seq).
    """
    t0 = time.perf_counter()
    frame = frame.resized(config.width, config.height)
    extrinsics = frame_extrinsics(frame)
    label, seg_depth = segment(frame, config.segmentation, extrinsics, name)
    t1 = time.perf_counter()
    build = build_costmap(frame, label, extrinsics, config.costmap, depth=seg_depth)
    perceived_from_truth = config.segmentation.origin == "label" and config.segmentation.noise == 0
    # the paper's ground-truth costmap: Algorithm 1 on the ground-truth labels
    reference = (
        build.costmap
        if perceived_from_truth or frame.label is None
        else build_costmap(frame, frame.label, extrinsics, config.costmap).costmap
    )
    truth: Costmap | None
    if truth_occupancy is not None:  # the simulator knows better: its true occupancy, inflated
        truth = truth_costmap(truth_occupancy, build.costmap.grid, config.costmap)
    else:
        # no truth without labels: the reference would be the perceived costmap itself
        truth = None if perceived_from_truth or frame.label is None else reference
    rng = np.random.default_rng([config.seed, frame.seq if index is None else index])
    goals = sample_goals(build.costmap, frame.intrinsics, extrinsics, config.goals_per_frame, config.goals, rng)
    planner = make_planner(config.planner, max_start_snap_m=config.start_snap_m, **config.planner_options)
    margins = (config.label_margin_m, 0.0) if config.label_margin_m > 0 else (0.0,)
    if config.safe_labels:
        from ..safety import build_safety_map  # safety builds on the planners, which build on this module

        safety = build_safety_map(dataclasses.replace(frame, label=label), extrinsics)
        plan_on = [safety.planning_costmap(m) for m in margins]
    else:
        safety, plan_on = None, [build.costmap.with_margin(m) for m in margins]
    projector = LabelProjector(frame.intrinsics, extrinsics, config.footprint)
    samples, plan_time, label_time = [], 0.0, 0.0
    for goal in goals:
        t = time.perf_counter()
        result = plan_label(planner, plan_on, goal, safety)
        t_plan = time.perf_counter()
        goal_arr = goal.as_array()
        if result.ok:
            nodes = resample_path(result.path)
            path_label = projector.path_label(nodes, frame.depth)
        else:
            nodes, path_label = np.full((25, 2), np.nan), None
        goal_label = projector.goal_label(goal, frame.depth)
        label_time += time.perf_counter() - t_plan
        plan_time += t_plan - t
        samples.append(
            Sample(
                goal=goal_arr,
                ok=result.ok,
                reason=result.reason,
                nodes=nodes,
                goal_used=np.asarray(result.goal, dtype=np.float64),
                goal_replaced=result.goal_replaced,
                path_label=path_label,
                goal_label=goal_label,
                plan_time_s=t_plan - t,
                path=result.path,
                planner=result.planner if result.ok else "",
            )
        )
    timings = {"segmentation": t1 - t0, **build.timings, "planning": plan_time, "labels": label_time}
    return FrameResult(
        frame=frame,
        label=label,
        extrinsics=extrinsics,
        build=build,
        truth=truth,
        reference=reference,
        samples=samples,
        timings=timings,
    )


def plan_label(planner, costmaps: list[Costmap], goal: Pose2D, safety=None) -> PlanResult:
    """A label's plan: on each of ``costmaps`` in turn (the first ones with room to the obstacles, the last
    without), the first path to the goal itself (the last costmap's may replace an unreachable goal, as the
    planner does) that, with a ``safety`` map, the runtime check accepts; with ``safety`` and none of them
    accepted, the body's own planner (never a label the check refuses)."""
    for i, costmap in enumerate(costmaps):
        result = planner.plan(costmap, (0.0, 0.0), goal)
        passed = result.ok and (safety is None or _passes(safety, result.path))
        if passed and not (i < len(costmaps) - 1 and result.goal_replaced):  # room must not move the goal
            return result
    return _body_label(safety, goal, result) if safety is not None else result


def _body_label(safety, goal: Pose2D, point: PlanResult) -> PlanResult:
    """With ``safe_labels``, where the point planner's path fails the check: A* for the chair's body
    (:func:`~s2p2_edge.safety.body_label_path`), or no label."""
    from ..safety import body_label_path

    path, moved, why = body_label_path(safety, goal)
    if path is None:
        reason = "the path fails the safety check" if point.ok else point.reason
        return dataclasses.replace(
            point,
            ok=False,
            path=np.zeros((0, 2)),
            cost=math.inf,
            reason=f"{reason}; {why}",
            code=point.code if not point.ok else Outcome.UNSAFE,
        )
    length = float(np.hypot(*np.diff(path, axis=0).T).sum())
    return PlanResult(
        True,
        path,
        cost=length,
        goal=path[-1].copy(),
        goal_replaced=moved,
        planner="body astar",
        goal_theta=point.goal_theta,
    )


def _passes(safety, path: np.ndarray) -> bool:
    """Whether a planned path, as its 25 nodes, passes the runtime safety check on ``safety``."""
    from ..geometry import projected_to_body
    from ..safety import check_path

    return check_path(safety, projected_to_body(resample_path(path)))[0]


def parse_shard(text: str) -> tuple[int, int]:
    """'i/n' -> (i, n) with 0 <= i < n."""
    try:
        i, n = (int(v) for v in text.split("/"))
    except ValueError:
        raise UsageError(f"--shard takes i/n, e.g. 0/4, got '{text}'") from None
    if not (n >= 1 and 0 <= i < n):
        raise UsageError(f"--shard i/n needs 0 <= i < n, got '{text}'")
    return i, n
