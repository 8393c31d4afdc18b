"""The one local-planner interface: frame + goal -> path, for serve, bench, evaluation and the simulator alike.

``make_path_planner("i3rs.onnx")`` runs an exported E3RS or I3RS model (``"i3rs"``, ``"e3rs"``: the
embedded ones); a name from the registry :data:`FRAME_PLANNERS` runs a classical planner on the frame's
costmap: ``astar`` (or jps, prm, rrtstar) PPG's own pipeline, ``rcm-0.01``, ``rcm-0.1`` A* on the risk-contour map,
``apf`` and ``dwa`` the paper's local baselines, so every comparison goes through the same call, and serve
(:class:`~s2p2_edge.safety.GuardedPlanner`) and the simulator run any of them, under the safety check or
alone. ``PathPlanner.plan(frame, goal, velocity)`` returns a :class:`Plan`: its typed outcome
(:class:`~s2p2_edge.outcomes.Outcome`), the detail a person reads, the path (a
:class:`~s2p2_edge.decode.DecodedPath`, 25 x 3 metres in the body frame), the time each stage took, and, from
a reactive planner (DWA), the velocity it chose. Below this interface two families plan on a costmap, each
with its own result: PPG's searches (:class:`~s2p2_edge.ppg.planners.Planner`, ``PlanResult``: the cells,
the goal it planned to) and the classical local planners (:class:`~s2p2_edge.nav.local.LocalPlanner`,
``LocalPlan``: the command); both carry the same :class:`~s2p2_edge.outcomes.Outcome`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from .decode import DecodedPath, nodes_to_path
from .engine import EngineConfig, InferenceEngine
from .errors import UsageError
from .frame import Frame
from .geometry import Extrinsics, GeometryError, Pose2D, project_body_points
from .model_meta import ModelError
from .outcomes import Outcome
from .ppg.build import CostmapBuild, CostmapConfig, build_costmap
from .ppg.labels import LabelProjector
from .ppg.path import resample_path
from .ppg.pipeline import frame_extrinsics
from .ppg.planners import PLANNERS, make_planner
from .ppg.segmentation import camera_segmentation, segment
from .preprocess import image_tensors
from .registry import Registry


@dataclass
class Plan:
    """One frame's plan: ``path`` (25 nodes, ``path.ok``), why it is what it is (:attr:`outcome`, in a word;
    :attr:`detail`, for a person), the seconds each stage took, the camera mounting it was planned with, and a
    reactive planner's own velocity (``command``, (v m/s, w rad/s) for one control period; None for the rest)."""

    path: DecodedPath
    timings: dict = field(default_factory=dict)  # seconds per stage
    extrinsics: Extrinsics | None = None
    command: tuple[float, float] | None = None

    @property
    def outcome(self) -> Outcome:
        return self.path.code

    @property
    def detail(self) -> str:
        return self.path.reason


#: Costmaps and ground-plane fits run at this image width at most (the paper's 320): a 640 or 1280 wide
#: camera frame would cost 4 to 16 times as much for the same 0.1 m cells.
PROCESSING_WIDTH = 320


def processing_frame(frame: Frame, width: int = PROCESSING_WIDTH) -> Frame:
    """The frame at most ``width`` pixels wide (aspect kept), for costmaps and calibration."""
    if frame.width <= width:
        return frame
    return frame.resized(width, max(1, int(round(frame.height * width / frame.width))))


def frame_costmap(
    frame: Frame, mount: Extrinsics, config: CostmapConfig = CostmapConfig(), seg_net: Path | None = None
) -> CostmapBuild:
    """Algorithm 1 on the frame at processing width, segmented by its own label, else from depth (fused with the
    segmentation network ``seg_net`` when given)."""
    frame = processing_frame(frame)
    seg = segment(frame, camera_segmentation(frame, seg_net), mount)
    return build_costmap(frame, seg.label, mount, config, depth=seg.depth)


def frame_mounting(frame: Frame, fixed: Extrinsics | None = None) -> Extrinsics:
    """The camera mounting to plan with: configured, else the frame's, else fitted to the ground (as PPG does,
    on the frame at processing width)."""
    if fixed is not None:
        return fixed
    return frame.extrinsics if frame.extrinsics is not None else frame_extrinsics(processing_frame(frame))


class PathPlanner:
    """The local-planner interface (see the module docstring); subclasses implement :meth:`plan_mounted`."""

    kind = "planner"
    name = ""
    #: Whether the planner chooses the robot's velocity itself, one control period at a time (DWA): its
    #: ``Plan.command`` is then what to execute, and :meth:`plan` uses the robot's velocity.
    reactive = False

    def __init__(self, extrinsics: Extrinsics | None = None, seg_net: Path | None = None) -> None:
        self.extrinsics = extrinsics
        #: The camera's segmentation network (a segnet model), fused with depth on unlabelled frames, by this
        #: planner's costmap and by the safety check that guards it; None: depth alone.
        self.seg_net = seg_net

    def plan(self, frame: Frame, goal: Pose2D, velocity: tuple[float, float] = (0.0, 0.0)) -> Plan:
        """The plan toward ``goal`` (projected body frame) on ``frame``, for a robot moving at ``velocity`` (v m/s,
        w rad/s; only a reactive planner uses it)."""
        t0 = time.perf_counter()
        try:
            mount = frame_mounting(frame, self.extrinsics)
        except GeometryError as err:
            return Plan(
                DecodedPath.invalid(f"no camera mounting: {err}", Outcome.NO_MOUNTING),
                {"calibration": time.perf_counter() - t0},
            )
        timings = {"calibration": time.perf_counter() - t0}
        path, command = self.plan_moving(frame, goal, mount, timings, velocity)
        return Plan(path, timings, mount, command)

    def plan_mounted(self, frame: Frame, goal: Pose2D, mount: Extrinsics, timings: dict | None = None) -> DecodedPath:
        """The plan for a known camera mounting, from rest; stage times are added to ``timings``."""
        raise NotImplementedError

    def plan_moving(
        self, frame: Frame, goal: Pose2D, mount: Extrinsics, timings: dict, velocity: tuple[float, float]
    ) -> tuple[DecodedPath, tuple[float, float] | None]:
        """:meth:`plan_mounted` for a robot moving at ``velocity``, with the velocity a reactive planner chose;
        a planner that does not choose one plans as from rest."""
        return self.plan_mounted(frame, goal, mount, timings), None


class CostmapPlanner(PathPlanner):
    """A planner on the frame's costmap (Algorithm 1 on the segmentation: the frame's label, else depth);
    subclasses plan on it (:meth:`plan_costmap`), timed as the inference."""

    costmap_config: CostmapConfig = CostmapConfig()

    def plan_mounted(self, frame, goal, mount, timings=None):
        timings = {} if timings is None else timings
        costmap = self.frame_costmap(frame, mount, timings)
        t = time.perf_counter()
        path = self.plan_costmap(costmap, goal)
        timings["inference"] = time.perf_counter() - t
        return path

    def frame_costmap(self, frame: Frame, mount: Extrinsics, timings: dict):
        """The costmap this planner plans on (timed as ``costmap``)."""
        t = time.perf_counter()
        costmap = frame_costmap(frame, mount, self.costmap_config, self.seg_net).costmap
        timings["costmap"] = time.perf_counter() - t
        return costmap

    def plan_costmap(self, costmap, goal: Pose2D) -> DecodedPath:
        raise NotImplementedError


class ClassicalPlanner(CostmapPlanner):
    """PPG's pipeline: segmentation (the frame's label, else depth), Algorithm 1, a grid/sampling planner."""

    kind = "classical"

    def __init__(
        self,
        name: str,
        extrinsics: Extrinsics | None = None,
        costmap: CostmapConfig = CostmapConfig(),
        start_snap_m: float = 3.0,
        seg_net: Path | None = None,
        **options,
    ) -> None:
        super().__init__(extrinsics, seg_net)
        self.name = name
        self.costmap_config = costmap
        self.planner = make_planner(name, max_start_snap_m=start_snap_m, **options)

    def plan_costmap(self, costmap, goal):
        result = self.planner.plan(costmap, (0.0, 0.0), goal)
        if not result.ok:
            return DecodedPath.invalid(f"{self.name}: {result.reason}", result.code)
        return nodes_to_path(resample_path(result.path))


class LearnedPlanner(PathPlanner):
    """An exported E3RS or I3RS model: preprocess as training did, infer, decode to 25 nodes."""

    kind = "learned"

    def __init__(
        self,
        model: str,
        extrinsics: Extrinsics | None = None,
        engine: EngineConfig | None = None,
        depth_tolerance: float = 0.1,
        seg_net: Path | None = None,
    ) -> None:
        super().__init__(extrinsics, seg_net)
        self.engine = InferenceEngine(model, engine)
        if not self.engine.meta.plans:
            raise ModelError(
                f"{model} is a {self.engine.meta.kind} model (it segments, it does not plan); give it "
                "as --seg-model, and an E3RS or I3RS model as --model"
            )
        self.name = f"{self.engine.meta.kind}:{model}"
        self.depth_tolerance = depth_tolerance
        self._projectors: dict = {}

    def preprocess(self, frame: Frame, goal: Pose2D, mount: Extrinsics) -> tuple[Frame, dict]:
        meta = self.engine.meta
        small = frame.resized(meta.input_width, meta.input_height)
        feeds = {name: tensor[None] for name, tensor in image_tensors(meta.inputs, small, mount).items()}
        if "goal" in meta.inputs:
            feeds["goal"] = np.array([[goal.x, goal.y, goal.theta]], dtype=np.float32)
        if "goal_mask" in meta.inputs:
            feeds["goal_mask"] = (
                self._projector(small, mount).goal_label(goal, small.depth)[None, None].astype(np.float32)
            )
        return small, feeds

    def _projector(self, small: Frame, mount: Extrinsics) -> LabelProjector:
        key = (small.intrinsics, mount)
        if key not in self._projectors:  # PPG's own label code draws the goal label, as in training
            self._projectors = {key: LabelProjector(small.intrinsics, mount)}
        return self._projectors[key]

    def plan_mounted(self, frame, goal, mount, timings=None):
        timings = {} if timings is None else timings
        t = time.perf_counter()
        small, feeds = self.preprocess(frame, goal, mount)
        timings["preprocess"] = time.perf_counter() - t
        t = time.perf_counter()
        out = self.engine.run(feeds)[0]
        timings["inference"] = time.perf_counter() - t
        t = time.perf_counter()
        path = self.decode(out, small, mount, goal)
        timings["decode"] = time.perf_counter() - t
        return path

    def decode(self, output: np.ndarray, small: Frame, mount: Extrinsics, goal: Pose2D) -> DecodedPath:
        """One sample's network output -> 25 checked points (``small``: the resized frame), as the model's kind
        decodes it (:class:`~s2p2_edge.model_meta.ModelKind`)."""
        spec = self.engine.meta.spec
        # a ModelKind that plans is assumed to set decode (not enforced: one without fails here, as before)
        path = spec.decode(output, small, mount, goal)  # type: ignore[misc]
        return self._check_against_depth(path, small, mount) if spec.depth_checked else path

    def _check_against_depth(self, path: DecodedPath, small: Frame, mount: Extrinsics) -> DecodedPath:
        """I3RS nodes sit on the ground plane; where the camera sees a surface clearly nearer than the
        ground at a node, the node lies on (or behind) an obstacle and the path is invalid."""
        if not path.ok:
            return path
        u, v, z = project_body_points(path.points, mount, small.intrinsics)
        inside = np.isfinite(u) & (u >= 0) & (u <= small.width - 1) & (v >= 0) & (v <= small.height - 1)
        d = np.zeros(len(u))
        d[inside] = small.depth[np.rint(v[inside]).astype(int), np.rint(u[inside]).astype(int)]
        blocked = inside & (d > 0) & (d < z * (1.0 - self.depth_tolerance))
        if blocked.any():
            k = int(np.flatnonzero(blocked)[0])
            return DecodedPath(
                path.points,
                False,
                f"node {k + 1} lies behind a nearer surface ({d[k]:.2f} m seen, ground at {z[k]:.2f} m)",
                Outcome.UNSAFE,
            )
        return path


class LocalCostmapPlanner(CostmapPlanner):
    """A local planner of the map framework (APF, DWA: :mod:`s2p2_edge.nav`) on the frame's costmap, its path
    resampled to 25 nodes. DWA is reactive: with the robot's velocity (the simulator's) it chooses the next
    command, which ``Plan.command`` carries. serve does not estimate the chair's velocity, so there DWA plans
    from rest on every frame: its path is the horizon's arc of the command it would choose from standstill
    (0.16 m at its defaults), a short path the check can judge, not a long one to track."""

    kind = "local"

    def __init__(
        self,
        name: str,
        local_planner,
        extrinsics: Extrinsics | None = None,
        costmap: CostmapConfig = CostmapConfig(),
        seg_net: Path | None = None,
    ) -> None:
        super().__init__(extrinsics, seg_net)
        self.name, self.local, self.costmap_config = name, local_planner, costmap
        self.reactive = bool(local_planner.gives_command)

    def plan_costmap(self, costmap, goal):
        return self._path(self.local.plan(costmap, goal))

    def plan_moving(self, frame, goal, mount, timings, velocity):
        costmap = self.frame_costmap(frame, mount, timings)
        t = time.perf_counter()
        result = self.local.plan(costmap, goal, velocity)
        timings["inference"] = time.perf_counter() - t
        return self._path(result), result.command

    def _path(self, result) -> DecodedPath:
        if not result.ok:
            return DecodedPath.invalid(f"{self.name}: {result.reason}", result.code)
        if len(result.path) < 2 or np.hypot(*result.path[-1]) < 1e-3:  # 'at goal': nowhere to go
            return DecodedPath.invalid(f"{self.name}: {result.reason or 'no motion'}", Outcome.NO_PATH)
        return nodes_to_path(resample_path(result.path))


class RCMPlanner(ClassicalPlanner):
    """PPG's A* on the risk-contour map (:mod:`s2p2_edge.ppg.rcm`, the paper's RCM baseline) built from the same
    points as the frame's costmap: free where the footprint lies in known space and the risk is within
    ``delta``. It plans as :class:`ClassicalPlanner`'s A* does; only its costmap differs."""

    def __init__(
        self,
        delta: float,
        extrinsics: Extrinsics | None = None,
        start_snap_m: float = 3.0,
        seg_net: Path | None = None,
        **options,
    ) -> None:
        from .ppg.rcm import RCMConfig

        if not 0.0 < delta < 1.0:
            raise UsageError(f"the RCM risk bound must lie in (0, 1), got {delta}")
        super().__init__("astar", extrinsics, start_snap_m=start_snap_m, seg_net=seg_net, **options)
        self.name, self.rcm = f"rcm-{delta:g}", RCMConfig(delta=delta)

    def frame_costmap(self, frame, mount, timings):
        from .ppg.rcm import rcm_costmap

        t = time.perf_counter()
        built = frame_costmap(frame, mount, self.costmap_config, self.seg_net)
        costmap = rcm_costmap(built.costmap.grid, built.free_raw, built.occupied_raw, built.obstacle_counts, self.rcm)
        timings["costmap"] = time.perf_counter() - t
        return costmap


@dataclass(frozen=True)
class PlannerSpec:
    """A named frame planner: ``build(extrinsics, seg_net, **options)`` makes it. ``searches``: it is one of PPG's
    searches on a costmap, which take ``start_snap_m`` and ``reachable_goal`` (the simulator's local planners go
    to the reachable cell nearest the goal when the goal's free area is cut off, as a navigation stack's would)."""

    name: str
    build: Callable[..., PathPlanner]
    searches: bool = False


#: The frame planners by name (``--model NAME`` in serve, bench, eval and doctor; ``serve --planner``; sim and
#: eval-paper's ``--planner``); a learned model is given as its file (or an embedded model's name) instead.
FRAME_PLANNERS: Registry[PlannerSpec] = Registry("planner", PlannerSpec, lambda p: p.name, "s2p2_edge.planners")


def _classical(name: str):
    return lambda extrinsics=None, seg_net=None, **options: ClassicalPlanner(
        name, extrinsics, seg_net=seg_net, **options
    )


def _rcm(delta: float):
    return lambda extrinsics=None, seg_net=None, **options: RCMPlanner(delta, extrinsics, seg_net=seg_net, **options)


def _local(name: str):
    def build(extrinsics=None, seg_net=None, **options):
        from .nav.apf import APF
        from .nav.dwa import DWA

        local = {"apf": APF, "dwa": DWA}[name](**options)
        return LocalCostmapPlanner(name, local, extrinsics, seg_net=seg_net)

    return build


for _name in PLANNERS:
    FRAME_PLANNERS.register(PlannerSpec(_name, _classical(_name), searches=True))  # PPG's pipeline with it
for _delta in (0.01, 0.1):  # the paper's RCM baseline at its two risk bounds
    FRAME_PLANNERS.register(PlannerSpec(f"rcm-{_delta:g}", _rcm(_delta), searches=True))
for _name in ("apf", "dwa"):  # the paper's local baselines
    FRAME_PLANNERS.register(PlannerSpec(_name, _local(_name)))


def make_path_planner(
    model: str,
    extrinsics: Extrinsics | None = None,
    engine: EngineConfig | None = None,
    seg_net: Path | None = None,
    **options,
) -> PathPlanner:
    """A frame planner by name (:data:`FRAME_PLANNERS`: astar, jps, prm, rrtstar, rcm-0.01, rcm-0.1, apf, dwa) or a
    learned one from an ONNX file (or an embedded model's name); ``seg_net``: the camera's segmentation network
    (checked here: a missing or wrong model fails now, not on a frame)."""
    if seg_net is not None:
        from .ppg.learned_segmentation import load_segnet

        load_segnet(seg_net)
    spec = FRAME_PLANNERS.get(str(model))
    if spec is not None:
        return spec.build(extrinsics, seg_net, **options)
    return LearnedPlanner(model, extrinsics, engine, seg_net=seg_net)
