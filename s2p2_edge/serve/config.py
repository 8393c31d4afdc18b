"""serve's configuration and the bounds every timing of it must lie in."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

from ..engine import EngineConfig
from ..footprint import Footprint
from ..geometry import Extrinsics, Pose2D
from ..goals import check_local_goal
from ..messages import CODECS
from ..nav.maps import OccupancyMap
from ..ppg.build import CostmapConfig
from ..ros2 import Ros2Options
from ..safety import SAFETY_COSTMAP
from ..transport import ZenohOptions

#: The shortest default deadline (seconds). A fixed deadline bounds how far the chair can drive on the
#: last valid path: at a wheelchair's top speed of about 1.5 m/s, 0.25 s is 0.38 m, inside the 0.5 m by
#: which every obstacle is inflated. It is not derived from the pipeline's speed, because a slow
#: pipeline must not buy itself a longer blind drive; a pipeline slower than the deadline is reported.
MIN_DEFAULT_DEADLINE_S = 0.25
#: The range each timing and distance of ServeConfig must lie in (a deadline of an hour, or odometry
#: trusted for a day, would turn the safety net off as surely as infinity).
BOUNDS = {
    "deadline_s": (0.02, 2.0),
    "odom_timeout_s": (0.01, 5.0),
    "range_m": (0.5, 30.0),
    "reach_m": (0.05, 5.0),
    "status_period_s": (0.01, 60.0),
    "max_world_goal_m": (1.0, 10_000.0),
}
#: Odometry stamps within this of the host's clock are taken as on the same clock: the pose's age is then
#: the older of its stamp's and its arrival's. Others (sim time, a clock never set) count by arrival only.
SAME_CLOCK_S = 3600.0
#: Exit codes of :meth:`Server.run` (as the command line documents them).
EXIT_OK, EXIT_FAILED, EXIT_INTERRUPTED = 0, 1, 130
#: The shortest interval between two status notes about rejected messages (a flood must not flood status).
REJECT_NOTE_PERIOD_S = 0.5


@dataclass
class ServeConfig:
    model: str
    robot: str = "wheelchair"
    prefix: str | None = None
    encoding: str = "s2p2-json"
    goal: Pose2D | None = None  # a fixed goal in the projected body frame
    world_goal: Pose2D | None = None  # a fixed goal in the world frame (needs odometry)
    route_map: OccupancyMap | None = None  # the world map for routes (else the straight line)
    global_planner: str = "prm"
    range_m: float = 10.0  # Algorithm 2's r
    reach_m: float = 0.5  # an intermediate / the final goal counts as reached this near
    odom_timeout_s: float = 0.5  # older odometry stops route planning
    mount: Extrinsics | None = None  # the camera's mounting; None: the frame's own, else fitted to the ground
    fallback: str = "astar"  # a PPG planner name, or 'blocked'
    seg_model: Path | None = None  # the camera's segmentation network, fused with depth (None: depth alone)
    deadline_s: float | None = None  # default: 3 frame periods, at least MIN_DEFAULT_DEADLINE_S
    frames: int | None = None
    realtime: bool = False  # drop frames like a live camera (live sources always do)
    status_period_s: float = 1.0
    profile_out: str | None = None  # JSON lines, one per frame, with every stage's time
    ort_profile: str | None = None  # onnxruntime's own per-operator profile (file prefix)
    engine: EngineConfig = field(default_factory=EngineConfig)  # providers, threads, TensorRT FP16
    zenoh: ZenohOptions = field(default_factory=ZenohOptions)
    insecure: bool = False  # the operator allowed plain (non-TLS) endpoints beyond loopback; status says so
    max_world_goal_m: float = 200.0  # world goals farther than this from the robot are refused
    costmap: CostmapConfig = SAFETY_COSTMAP  # what paths are checked against (see s2p2_edge.safety)
    footprint: Footprint = Footprint()  # the chair's body and the tracking contract the check assumes
    ros2: Ros2Options | None = None  # also speak rmw_zenoh (s2p2_edge.ros2), beside the s2p2 topics
    foxglove_port: int | None = None  # a live view for the Foxglove app on 127.0.0.1:PORT (s2p2_edge.live_view)
    record_mcap: str | None = None  # ... and/or the same channels in this MCAP file

    def __post_init__(self) -> None:
        for name, (low, high) in BOUNDS.items():
            value = getattr(self, name)
            if value is None and name == "deadline_s":
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not low <= value <= high:
                raise ValueError(f"{name} must lie in {low:g}..{high:g}, got {value!r}")
        if CODECS.get(self.encoding) is None:
            raise ValueError(f"encoding must be one of {', '.join(CODECS.names())}")
        if self.goal is not None:
            check_local_goal(self.goal, self.costmap.grid)
        if self.insecure and not self.zenoh.insecure:  # one switch: the session allows what the config says
            self.zenoh = replace(self.zenoh, insecure=True)

    @classmethod
    def from_options(cls, values) -> "ServeConfig":
        """The configuration of serve's option values (:data:`s2p2_edge.serve.options.SERVE_OPTIONS`, by target
        name: a TOML file's, the command line's); a one-line UsageError naming the option for a value serve
        refuses."""
        from .options import serve_config

        return serve_config(values)

    @classmethod
    def from_toml(cls, path, overrides=None) -> "ServeConfig":
        """The configuration a serve TOML file (``s2p2-edge serve --config FILE``, deploy/config/serve.toml)
        gives, with ``overrides`` (option values by target name) on top."""
        from .options import SERVE_OPTIONS

        return cls.from_options(SERVE_OPTIONS.resolve(path, overrides))

    def deadline_for(self, period_s: float) -> float:
        """Seconds without a valid path before a stop, and the oldest a frame may be to be planned on, for a
        source of this frame period: ``deadline_s``, else 3 periods and at least MIN_DEFAULT_DEADLINE_S."""
        if self.deadline_s is not None:
            return self.deadline_s
        return max(3.0 * period_s, MIN_DEFAULT_DEADLINE_S)
