"""``s2p2-edge serve``: plan on every frame and publish paths over zenoh; ``s2p2-edge echo`` listens."""

from __future__ import annotations

import math
import os
import sys
import threading
import time
from pathlib import Path

from ..planner import FRAME_PLANNERS
from ..weights import DEFAULT_MODEL
from ..bench import parse_providers
from ..engine import EngineConfig
from ..errors import UsageError
from ..footprint import Footprint
from ..geometry import Extrinsics
from ..goals import MIN_GOAL_DISTANCE_M, GoalError, check_local_goal, planning_window
from ..messages import CODECS, MessageError, codec_for
from ..nav.maps import load_map
from ..safety import SAFETY_COSTMAP
from ..ros2 import ADMIN_SPACE, ROUTER_ENDPOINT, RosPathCheck, Ros2Options
from ..serve import BOUNDS, ServeConfig, Server, install_signal_handlers, parse_goal_arg
from ..transport import DEFAULT_LEASE_MS, DEFAULT_PEER_LISTEN, NAME_RULE, Topics, ZenohOptions, open_session
from . import raise_if_interrupted
from .common import (add_seg_model_argument, add_source_arguments, bounded_float, check_output_file, port_number,
                     positive_float, positive_int, seg_model_path, source_from_args)
from .config_file import add_config_argument



def _span(name: str) -> str:
    low, high = BOUNDS[name]
    return f"{low:g}..{high:g}"


def _zenoh_arguments(p) -> None:
    g = p.add_argument_group(
        "zenoh", f"Secure by default: a peer listens on loopback only ({DEFAULT_PEER_LISTEN[0]}) unless --listen or "
                 "--zenoh-config says otherwise, and listen or connect endpoints beyond loopback (0.0.0.0, [::], "
                 "a host name, a LAN address) must be tls/ or quic/ (certificates in --zenoh-config, see "
                 "deploy/zenoh/planner-tls.json5), else serve refuses to start without --insecure. The link "
                 f"lease is {DEFAULT_LEASE_MS} ms: a hung planner's liveliness token goes within about a second.")
    g.add_argument("--robot", default="wheelchair",
                   help=f"topics live under s2p2/ROBOT/; ROBOT is {NAME_RULE} only (default: %(default)s)")
    g.add_argument("--prefix", help="another topic prefix instead of s2p2/ROBOT: names of "
                                    f"{NAME_RULE} joined by single '/', e.g. fleet/chair-7 (no wildcards)")
    g.add_argument("--mode", choices=["peer", "client"],
                   help="default: the --zenoh-config file's mode, else peer (a file's mode is kept unless this says "
                        "otherwise)")
    g.add_argument("--connect", action="append", default=[],
                   help="endpoint to connect to, e.g. tcp/127.0.0.1:7447 or tls/192.168.10.2:7447")
    g.add_argument("--listen", action="append", default=[],
                   help=f"endpoint to listen on, e.g. tcp/127.0.0.1:7447 or tls/192.168.10.1:7447 (default for a "
                        f"peer: {DEFAULT_PEER_LISTEN[0]}, or the --zenoh-config file's)")
    g.add_argument("--multicast-scouting", action="store_true",
                   help="find peers by multicast (off by default; needs --insecure: it connects to any peer found)")
    g.add_argument("--zenoh-config", type=Path, help="a zenoh JSON5 config file, passed through as is (its "
                                                     "listen and connect endpoints are checked as well)")
    g.add_argument("--insecure", action="store_true",
                   help="allow plain (non-TLS) endpoints beyond loopback and multicast scouting: any host that "
                        "reaches them can set goals and publish paths")


def _ros2_arguments(p, echo: bool = False) -> None:
    g = p.add_argument_group(
        "ROS 2 (rmw_zenoh)", "Also speak ROS 2's own zenoh middleware, beside the s2p2 topics: "
        + ("read nav_msgs/Path from a planner's ROS 2 path topic, as a ROS node would (attachment and graph "
           "checked)" if echo else
           "publish nav_msgs/Path and diagnostic_msgs/DiagnosticArray, take geometry_msgs/PoseStamped goals (RViz's "
           "2D Goal Pose) and nav_msgs/Odometry, with rmw_zenoh's keys, attachments and graph tokens")
        + f"; connects to the rmw_zenohd router on {ROUTER_ENDPOINT} unless --connect says otherwise "
          "(docs/messages.md).")
    g.add_argument("--ros2", action="store_true", help="turn the ROS 2 profile on")
    g.add_argument("--ros-domain-id", type=int, help="0..232 (default: $ROS_DOMAIN_ID, else 0)")
    g.add_argument("--ros-path-topic", default=Ros2Options.path_topic, help="default: %(default)s")
    if echo:
        return
    g.add_argument("--ros-node", default=Ros2Options.node, help="the node's name in the graph (default: %(default)s)")
    g.add_argument("--ros-goal-topic", default=Ros2Options.goal_topic, help="default: %(default)s (RViz's)")
    g.add_argument("--ros-odom-topic", default=Ros2Options.odom_topic, help="default: %(default)s")
    g.add_argument("--ros-status-topic", default=Ros2Options.status_topic, help="default: %(default)s")


def _domain_id(args) -> int:
    if args.ros_domain_id is not None:
        return args.ros_domain_id
    text = os.environ.get("ROS_DOMAIN_ID", "").strip()
    if not text:
        return 0
    if not text.isdigit():
        raise UsageError(f"ROS_DOMAIN_ID={text!r} is not a domain id (0..232); set it right or give --ros-domain-id")
    return int(text)


def _ros2(args) -> Ros2Options | None:
    if not args.ros2:
        return None
    return Ros2Options(domain_id=_domain_id(args), node=getattr(args, "ros_node", Ros2Options.node),
                       path_topic=args.ros_path_topic,
                       goal_topic=getattr(args, "ros_goal_topic", Ros2Options.goal_topic),
                       odom_topic=getattr(args, "ros_odom_topic", Ros2Options.odom_topic),
                       status_topic=getattr(args, "ros_status_topic", Ros2Options.status_topic))


def _zenoh(args) -> ZenohOptions:
    """The zenoh options of ``args``; a UsageError naming the endpoints that are not secure (without
    --insecure), or for an unreadable --zenoh-config. With --ros2 and nothing to connect to, the rmw_zenohd
    router on this host."""
    connect = args.connect
    if getattr(args, "ros2", False) and not connect and args.zenoh_config is None:
        connect = [ROUTER_ENDPOINT]
    options = ZenohOptions(mode=args.mode, connect=connect, listen=args.listen,
                           multicast_scouting=args.multicast_scouting, config_file=args.zenoh_config,
                           insecure=args.insecure)
    options.check_secure()
    return options


def add_parser(sub):
    p = sub.add_parser("serve", help="plan a path on every frame and publish it over zenoh",
                       description="Source -> plan -> safety check -> publish, for every frame.")
    p.add_argument("--model", "--planner", dest="model", default=DEFAULT_MODEL,
                   help="the local planner: an exported .onnx, an embedded model (i3rs, e3rs) or a planner on the "
                        f"frame's costmap ({', '.join(FRAME_PLANNERS.names())}); every path it gives is checked "
                        "(default: the embedded I3RS)")
    add_source_arguments(p, frames_default=None)
    p.add_argument("--goal", help="a fixed goal x,y,theta in the projected body frame, inside the planning window "
                                  f"({planning_window(SAFETY_COSTMAP.grid)}) and at least {MIN_GOAL_DISTANCE_M:g} m "
                                  "away (else: the goal topic)")
    r = p.add_argument_group("routes (world goals; the robot's pose comes on s2p2/ROBOT/odom)")
    r.add_argument("--goal-world", metavar="X,Y,THETA", help="a fixed goal in the world frame, reached through "
                                                             "intermediate goals (Algorithm 2)")
    r.add_argument("--map", type=Path, help="the world map for the global planner: ROS map_server YAML (+ PGM/PNG), "
                                            "or a PNG/PGM with --map-resolution (without: straight-line routes)")
    r.add_argument("--map-resolution", type=float, help="metres per pixel of a bare PNG/PGM map")
    r.add_argument("--map-origin", default="0,0",
                   help="world x,y of a bare map's bottom-left pixel (default: %(default)s)")
    r.add_argument("--global-planner", choices=["prm", "astar", "jps"], default="prm",
                   help="global planner on the map (default: %(default)s, as the paper)")
    r.add_argument("--range", type=bounded_float(*BOUNDS["range_m"]), default=10.0, dest="range_m",
                   help="the camera's range r of Algorithm 2, metres, %s (default: %%(default)s)" % _span("range_m"))
    r.add_argument("--reach", type=bounded_float(*BOUNDS["reach_m"]), default=0.5,
                   help="metres within which a goal counts as reached, %s (default: %%(default)s)" % _span("reach_m"))
    r.add_argument("--odom-timeout", type=bounded_float(*BOUNDS["odom_timeout_s"]), default=0.5,
                   help="seconds after which odometry is stale and paths go out invalid, %s (default: %%(default)s)"
                        % _span("odom_timeout_s"))
    r.add_argument("--max-world-goal", type=bounded_float(*BOUNDS["max_world_goal_m"]), default=200.0, metavar="METRES",
                   help="world goals farther than this from the robot are refused, %s (default: %%(default)s)"
                        % _span("max_world_goal_m"))
    p.add_argument("--mount", metavar="HEIGHT,PITCH[,ROLL]",
                   help="the camera's mounting: height above the ground in metres, pitch down and roll in degrees "
                        "(default: the source's own, else fitted to the ground in every frame)")
    p.add_argument("--encoding", choices=CODECS.names(), default="s2p2-json",
                   help="path encoding (default: %(default)s)")
    p.add_argument("--fallback", default="astar", help="when a learned path fails the safety check: a PPG planner "
                                                       "or 'blocked' (default: %(default)s)")
    add_seg_model_argument(p)
    p.add_argument("--footprint", metavar="LENGTH,WIDTH[,MARGIN]", default="1.0,0.5,0.05",
                   help="the wheelchair's rectangle centred on its turning point and the tracking margin the "
                        "controller keeps, in metres; every path is checked for it (default: %(default)s)")
    p.add_argument("--deadline", type=bounded_float(*BOUNDS["deadline_s"]),
                   help="seconds without a valid path before a stop is published, and the oldest a frame may be to "
                        "be planned on, %s (default: 3 frame periods, at least 0.25)" % _span("deadline_s"))
    p.add_argument("--provider", default="tensorrt,cuda,cpu",
                   help="execution providers in order of preference, comma-separated (default: %(default)s)")
    p.add_argument("--threads", type=positive_int, help="intra-op threads for the CPU provider")
    p.add_argument("--ort-spin", action="store_true",
                   help="let onnxruntime's CPU threads spin-wait between runs (its own default; off, they sleep and "
                        "leave the cores to the rest of the pipeline)")
    p.add_argument("--no-trt-fp16", action="store_true", help="TensorRT in FP32 (default: FP16 where the GPU has it)")
    p.add_argument("--profile-out", help="write every frame's stage times as JSON lines to this file")
    p.add_argument("--ort-profile", metavar="PREFIX", help="onnxruntime's per-operator profile, written at exit")
    v = p.add_argument_group("live view (needs foxglove-sdk: pip install 's2p2-edge[viz]')",
                             "The camera image with the path drawn, the path as CDR nav_msgs/Path and as poses, the "
                             "safety costmap and every stage's latency, for the Foxglove app; drawn on a worker "
                             "thread that drops frames rather than slow the planner.")
    v.add_argument("--foxglove", nargs="?", const=8765, type=port_number, metavar="PORT",
                   help="serve them on ws://127.0.0.1:PORT (default port 8765; loopback only: from another "
                        "computer, through an SSH tunnel)")
    v.add_argument("--record-mcap", metavar="FILE", help="write them to this MCAP file (it must not exist)")
    _zenoh_arguments(p)
    _ros2_arguments(p)
    add_config_argument(p)
    return p


def parse_mount(text: str | None) -> Extrinsics | None:
    """``HEIGHT,PITCH[,ROLL]`` (metres, degrees) -> the camera's Extrinsics, or a UsageError."""
    if text is None:
        return None
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        values = []
    if len(values) not in (2, 3) or not all(math.isfinite(v) for v in values) or not 0.05 <= values[0] <= 3.0:
        raise UsageError(f"--mount takes HEIGHT,PITCH[,ROLL]: metres (0.05..3) and degrees, e.g. 0.5,10; got '{text}'")
    roll = values[2] if len(values) == 3 else 0.0
    return Extrinsics(height=values[0], pitch=math.radians(values[1]), roll=math.radians(roll))


def _route_map(args):
    if args.map is None:
        return None
    try:
        ox, oy = (float(v) for v in args.map_origin.split(","))
    except ValueError:
        raise UsageError(f"--map-origin takes x,y in metres, got '{args.map_origin}'") from None
    return load_map(args.map, resolution=args.map_resolution, origin=(ox, oy))


def run(args) -> int:
    try:
        goal = parse_goal_arg(args.goal) if args.goal is not None else None
        world_goal = parse_goal_arg(args.goal_world, "--goal-world") if args.goal_world is not None else None
    except ValueError as err:
        raise UsageError(str(err)) from None
    if goal is not None and world_goal is not None:
        raise UsageError("give --goal (projected body frame) or --goal-world (world frame), not both")
    if goal is not None:
        try:
            check_local_goal(goal, SAFETY_COSTMAP.grid)  # the grid ServeConfig plans and checks on
        except GoalError as err:
            raise UsageError(f"--goal {args.goal}: {err}") from None
    Topics.for_robot(args.robot, args.prefix)  # a UsageError for a robot name or prefix that is not valid
    ros2 = _ros2(args)  # a UsageError for a domain id or a ROS name that is not valid
    zenoh_options = _zenoh(args)  # a UsageError for endpoints that are not secure, before the model loads
    check_output_file(args.profile_out, "--profile-out")
    check_output_file(args.ort_profile, "--ort-profile", prefix=True)
    check_output_file(args.record_mcap, "--record-mcap")
    if args.record_mcap is not None and Path(args.record_mcap).exists():
        raise UsageError(f"--record-mcap {args.record_mcap} exists; remove it or choose another name")
    route_map, mount = _route_map(args), parse_mount(args.mount)
    engine = EngineConfig(providers=parse_providers(args.provider), threads=args.threads, trt_fp16=not args.no_trt_fp16,
                          spin=args.ort_spin)
    try:
        config = ServeConfig(model=args.model, robot=args.robot, prefix=args.prefix, encoding=args.encoding,
                             goal=goal, world_goal=world_goal, route_map=route_map, mount=mount,
                             global_planner=args.global_planner, engine=engine, range_m=args.range_m,
                             reach_m=args.reach, odom_timeout_s=args.odom_timeout, fallback=args.fallback,
                             deadline_s=args.deadline, frames=args.frames, realtime=args.realtime,
                             profile_out=args.profile_out, ort_profile=args.ort_profile, zenoh=zenoh_options,
                             insecure=args.insecure, max_world_goal_m=args.max_world_goal,
                             footprint=Footprint.parse(args.footprint), seg_model=seg_model_path(args), ros2=ros2,
                             foxglove_port=args.foxglove, record_mcap=args.record_mcap)
    except ValueError as err:  # ServeConfig's own checks; the ones above name the flag first
        raise UsageError(str(err)) from None
    with source_from_args(args) as source:
        server = Server(config, source)
        install_signal_handlers(server)
        raise_if_interrupted()  # a Ctrl-C while the model loaded that a library's `except:` swallowed
        code = server.run()
    failure = server.failure_message()
    if failure is not None:
        print(f"s2p2-edge serve: error: {failure}", file=sys.stderr)
    return code


def add_echo_parser(sub):
    p = sub.add_parser("echo", help="print the paths and status a planner publishes (a reference controller side)",
                       description="Subscribe to a planner's path and status topics and print them; warns when no "
                                   "valid path arrived within --deadline, as a real controller must enforce itself.")
    p.add_argument("--seconds", type=positive_float, default=10.0, help="listen this long (default: %(default)s)")
    p.add_argument("--deadline", type=positive_float, default=0.5,
                   help="seconds without a valid path before STOP is shown (default: %(default)s)")
    _zenoh_arguments(p)
    _ros2_arguments(p, echo=True)
    return p


def _echo_ros2(session, options: Ros2Options, deadline: float, say, last_valid: list) -> list:
    """echo --ros2: nav_msgs/Path on the path topic's rmw_zenoh key, read as an rmw_zenoh subscriber reads it
    (a sample without the attachment is dropped), and checked further: the publisher is in the graph (its
    GID is that of a publisher token of the topic), its sequence numbers run on without gaps. A path counts
    as valid while its header.stamp (the capture time) is younger than ``deadline`` on this host's clock."""
    check = RosPathCheck(options)
    subs = [session.liveliness().declare_subscriber(f"{ADMIN_SPACE}/{options.domain_id}/**", check.on_token,
                                                    history=True)]

    def on_path(sample):
        note, msg, trusted = check.on_sample(sample)
        if msg is None:
            say(f"path: {note}")
            return
        stamp_ns, points = msg
        age_s = (time.time_ns() - stamp_ns) / 1e9
        # a stamp from the future (another clock, a forged message) is no fresher than an old one
        fresh = trusted and len(points) > 0 and 0.0 <= age_s <= deadline
        if fresh:
            last_valid[0] = time.monotonic()
        end = f" -> ({points[-1][0]:.2f}, {points[-1][1]:.2f})" if len(points) else ""
        state = ("VALID" if fresh else "STALE" if trusted and len(points) else "NOT TRUSTED" if len(points)
                 else "stop (no poses)")
        say(f"path {note}: {state}{end} age {age_s * 1e3:.0f} ms".rstrip())

    subs.append(session.declare_subscriber(check.key, on_path))
    return subs


def run_echo(args) -> int:
    topics = Topics.for_robot(args.robot, args.prefix)
    session = open_session(_zenoh(args))
    last_valid = [time.monotonic()]
    closed = threading.Event()  # stdout went away (`echo | head`): stop quietly

    def say(*parts) -> None:
        if closed.is_set():
            return
        try:
            print(*parts, flush=True)
        except BrokenPipeError:
            closed.set()

    def on_path(sample):
        data, encoding = sample.payload.to_bytes(), str(sample.encoding)
        try:
            codec = codec_for(encoding)
            msg = codec.decode(data) if codec is not None and codec.decode is not None else None
        except MessageError as err:
            say(f"path: malformed ({err})")
            return
        if msg is None:
            say(f"path: {len(data)} bytes of {encoding}")
            return
        # As a controller must: a valid path counts only when its frame was younger than the deadline at
        # publication (age_ns; -1: a publisher that did not say, not counted). No clocks are compared.
        age_s = msg.age_ns / 1e9 if msg.age_ns >= 0 else None
        fresh = msg.valid and age_s is not None and age_s <= args.deadline
        if fresh:
            last_valid[0] = time.monotonic()
        end = f" -> ({msg.points[-1][0]:.2f}, {msg.points[-1][1]:.2f})" if msg.valid else ""
        age = f" age {age_s * 1e3:.0f} ms" if age_s is not None else " age ?"
        state = "VALID" if fresh else "STALE" if msg.valid else "invalid"
        say(f"path {msg.seq}: {state}{end}{age} {msg.reason}".rstrip())

    if args.ros2:
        subs = _echo_ros2(session, _ros2(args), args.deadline, say, last_valid)
    else:
        subs = [session.declare_subscriber(topics.path, on_path),
                session.declare_subscriber(topics.status,
                                           lambda s: say("status", s.payload.to_bytes().decode(errors="replace")))]
    end = time.monotonic() + args.seconds
    stopped = False
    while time.monotonic() < end and not closed.is_set():
        time.sleep(0.05)
        late = time.monotonic() - last_valid[0] > args.deadline
        if late and not stopped:
            say(f"STOP: no valid path for {args.deadline} s")
        stopped = late
    for s in subs:
        s.undeclare()
    session.close()
    if closed.is_set():  # no "Exception ignored ... BrokenPipeError" when Python flushes stdout at exit
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    return 0
