"""serve: source -> plan -> safety check -> publish, for every frame, over zenoh.

What a controller can rely on:

* A path message is published for every planned frame, in order, with ``valid`` true only when the
  path passed the safety check against **that frame** (:mod:`s2p2_edge.safety`): from the robot
  through all 25 nodes it stays on the planning grid in front of the robot (never off the grid or
  behind it), out of every cell the frame's depth shows occupied (PPG's Algorithm 1, obstacles
  inflated by the robot's radius), and, with the robot's whole footprint, on ground the camera saw
  free in that frame; the only exception is the blind zone just ahead of the robot, below the
  image's lower edge (at most 2 m deep). A learned path that fails it is replaced by the fallback
  (``--fallback astar``: A* on the check's own traversable cells, toward the goal or, when the goal
  lies in unseen ground, to the nearest seen ground the robot can reach; itself checked) or
  published invalid (``--fallback blocked``).
* Every path message carries ``age_ns``, the age of its frame when it was published. A frame older
  than the deadline (a frozen or stalled process) is never planned on as valid: its path goes out
  invalid ('frame too old').
* If no valid path has gone out for ``deadline`` seconds (3 frame periods, at least 0.25 s, by
  default), an explicitly invalid path (a stop) is published, and again every deadline until valid
  paths resume. The deadline is fixed, not derived from the pipeline's speed: it bounds how far the
  chair drives on its last valid path (see :data:`MIN_DEFAULT_DEADLINE_S`); status reports
  ``pipeline_slower_than_deadline`` when the end-to-end p99 exceeds it.
* Without a goal, status says 'no goal' and no path is published. Goals outside the planning window
  (the costmap's grid, not at the robot) are refused at the command line and on the goal topic, and
  world goals farther than ``max_world_goal_m`` from the robot; every rejected goal or odometry
  message is counted by reason on status (``rejected``), with at most one note per topic every 0.5 s,
  and none can stop goal handling.
* World goals (``"frame": "world"`` or ``--goal-world``) need the robot's pose on the ``odom`` topic.
  Serve plans a route (on ``--map`` with the global planner, else the straight line), cuts it into
  intermediate goals in the camera's view (Algorithm 2), plans locally toward the current one in
  the projected body frame, switches to the next when it is reached and reports progress in status.
  When odometry is older than ``odom_timeout_s`` every frame's path goes out invalid ('odometry
  stale'), and so does every frame's while the route is planned on its own thread ('planning the
  route') or while its current goal lies behind the robot ('turn toward it'); a route that cannot be
  planned (bounded in time and memory) is reported in status ('route failed: ...', ``route.failed``
  the outcome's code) and the goal dropped; reaching the final goal publishes one invalid path with
  the reason 'goal reached' and ends the route.
* A thread that fails (capture, watchdog, the planning loop) makes serve publish a stop, report it on
  status (``failure``) and exit 1, so that systemd restarts it.
* A controller must still enforce its own deadline on the ``path`` topic (a frozen process publishes
  nothing, not even a stop): stop when no valid path arrived within the deadline, when a valid
  path's ``age_ns`` plus its time in transit and since arrival exceeds it, or when the liveliness
  token disappears.
"""

from __future__ import annotations

import json
import logging
import math
import queue
import signal
import threading
import time
from collections import Counter
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from .footprint import Footprint
from .frame import Frame
from .geometry import Extrinsics, GeometryError, Pose2D
from .goals import GoalError, check_local_goal
from .messages import (DIAGNOSTIC_ERROR, DIAGNOSTIC_OK, DIAGNOSTIC_WARN, ODOMETRY, POSE_STAMPED, STOP_SEQ,
                       CODECS, GoalMessage, MessageError, PathMessage, PoseMessage, encode_ros_diagnostics,
                       encode_ros_path, get_codec, parse_goal, parse_odometry)
from .outcomes import Outcome
from .ros2 import QoS, Ros2Node, Ros2Options, topic_key
from .engine import EngineConfig
from .nav.global_planner import GlobalPlanner
from .nav.maps import OccupancyMap
from .nav.navigator import Navigator, Route, RouteError
from .calibration import MountTracker, mount_values
from .planner import ClassicalPlanner, make_path_planner
from .profiling import FrameProfiler, FrameTimer
from .ppg.build import CostmapConfig
from .memory import GroundMemory
from .safety import SAFETY_COSTMAP, GuardedPlanner
from .sources import END_OF_STREAM, FrameSource, SourceError, SourceUnavailable
from .transport import Topics, ZenohOptions, open_session, sample_bytes

log = logging.getLogger(__name__)

#: The shortest default deadline (seconds). A fixed deadline bounds how far the chair can drive on the
#: last valid path: at a wheelchair's top speed of about 1.5 m/s, 0.25 s is 0.38 m, inside the 0.5 m by
#: which every obstacle is inflated. It is not derived from the pipeline's speed, because a slow
#: pipeline must not buy itself a longer blind drive; a pipeline slower than the deadline is reported.
MIN_DEFAULT_DEADLINE_S = 0.25
#: The range each timing and distance of ServeConfig must lie in (a deadline of an hour, or odometry
#: trusted for a day, would turn the safety net off as surely as infinity).
BOUNDS = {"deadline_s": (0.02, 2.0), "odom_timeout_s": (0.01, 5.0), "range_m": (0.5, 30.0), "reach_m": (0.05, 5.0),
          "status_period_s": (0.01, 60.0), "max_world_goal_m": (1.0, 10_000.0)}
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


@dataclass(frozen=True)
class Arrival:
    """When serve read a frame: wall clock (ns since the epoch) and monotonic (s)."""

    read_ns: int
    read_mono: float
    capture_clock: bool = False  # the frame's timestamp is this host's clock (a live camera, rendered frames)

    def age_s(self, frame: Frame) -> float:
        """How old ``frame`` is now: since it was queued for planning and, when its timestamp is this host's
        clock, since it was captured (a live camera's stale buffer counts from its capture)."""
        age = time.monotonic() - self.read_mono
        if self.capture_clock:
            age = max(age, (time.time_ns() - frame.timestamp_ns) / 1e9)
        return age


class Server:
    def __init__(self, config: ServeConfig, source: FrameSource) -> None:
        self.config, self.source = config, source
        engine = replace(config.engine, profile_prefix=config.ort_profile) if config.ort_profile else config.engine
        self.planner = make_path_planner(config.model, extrinsics=config.mount, engine=engine,
                                         seg_net=config.seg_model)
        self.profiler = FrameProfiler(capacity=1024, jsonl_path=config.profile_out)
        fallback = ClassicalPlanner(config.fallback) if config.fallback != "blocked" else None
        # With odometry on the odom topic, the check remembers what the camera saw (s2p2_edge.memory).
        # Without --mount, the mounting is fitted to the first frame's ground and tracked (s2p2_edge.calibration).
        self.guard = GuardedPlanner(self.planner, fallback, config.costmap, footprint=config.footprint,
                                    memory=GroundMemory(), mounts=MountTracker() if config.mount is None else None)
        self.topics = Topics.for_robot(config.robot, config.prefix)
        self.codec = get_codec(config.encoding)  # how paths are written (messages.CODECS)
        self.ros: Ros2Node | None = None  # the ROS 2 node, once the session is open (config.ros2)
        self.live = None  # the Foxglove live view / MCAP recording (config.foxglove_port, record_mcap)
        self._put_lock = threading.Lock()  # one path at a time on every topic (_put_path)
        self.stop_event = threading.Event()
        self.signal: int | None = None  # the signal that stopped serve (SIGINT -> exit 130)
        self._frames: queue.Queue = queue.Queue(maxsize=1)
        self._lock = threading.RLock()  # guards every field below that more than one thread touches
        self.dropped = 0
        self.capture_error: SourceError | None = None
        self.failure: str | None = None  # a thread that failed: serve stops, exit 1 (systemd restarts it)
        self.published = 0
        self.state = "starting"
        self.last_reason = ""
        self.last_code = ""  # the outcome of the last path message (s2p2_edge.outcomes)
        self.rejected: Counter = Counter()  # rejected messages by topic and reason
        self._last_note: dict[str, float] = {}  # when a rate-limited status note of each kind last went out
        self._goal: Pose2D | None = config.goal
        self._world_goal: Pose2D | None = config.world_goal if config.goal is None else None
        self._route: Route | None = None
        self._route_job: tuple[Pose2D, threading.Thread] | None = None  # the goal being planned for
        self._route_status: dict | None = None
        self._mounting: dict | None = None  # the mounting tracker's stats (None with --mount)
        self._odom: tuple[PoseMessage, float] | None = None  # the latest pose and its arrival (monotonic s)
        self.navigator = Navigator(config.route_map, GlobalPlanner(config.global_planner), config.range_m,
                                   config.reach_m, config.reach_m, max_distance_m=config.max_world_goal_m)
        self._last_valid = time.monotonic()
        self._last_stop = 0.0
        self._period = 1.0 / 30.0

    @property
    def deadline_s(self) -> float:
        """Seconds without a valid path before a stop; also the oldest a frame may be to be planned on."""
        if self.config.deadline_s is not None:
            return self.config.deadline_s
        return max(3.0 * self._period, MIN_DEFAULT_DEADLINE_S)

    # -- zenoh ----------------------------------------------------------------------

    def _open(self) -> None:
        import zenoh

        self.session = open_session(self.config.zenoh)
        self.encoding = zenoh.Encoding(self.codec.encoding)
        self.path_pub = self.session.declare_publisher(
            self.topics.path, encoding=self.encoding, congestion_control=zenoh.CongestionControl.DROP,
            priority=zenoh.Priority.INTERACTIVE_HIGH, express=True)
        self.status_pub = self.session.declare_publisher(
            self.topics.status, encoding=zenoh.Encoding.APPLICATION_JSON.with_schema("s2p2/Status/1"),
            congestion_control=zenoh.CongestionControl.DROP)
        self.goal_sub = self.session.declare_subscriber(self.topics.goal, self._on_goal)
        self.odom_sub = self.session.declare_subscriber(self.topics.odom, self._on_odom)
        self.token = self.session.liveliness().declare_token(self.topics.alive)
        self.ros = self._open_ros2(self.config.ros2) if self.config.ros2 is not None else None

    def _open_ros2(self, options: Ros2Options) -> Ros2Node:
        """The ROS 2 node: the path (keep last 1, as a controller wants only the newest), the diagnostics, and
        goals and odometry whose type the key names (so they are read as CDR of that type, whatever encoding
        the sample carries: rmw_zenoh and zenoh-bridge-ros2dds set none)."""
        node = Ros2Node(self.session, options)
        self.ros_path = node.publisher(options.path_topic, "nav_msgs/msg/Path", QoS(depth=1), express=True)
        self.ros_status = node.publisher(options.status_topic, "diagnostic_msgs/msg/DiagnosticArray", QoS(depth=10))
        cdr = "application/cdr;{}".format
        goal_key = topic_key(options.domain_id, options.goal_topic, POSE_STAMPED)
        odom_key = topic_key(options.domain_id, options.odom_topic, ODOMETRY)
        node.subscriber(options.goal_topic, POSE_STAMPED,
                        lambda sample: self._on_goal(sample, cdr(POSE_STAMPED), goal_key), QoS(depth=5))
        node.subscriber(options.odom_topic, ODOMETRY, lambda sample: self._on_odom(sample, cdr(ODOMETRY), odom_key))
        return node

    def _on_goal(self, sample, encoding: str | None = None, key: str | None = None) -> None:
        """zenoh's callback thread: never raises; every rejection is counted and (rate-limited) reported.
        ``encoding``: what the topic says the payload is (the ROS 2 keys), else the sample's own; ``key``: the
        key the goal must have been put on (default: the goal topic; a wildcard put is refused)."""
        try:
            data = sample_bytes(sample, key or self.topics.goal)
            goal = parse_goal(data, encoding or str(sample.encoding))
            self._accept_goal(goal)
        except (MessageError, GoalError) as err:
            self._reject("goal", str(err))
        except Exception as err:  # noqa: BLE001 - a bug must not silently kill goal handling
            log.exception("goal handling failed")
            self._reject("goal", f"internal error: {type(err).__name__}: {err}")

    def _on_odom(self, sample, encoding: str | None = None, key: str | None = None) -> None:
        try:
            data = sample_bytes(sample, key or self.topics.odom)
            pose = parse_odometry(data, encoding or str(sample.encoding))
        except MessageError as err:
            self._reject("odometry", str(err))
            return
        except Exception as err:  # noqa: BLE001
            log.exception("odometry handling failed")
            self._reject("odometry", f"internal error: {type(err).__name__}: {err}")
            return
        with self._lock:
            self._odom = (pose, time.monotonic())

    def _reject(self, topic: str, why: str) -> None:
        """Counts a rejected message; at most one status note per topic and REJECT_NOTE_PERIOD_S."""
        key = f"{topic}: {why.split(':')[0][:80]}"
        with self._lock:
            self.rejected[key] += 1
            if len(self.rejected) > 64:  # bounded, whatever the reasons
                self.rejected = Counter(dict(self.rejected.most_common(32)))
            due = self._note_due(topic)
        if due:
            self._note(f"{topic} rejected: {why}")

    def _note_due(self, kind: str) -> bool:
        """Whether a status note of this kind may go out now (at most one per REJECT_NOTE_PERIOD_S); the
        caller holds the lock."""
        now = time.monotonic()
        if now - self._last_note.get(kind, -math.inf) < REJECT_NOTE_PERIOD_S:
            return False
        self._last_note[kind] = now
        return True

    def _note(self, note: str) -> None:
        """A status message with ``note`` from a callback or worker thread; a failure to send it is logged,
        never raised into zenoh's or the route's thread."""
        try:
            self._status_now(note)
        except Exception:  # noqa: BLE001 - the status topic is best effort; the path topic carries safety
            log.exception("could not publish status")

    def _accept_goal(self, goal: GoalMessage) -> None:
        if goal.frame == "world":
            robot = self._fresh_odometry()
            if robot is None:
                raise MessageError(f"a world-frame goal needs the robot's pose on {self.topics.odom} "
                                   f"(none newer than {self.config.odom_timeout_s:g} s)")
            distance = math.hypot(goal.x - robot.x, goal.y - robot.y)
            if distance > self.config.max_world_goal_m:
                raise GoalError(f"world goal is {distance:.0f} m from the robot, beyond the limit of "
                                f"{self.config.max_world_goal_m:g} m")
            if distance < self.config.reach_m:
                raise GoalError(f"world goal is {distance:.2f} m from the robot: already reached")
            target = Pose2D(goal.x, goal.y, goal.theta)
            with self._lock:
                same = self._world_goal == target
            if not same:  # a controller re-sending its goal must not restart the route every time
                self._set_goals(None, target)
            self._accepted("world goal accepted" + (" (unchanged)" if same else ""))
            return
        local = Pose2D(goal.x, goal.y, goal.theta)
        check_local_goal(local, self.config.costmap.grid)
        self._set_goals(local, None)
        self._accepted("goal accepted")

    def _accepted(self, note: str) -> None:
        """A status note for an accepted goal, at most one per REJECT_NOTE_PERIOD_S (the goal itself takes
        effect at once)."""
        with self._lock:
            due = self._note_due("accepted")
        if due:
            self._note(note)

    def _set_goals(self, goal_pb: Pose2D | None, goal_world: Pose2D | None) -> None:
        """A new goal replaces the old one and any route to it (a route still being planned is dropped)."""
        with self._lock:
            self._goal, self._world_goal = goal_pb, goal_world
            self._route, self._route_status = None, None  # a route job still running finishes, then is ignored

    def _fresh_odometry(self) -> Pose2D | None:
        """The latest pose if it is younger than ``odom_timeout_s`` by its arrival and, when its stamp is on
        this host's clock (:data:`SAME_CLOCK_S`), by its stamp (relayed or replayed poses are stale)."""
        with self._lock:
            odom = self._odom
        if odom is None:
            return None
        pose, arrived = odom
        age = time.monotonic() - arrived
        if pose.stamp_ns is not None:
            stamp_age = (time.time_ns() - pose.stamp_ns) / 1e9
            if abs(stamp_age) <= SAME_CLOCK_S:
                age = max(age, stamp_age)
        if age > self.config.odom_timeout_s:
            return None
        return Pose2D(pose.x, pose.y, pose.theta)

    def _set_state(self, state: str, reason: str | None = None) -> None:
        with self._lock:
            self.state = state
            if reason is not None:
                self.last_reason = reason

    # -- threads ----------------------------------------------------------------------

    def _thread(self, target, name: str) -> threading.Thread:
        """A daemon thread whose failure stops serve: a stop goes out, status says why, run() returns 1."""
        def run() -> None:
            try:
                target()
            except Exception as err:  # noqa: BLE001 - any failure of a thread is fatal, and said so
                log.exception("the %s thread failed", name)
                self._fail(f"the {name} thread failed: {type(err).__name__}: {err}")
        return threading.Thread(target=run, name=name, daemon=True)

    def _fail(self, why: str) -> None:
        with self._lock:
            if self.failure is None:
                self.failure = why
        self.stop_event.set()
        try:
            self._publish_stop(f"serve failed: {why}", Outcome.INTERNAL)
            self._status_now(f"serve failed: {why}")
        except Exception:  # noqa: BLE001 - the session itself may be what failed
            log.exception("could not publish the stop after a failure")

    def _capture(self) -> None:
        """Reads the source; the newest frame wins (live, --realtime) or every frame waits its turn."""
        drop = self.config.realtime or self.source.live
        pace = self.config.realtime and not self.source.paces_itself
        host_clock = self.source.host_clock
        next_at = time.monotonic()
        count = 0
        try:
            while not self.stop_event.is_set():
                if pace:
                    next_at += self._period
                    self.stop_event.wait(max(0.0, next_at - time.monotonic()))
                try:
                    item = self.source.read()
                except SourceUnavailable as err:  # the source reconnects with its own back-off; status says so
                    self._set_state("camera unavailable", str(err))
                    self.stop_event.wait(0.05)
                    continue
                except SourceError as err:  # a corrupt recording, an undecodable frame: stop serving, say why
                    self.capture_error = err
                    break
                if item is END_OF_STREAM:
                    break
                while not self.stop_event.is_set():
                    try:
                        # Stamped as it enters the queue: a recording's frame that waited for room (every frame
                        # in turn) is as old as its wait for the planner, not as its read.
                        self._frames.put((item, Arrival(time.time_ns(), time.monotonic(), host_clock)),
                                         timeout=0.1 if not drop else 0)
                        break
                    except queue.Full:
                        if drop:
                            try:
                                self._frames.get_nowait()
                                with self._lock:
                                    self.dropped += 1
                            except queue.Empty:
                                pass
                count += 1
                if self.config.frames is not None and count >= self.config.frames:
                    break
        finally:
            self._frames.put(None)  # end of stream, also when this thread fails

    def _watchdog(self) -> None:
        next_status = time.monotonic()
        while not self.stop_event.wait(0.02):
            now = time.monotonic()
            deadline = self.deadline_s
            with self._lock:
                active = self._goal is not None or self._world_goal is not None
                late = now - self._last_valid > deadline and now - self._last_stop > deadline
            if active and late:
                self._publish_stop(f"no valid path for {deadline:.2f} s: stop", Outcome.DEADLINE)
                with self._lock:
                    self._last_stop = now
            if now >= next_status:
                self._status_now()
                next_status = now + self.config.status_period_s

    # -- publishing ----------------------------------------------------------------------

    def _encode(self, msg: PathMessage) -> bytes:
        return self.codec.encode(msg)

    def _put_path(self, msg: PathMessage, payload: bytes) -> None:
        """Every path and stop goes out here (the planning loop, the watchdog): on the s2p2 topic and, with the
        ROS 2 profile, as nav_msgs/Path, in one order on both (one at a time); the live view records it."""
        with self._put_lock:
            self.path_pub.put(payload)
            ros = payload if self.codec.encode is encode_ros_path else None
            if self.ros is not None:
                ros = ros or encode_ros_path(msg)
                self.ros_path.put(ros)
            live = self.live  # (set to None at shutdown, maybe while a late watchdog stop goes out)
            if live is not None:
                live.record_path(msg, ros)

    def _publish(self, msg: PathMessage) -> None:
        msg.publish_ns = time.time_ns()
        self._put_path(msg, self._encode(msg))
        self._count_published(msg)

    def _count_published(self, msg: PathMessage) -> None:
        """What status says of the paths that went out: how many, the last one's code, when the last valid one
        did (the watchdog's deadline counts from it)."""
        with self._lock:
            self.published += 1
            self.last_code = msg.code
            if msg.valid:
                self._last_valid = time.monotonic()

    def _publish_stop(self, reason: str, code: Outcome) -> None:
        with self._lock:
            goal = self._goal.as_array() if self._goal is not None else (0.0, 0.0, 0.0)
        self._set_state("stopped", reason)
        self._publish(PathMessage(seq=STOP_SEQ, capture_ns=time.time_ns(), publish_ns=0,
                                  goal=tuple(map(float, goal)), valid=False, reason=reason,
                                  model=self.planner.name, code=code.value))

    def _status_now(self, note: str | None = None) -> None:
        summary = self.profiler.summary()
        e2e = summary.get("end_to_end", {})
        p99 = e2e.get("p99_ms")
        with self._lock:
            status = {"state": self.state, "note": note or "", "reason": self.last_reason, "code": self.last_code,
                      "published": self.published, "dropped_frames": self.dropped,
                      "rejected": dict(self.rejected), "rejected_total": sum(self.rejected.values()),
                      "failure": self.failure,
                      "mounting": {"source": "fixed", "estimate": mount_values(self.config.mount)}
                      if self.config.mount is not None
                      else {"source": "tracked", **(self._mounting or {"estimate": None, "frames": 0})}}
            route = self._route_status
        deadline = self.deadline_s
        status.update({
            "model": self.planner.name, "provider": getattr(getattr(self.planner, "engine", None), "provider",
                                                            "classical"),
            "insecure": self.config.insecure, "deadline_s": round(deadline, 4),
            "pipeline_slower_than_deadline": bool(p99 is not None and p99 / 1e3 > deadline),
            "latency_ms": {k: e2e.get(f"{k}_ms") for k in ("p50", "p90", "p99", "max")},
            "stages_p50_ms": {name: st["p50_ms"] for name, st in summary.items()},
            "fps": self.profiler.throughput() or 0.0})
        if route is not None:
            status["route"] = route
        self.status_pub.put(json.dumps(status).encode())
        if self.ros is not None:
            self.ros_status.put(self._diagnostics(status))

    #: States in which the chair gets no path to follow: a warning on ROS 2's diagnostics.
    WARN_STATES = ("blocked", "stopped", "stale frame", "no odometry", "camera unavailable", "route failed")

    def _diagnostics(self, status: dict) -> bytes:
        """serve's status as one diagnostic_msgs/DiagnosticStatus: ERROR after a failure, WARN while the chair
        gets no path, else OK; every status field a key-value (JSON for the nested ones)."""
        level = (DIAGNOSTIC_ERROR if status["failure"] else DIAGNOSTIC_WARN if status["state"] in self.WARN_STATES
                 else DIAGNOSTIC_OK)
        message = status["state"] + (f": {status['reason']}" if status["reason"] else "")
        values = {k: v if isinstance(v, str) else json.dumps(v) for k, v in status.items()}
        return encode_ros_diagnostics(time.time_ns(), "s2p2_edge: planner", level, message[:200],
                                      self.config.robot, values)

    # -- the loop ----------------------------------------------------------------------

    def run(self) -> int:
        """Serves until the source ends or a signal arrives: 0, 1 when the camera or a thread failed (said in
        ``capture_error`` / ``failure`` and on status), 130 when stopped by SIGINT."""
        if self.config.foxglove_port is not None or self.config.record_mcap is not None:
            from .live_view import LiveView  # foxglove-sdk is optional: imported only when asked for

            self.live = LiveView(self.config.foxglove_port, self.config.record_mcap)
        try:
            self._open()
        except BaseException:  # no session: the live view must not outlive this call (its server, its file)
            self._close_live()
            raise
        info = self.source.info()
        self._period = 1.0 / (info.fps or 30.0)
        threads = [self._thread(self._capture, "capture"), self._thread(self._watchdog, "watchdog")]
        for t in threads:
            t.start()
        self._set_state("running")
        try:
            while not self.stop_event.is_set():
                t_wait = time.perf_counter()
                try:
                    item = self._frames.get(timeout=0.1)
                except queue.Empty:
                    continue
                if item is None:
                    break
                frame, arrival = item
                self._step(frame, time.perf_counter() - t_wait, arrival)
        except Exception as err:  # noqa: BLE001 - the planning loop itself: stop the chair, say why, exit 1
            log.exception("the planning loop failed")
            self._fail(f"the planning loop failed: {type(err).__name__}: {err}")
        finally:
            self.stop_event.set()
            try:
                self._status_now("shutting down")
            except Exception:  # noqa: BLE001
                log.exception("could not publish the last status")
            for t in threads:
                t.join(timeout=1.0)
            self._close_live()
            if self.ros is not None:
                self.ros.undeclare()
            self.token.undeclare()
            self.session.close()
            self.profiler.close()
            self.guard.close()
            engine = getattr(self.planner, "engine", None)
            report = engine.close() if engine is not None else None
            if report:
                log.info("onnxruntime profile: %s", report)
        if self.failure is not None or self.capture_error is not None:
            return EXIT_FAILED  # the command line says why (failure_message)
        return EXIT_INTERRUPTED if self.signal == signal.SIGINT else EXIT_OK

    def _close_live(self) -> None:
        """Finish the live view (its MCAP file, its server); a failure there is logged, never raised."""
        if self.live is None:
            return
        try:
            self.live.close()
        except Exception:  # noqa: BLE001 - the recording is best effort; shutting down the chair's planner is not
            log.exception("could not close the live view")
        self.live = None

    def failure_message(self) -> str | None:
        """Why :meth:`run` returned 1, in one line (None when it did not)."""
        if self.failure is not None:
            return f"serve failed: {self.failure}"
        if self.capture_error is not None:
            return f"the camera failed: {self.capture_error}"
        return None

    def _step(self, frame: Frame, capture_wait_s: float, arrival: Arrival) -> None:
        with self._lock:
            goal, world_goal = self._goal, self._world_goal
        timer = FrameTimer()
        timer.add("capture_wait", capture_wait_s)
        deadline = self.deadline_s
        age = arrival.age_s(frame)
        if (goal is not None or world_goal is not None) and age > deadline:
            # A frame older than the deadline (a frozen process, a stalled loop, a camera's stale buffer) is
            # not what the camera sees now: never planned on as valid.
            self._set_state("stale frame")
            self._publish_invalid(frame, f"frame too old: {age:.2f} s > deadline {deadline:.2f} s", Outcome.STALE_FRAME,
                                  arrival)
            return
        if world_goal is not None:
            with timer.stage("route"):
                goal = self._route_goal(frame, world_goal, arrival)
            if goal is None:
                return
        if goal is None:
            self._set_state("no goal")
            return
        plan = self.guard.plan(frame, goal, self._fresh_odometry())
        if self.guard.mounts is not None:
            mounting = self.guard.mounts.stats()  # taken here, on the planning thread; read by the watchdog's status
            with self._lock:
                self._mounting = mounting
        for stage, seconds in plan.timings.items():
            timer.add(stage, seconds)
        path, reason = plan.path, plan.reason
        valid = path is not None
        msg = PathMessage(seq=frame.seq, capture_ns=frame.timestamp_ns, publish_ns=0,
                          goal=(goal.x, goal.y, goal.theta), valid=valid, reason=reason, model=self.planner.name,
                          points=path.points.astype(np.float32) if valid else np.zeros((0, 3), np.float32),
                          code=plan.code.value)
        with timer.stage("serialise"):
            payload = self._stamp_and_encode(msg, frame, arrival, deadline)
        with timer.stage("publish"):
            self._put_path(msg, payload)
        self._set_state("planning" if msg.valid else "blocked", msg.reason)
        self._count_published(msg)
        origin = latency_origin(frame.timestamp_ns, arrival.read_ns)
        timer.add("end_to_end", max(0.0, (msg.publish_ns - origin) / 1e9))
        self.profiler.record(timer.durations, seq=frame.seq, valid=msg.valid)
        if self.live is not None:
            self.live.offer(frame, msg, plan.extrinsics, self.guard.last_map,
                            {k: round(v * 1e3, 3) for k, v in timer.durations.items()})

    def _stamp_and_encode(self, msg: PathMessage, frame: Frame, arrival: Arrival, deadline: float) -> bytes:
        """``msg`` with its publication time and frame age, encoded; taken as late as possible, just before the
        put, and a valid path whose frame has grown older than the deadline goes out invalid."""
        age = arrival.age_s(frame)
        if msg.valid and age > deadline:
            msg.valid, msg.points = False, np.zeros((0, 3), np.float32)
            msg.reason = f"frame too old after planning: {age:.2f} s > deadline {deadline:.2f} s"
            msg.code = Outcome.STALE_FRAME.value
        msg.age_ns, msg.publish_ns = int(age * 1e9), time.time_ns()
        return self._encode(msg)

    def _route_goal(self, frame: Frame, world_goal: Pose2D, arrival: Arrival) -> Pose2D | None:
        """This frame's local goal (projected body frame) on the route to ``world_goal``, or None after
        publishing this frame's path as invalid with the reason."""
        robot = self._fresh_odometry()
        if robot is None:
            self._set_state("no odometry")
            self._publish_invalid(frame, f"odometry stale: no pose on {self.topics.odom} newer than "
                                         f"{self.config.odom_timeout_s:g} s", Outcome.NO_ODOMETRY, arrival)
            return None
        with self._lock:
            route, job = self._route, self._route_job
        if route is None:
            if job is None:  # plan on a worker, one at a time: a PRM on a big map takes seconds
                try:
                    mount = self.guard.mounting(frame)
                except GeometryError as err:
                    self._route_failed(world_goal, f"no camera mounting: {err}", "no_mounting")
                    return None
                worker = threading.Thread(target=self._plan_route, args=(robot, world_goal, frame.intrinsics, mount),
                                          name="route", daemon=True)
                with self._lock:
                    self._route_job = (world_goal, worker)
                worker.start()
            self._set_state("planning route")
            self._publish_invalid(frame, "planning the route", Outcome.ROUTE_PLANNING, arrival)
            return None
        state = route.update(robot)
        with self._lock:
            self._route_status = route.progress(state)
        if state.done:
            with self._lock:
                self._world_goal = None
            self._set_state("goal reached")
            self._publish_invalid(frame, "goal reached", Outcome.GOAL_REACHED, arrival)
            self._status_now("goal reached")
            return None
        goal = state.goal_pb
        if goal.x <= 0.0:  # behind or beside the robot: the controller turns toward it first
            self._set_state("turn toward the route")
            self._publish_invalid(frame, f"route's local goal not plannable: ({goal.x:.2f}, {goal.y:.2f}) is "
                                         "behind the robot; turn toward it", Outcome.GOAL_BEHIND, arrival)
            return None
        # A goal ahead but a little beyond the window (Algorithm 2 spaces goals by the camera's range) is
        # planned toward: the planner moves it to the nearest ground it saw, and the check still applies.
        return goal

    def _plan_route(self, robot: Pose2D, world_goal: Pose2D, intrinsics, mount) -> None:
        """The route thread: global path and Algorithm 2; the result counts only if the goal still holds.
        Whatever goes wrong is reported as a failed route, never a silent thread death."""
        try:
            self._plan_route_job(robot, world_goal, intrinsics, mount)
        finally:
            with self._lock:  # the next goal's route may start (the main thread starts it on its next frame)
                if self._route_job is not None and self._route_job[1] is threading.current_thread():
                    self._route_job = None

    def _plan_route_job(self, robot: Pose2D, world_goal: Pose2D, intrinsics, mount) -> None:
        try:
            route = self.navigator.plan(robot, world_goal, intrinsics, mount)
        except RouteError as err:
            self._route_failed(world_goal, str(err), getattr(err, "code", "internal"))
            return
        except Exception as err:  # noqa: BLE001 - a bug or resource error: the goal is dropped, and said so
            log.exception("route planning failed")
            self._route_failed(world_goal, f"internal error: {type(err).__name__}: {err}", "internal")
            return
        with self._lock:
            if self._world_goal != world_goal:  # a new goal arrived meanwhile: the main thread plans for it next
                return
            self._route = route  # from here on only the main thread touches it
        self._note(f"route planned: {len(route.goals)} goals over {route.length_m:.1f} m")

    def _route_failed(self, world_goal: Pose2D, why: str, code: str = "internal") -> None:
        """The goal is dropped and status says why (``route.failed``: the typed outcome's code)."""
        with self._lock:
            if self._world_goal != world_goal:
                return
            self._world_goal = None
            self._route_status = {"done": False, "failed": code, "reason": why}
        self._set_state("route failed", f"route failed: {why}")
        self._note(f"route failed: {why}")

    def _publish_invalid(self, frame: Frame, reason: str, code: Outcome, arrival: Arrival | None = None) -> None:
        """This frame's path message, invalid (the controller stops), with the reason and its code."""
        with self._lock:
            self.last_reason = reason
        age = int(arrival.age_s(frame) * 1e9) if arrival is not None else 0
        self._publish(PathMessage(seq=frame.seq, capture_ns=frame.timestamp_ns, publish_ns=0,
                                  goal=(0.0, 0.0, 0.0), valid=False, reason=reason, model=self.planner.name,
                                  age_ns=age, code=code.value))


def latency_origin(capture_ns: int, read_ns: int, max_age_ns: int = 5_000_000_000) -> int:
    """Where end-to-end latency starts: the frame's capture time when it is on this host's clock (live
    cameras and synthetic frames arrive within milliseconds of it), else the moment the frame was read
    (a recording's timestamps are when it was recorded, minutes or days ago)."""
    return capture_ns if 0 <= read_ns - capture_ns <= max_age_ns else read_ns


def install_signal_handlers(server: Server) -> None:
    def stop(signum, _frame):
        server.signal = signum
        server.stop_event.set()
    signal.signal(signal.SIGINT, stop)
    signal.signal(signal.SIGTERM, stop)


def parse_goal_arg(text: str, flag: str = "--goal") -> Pose2D:
    try:
        x, y, theta = (float(v) for v in text.split(","))
    except ValueError:
        raise ValueError(f"{flag} takes x,y,theta in metres and radians, got '{text}'") from None
    if not all(math.isfinite(v) for v in (x, y, theta)):
        raise ValueError(f"{flag} values must be finite")
    return Pose2D(x, y, theta)
