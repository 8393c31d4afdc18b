"""serve's options, one typed table (:mod:`s2p2_edge.options`), and the one translation of their values into
a :class:`~.config.ServeConfig`: what ``s2p2-edge serve`` offers on its command line, what its TOML file
(``--config``, ``deploy/config/serve.toml``) may set, and what :meth:`ServeConfig.from_toml` reads."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

from ..calibration import parse_mount
from ..engine import EngineConfig, parse_providers
from ..errors import UsageError
from ..footprint import Footprint
from ..goals import MIN_GOAL_DISTANCE_M, GoalError, check_local_goal, parse_goal_text, planning_window
from ..messages import CODECS
from ..nav.global_planner import KINDS as GLOBAL_PLANNERS
from ..nav.maps import OccupancyMap, load_map
from ..options import FLAG, OPTIONAL, Option, Options, bounded_float, check_output_file, port_number, positive_int
from ..planner import FRAME_PLANNERS
from ..safety import SAFETY_COSTMAP
from ..sources.options import seg_model_option, source_options
from ..session_options import SESSION_GROUPS, ZENOH_OPTIONS, ros2_from, ros2_options, zenoh_from
from ..transport import Topics
from ..weights import DEFAULT_MODEL, existing_model
from .config import BOUNDS, ServeConfig

ROUTES = "routes (world goals; the robot's pose comes on s2p2/ROBOT/odom)"
LIVE_VIEW = "live view (needs foxglove-sdk: pip install 's2p2-edge[viz]')"

#: The --help descriptions of serve's groups.
GROUPS = {
    **SESSION_GROUPS,
    LIVE_VIEW: "The camera image with the path drawn, the path as CDR nav_msgs/Path and as poses, the safety costmap "
    "and every stage's latency, for the Foxglove app; drawn on a worker thread that drops frames rather "
    "than slow the planner.",
}


def _span(name: str) -> str:
    low, high = BOUNDS[name]
    return f"{low:g}..{high:g}"


def _bounded(name: str):
    return bounded_float(*BOUNDS[name])


SERVE_OPTIONS = Options(
    [
        Option(
            "model",
            "the local planner: an exported .onnx, an embedded model (i3rs, e3rs) or a planner on the "
            f"frame's costmap ({', '.join(FRAME_PLANNERS.names())}); every path it gives is checked (default: the "
            "embedded I3RS)",
            default=DEFAULT_MODEL,
            aliases=("--planner",),
        ),
        *source_options(frames_default=None),
        Option(
            "goal",
            "a fixed goal x,y[,theta] in the projected body frame, inside the planning window "
            f"({planning_window(SAFETY_COSTMAP.grid)}) and at least {MIN_GOAL_DISTANCE_M:g} m away (else: the goal "
            "topic)",
        ),
        Option(
            "goal-world",
            "a fixed goal in the world frame, reached through intermediate goals (Algorithm 2)",
            metavar="X,Y[,THETA]",
            group=ROUTES,
        ),
        Option(
            "map",
            "the world map for the global planner: ROS map_server YAML (+ PGM/PNG), or a PNG/PGM with "
            "--map-resolution (without: straight-line routes)",
            Path,
            group=ROUTES,
        ),
        Option("map-resolution", "metres per pixel of a bare PNG/PGM map", float, group=ROUTES),
        Option(
            "map-origin",
            "world x,y of a bare map's bottom-left pixel (default: %(default)s)",
            default="0,0",
            group=ROUTES,
        ),
        Option(
            "global-planner",
            "global planner on the map (default: %(default)s, as the paper)",
            default="prm",
            choices=GLOBAL_PLANNERS,
            group=ROUTES,
        ),
        Option(
            "range",
            f"the camera's range r of Algorithm 2, metres, {_span('range_m')} (default: %(default)s)",
            _bounded("range_m"),
            10.0,
            dest="range_m",
            group=ROUTES,
        ),
        Option(
            "reach",
            f"metres within which a goal counts as reached, {_span('reach_m')} (default: %(default)s)",
            _bounded("reach_m"),
            0.5,
            group=ROUTES,
        ),
        Option(
            "odom-timeout",
            "seconds after which odometry is stale and paths go out invalid, "
            f"{_span('odom_timeout_s')} (default: %(default)s)",
            _bounded("odom_timeout_s"),
            0.5,
            group=ROUTES,
        ),
        Option(
            "max-world-goal",
            "world goals farther than this from the robot are refused, "
            f"{_span('max_world_goal_m')} (default: %(default)s)",
            _bounded("max_world_goal_m"),
            200.0,
            metavar="METRES",
            group=ROUTES,
        ),
        Option(
            "mount",
            "the camera's mounting: height above the ground in metres, pitch down and roll in degrees "
            "(default: the source's own, else fitted to the ground in every frame)",
            metavar="HEIGHT,PITCH[,ROLL]",
        ),
        Option("encoding", "path encoding (default: %(default)s)", default="s2p2-json", choices=CODECS.names),
        Option(
            "fallback",
            "when a learned path fails the safety check: a PPG planner or 'blocked' (default: %(default)s)",
            default="astar",
        ),
        seg_model_option(),
        Option(
            "footprint",
            "the wheelchair's rectangle centred on its turning point and the tracking margin the "
            "controller keeps, in metres; every path is checked for it (default: %(default)s)",
            default="1.0,0.5,0.05",
            metavar="LENGTH,WIDTH[,MARGIN]",
        ),
        Option(
            "deadline",
            "seconds without a valid path before a stop is published, and the oldest a frame may be to be "
            f"planned on, {_span('deadline_s')} (default: 3 frame periods, at least 0.25)",
            _bounded("deadline_s"),
        ),
        Option(
            "provider",
            "execution providers in order of preference, comma-separated (default: %(default)s)",
            default="tensorrt,cuda,cpu",
        ),
        Option("threads", "intra-op threads for the CPU provider", positive_int),
        Option(
            "ort-spin",
            "let onnxruntime's CPU threads spin-wait between runs (its own default; off, they sleep and "
            "leave the cores to the rest of the pipeline)",
            kind=FLAG,
            default=False,
        ),
        Option("no-trt-fp16", "TensorRT in FP32 (default: FP16 where the GPU has it)", kind=FLAG, default=False),
        Option("profile-out", "write every frame's stage times as JSON lines to this file"),
        Option("ort-profile", "onnxruntime's per-operator profile, written at exit", metavar="PREFIX"),
        Option(
            "foxglove",
            "serve them on ws://127.0.0.1:PORT (default port 8765; loopback only: from another computer, "
            "through an SSH tunnel)",
            port_number,
            kind=OPTIONAL,
            const=8765,
            metavar="PORT",
            group=LIVE_VIEW,
        ),
        Option("record-mcap", "write them to this MCAP file (it must not exist)", metavar="FILE", group=LIVE_VIEW),
        *ZENOH_OPTIONS,
        *ros2_options(),
    ]
)


def _route_map(values: Mapping[str, Any]) -> OccupancyMap | None:
    if values.get("map") is None:
        return None
    try:
        ox, oy = (float(v) for v in str(values["map_origin"]).split(","))
    except ValueError:
        raise UsageError(f"--map-origin takes x,y in metres, got '{values['map_origin']}'") from None
    return load_map(values["map"], resolution=values.get("map_resolution"), origin=(ox, oy))


def serve_config(values: Mapping[str, Any]) -> ServeConfig:
    """The :class:`ServeConfig` of :data:`SERVE_OPTIONS`' values (by target name, as
    :meth:`~s2p2_edge.options.Options.resolve` gives them); a one-line UsageError naming the option for
    anything serve would refuse, checked before any model loads."""
    try:
        goal = parse_goal_text(values["goal"]) if values.get("goal") is not None else None
        world_goal = (
            parse_goal_text(values["goal_world"], "--goal-world") if values.get("goal_world") is not None else None
        )
    except GoalError as err:
        raise UsageError(str(err)) from None
    if goal is not None and world_goal is not None:
        raise UsageError("give --goal (projected body frame) or --goal-world (world frame), not both")
    if goal is not None:
        try:
            check_local_goal(goal, SAFETY_COSTMAP.grid)  # the grid ServeConfig plans and checks on
        except GoalError as err:
            raise UsageError(f"--goal {values['goal']}: {err}") from None
    Topics.for_robot(values["robot"], values.get("prefix"))  # a UsageError for a robot name or prefix not valid
    ros2 = ros2_from(values)  # a UsageError for a domain id or a ROS name that is not valid
    zenoh = zenoh_from(values)  # a UsageError for endpoints that are not secure, before the model loads
    check_output_file(values.get("profile_out"), "--profile-out")
    check_output_file(values.get("ort_profile"), "--ort-profile", prefix=True)
    check_output_file(values.get("record_mcap"), "--record-mcap")
    if values.get("record_mcap") is not None and Path(values["record_mcap"]).exists():
        raise UsageError(f"--record-mcap {values['record_mcap']} exists; remove it or choose another name")
    try:
        mount = parse_mount(values["mount"]) if values.get("mount") is not None else None
        providers = parse_providers(values["provider"])
        footprint = Footprint.parse(values["footprint"])
    except ValueError as err:
        raise UsageError(str(err)) from None
    engine = EngineConfig(
        providers=providers,
        threads=values.get("threads"),
        trt_fp16=not values.get("no_trt_fp16"),
        spin=bool(values.get("ort_spin")),
    )
    try:
        return ServeConfig(
            model=values["model"],
            robot=values["robot"],
            prefix=values.get("prefix"),
            encoding=values["encoding"],
            goal=goal,
            world_goal=world_goal,
            route_map=_route_map(values),
            mount=mount,
            global_planner=values["global_planner"],
            engine=engine,
            range_m=values["range_m"],
            reach_m=values["reach"],
            odom_timeout_s=values["odom_timeout"],
            fallback=values["fallback"],
            deadline_s=values.get("deadline"),
            frames=values.get("frames"),
            realtime=bool(values.get("realtime")),
            profile_out=values.get("profile_out"),
            ort_profile=values.get("ort_profile"),
            zenoh=zenoh,
            insecure=bool(values.get("insecure")),
            max_world_goal_m=values["max_world_goal"],
            footprint=footprint,
            seg_model=existing_model(values.get("seg_model"), "--seg-model"),
            ros2=ros2,
            foxglove_port=values.get("foxglove"),
            record_mcap=values.get("record_mcap"),
        )
    except ValueError as err:  # ServeConfig's own checks; the ones above name the option first
        raise UsageError(str(err)) from None
