"""serve: source -> plan -> safety check -> publish, for every frame, over zenoh.

What a controller can rely on:

* A path message is published for every planned frame, in order, with ``valid`` true only when the
  path passed the safety check: every segment, from the robot through all 25 nodes, stays out of the
  cells that the same frame's depth shows occupied (PPG's Algorithm 1, obstacles inflated by the
  robot's radius). A learned path that fails it is replaced by the fallback (``--fallback astar``:
  PPG's planner on that costmap, itself checked) or published invalid (``--fallback blocked``).
* If no valid path has gone out for ``deadline`` seconds (3 frame periods by default), an explicitly
  invalid path (a stop) is published, and again every deadline until valid paths resume.
* Without a goal, status says 'no goal' and no path is published.
* World goals (``"frame": "world"`` or ``--goal-world``) need the robot's pose on the ``odom`` topic.
  Serve plans a route (on ``--map`` with the global planner, else the straight line), cuts it into
  intermediate goals in the camera's view (Algorithm 2), plans locally toward the current one in
  the projected body frame, switches to the next when it is reached and reports progress in status.
  When odometry is older than ``odom_timeout_s`` every frame's path goes out invalid ('odometry
  stale'), and so does every frame's while the route is planned on its own thread ('planning the
  route'); a route that cannot be planned is reported in status ('route failed: ...') and the goal
  dropped; reaching the final goal publishes one invalid path with the reason 'goal reached' and
  ends the route.
* A controller must still enforce its own deadline on the ``path`` topic: a hung planner process can
  keep its liveliness token alive.
"""

from __future__ import annotations

import json
import math
import queue
import signal
import sys
import threading
import time
from dataclasses import dataclass, field, replace

import numpy as np

from .frame import Frame
from .geometry import Extrinsics, GeometryError, Pose2D
from .messages import (STOP_SEQ, GoalMessage, MessageError, PathMessage, PoseMessage, encode_binary, encode_json,
                       encode_ros_path, parse_goal, parse_odometry)
from .engine import EngineConfig
from .nav.global_planner import GlobalPlanner
from .nav.maps import OccupancyMap
from .nav.navigator import Navigator, Route, RouteError
from .planner import ClassicalPlanner, frame_mounting, make_path_planner
from .profiling import FrameProfiler, FrameTimer
from .ppg.build import CostmapConfig
from .safety import SAFETY_COSTMAP, GuardedPlanner
from .sources import END_OF_STREAM, FrameSource, SourceError, SourceUnavailable
from .transport import Topics, ZenohOptions, open_session

ENCODINGS = ("s2p2-json", "s2p2-binary", "ros2")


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
    deadline_s: float | None = None  # default: 3 frame periods
    frames: int | None = None
    realtime: bool = False  # drop frames like a live camera (live sources always do)
    status_period_s: float = 1.0
    profile_out: str | None = None  # JSON lines, one per frame, with every stage's time
    ort_profile: str | None = None  # onnxruntime's own per-operator profile (file prefix)
    engine: EngineConfig = field(default_factory=EngineConfig)  # providers, threads, TensorRT FP16
    zenoh: ZenohOptions = field(default_factory=ZenohOptions)
    costmap: CostmapConfig = SAFETY_COSTMAP  # what paths are checked against (see s2p2_edge.safety)


class Server:
    def __init__(self, config: ServeConfig, source: FrameSource) -> None:
        if config.encoding not in ENCODINGS:
            raise ValueError(f"encoding must be one of {', '.join(ENCODINGS)}")
        self.config, self.source = config, source
        engine = replace(config.engine, profile_prefix=config.ort_profile) if config.ort_profile else config.engine
        self.planner = make_path_planner(config.model, extrinsics=config.mount, engine=engine)
        self.profiler = FrameProfiler(capacity=1024, jsonl_path=config.profile_out)
        fallback = ClassicalPlanner(config.fallback) if config.fallback != "blocked" else None
        self.guard = GuardedPlanner(self.planner, fallback, config.costmap)
        self.topics = Topics.for_robot(config.robot, config.prefix)
        self.stop_event = threading.Event()
        self._frames: queue.Queue = queue.Queue(maxsize=1)
        self.dropped = 0
        self.capture_error: SourceError | None = None
        self.published = 0
        self.state = "starting"
        self.last_reason = ""
        self._goal: Pose2D | None = config.goal
        self._world_goal: Pose2D | None = config.world_goal if config.goal is None else None
        self._route: Route | None = None
        self._route_job: tuple[Pose2D, threading.Thread] | None = None  # the goal being planned for
        self._route_status: dict | None = None
        self._odom: tuple[PoseMessage, float] | None = None  # the latest pose and its arrival (monotonic s)
        self._last_odom_note = -math.inf
        self.navigator = Navigator(config.route_map, GlobalPlanner(config.global_planner), config.range_m,
                                   config.reach_m, config.reach_m)
        self._last_valid = time.monotonic()
        self._last_stop = 0.0
        self._lock = threading.Lock()
        self._period = 1.0 / 30.0

    # -- zenoh ----------------------------------------------------------------------

    def _open(self) -> None:
        import zenoh

        self.session = open_session(self.config.zenoh)
        schema = {"s2p2-json": ("APPLICATION_JSON", "s2p2/Path/1"), "s2p2-binary": ("APPLICATION_OCTET_STREAM",
                  "s2p2/Path/1"), "ros2": ("APPLICATION_CDR", "nav_msgs/msg/Path")}[self.config.encoding]
        self.encoding = getattr(zenoh.Encoding, schema[0]).with_schema(schema[1])
        self.path_pub = self.session.declare_publisher(
            self.topics.path, encoding=self.encoding, congestion_control=zenoh.CongestionControl.DROP,
            priority=zenoh.Priority.INTERACTIVE_HIGH, express=True)
        self.status_pub = self.session.declare_publisher(
            self.topics.status, encoding=zenoh.Encoding.APPLICATION_JSON.with_schema("s2p2/Status/1"),
            congestion_control=zenoh.CongestionControl.DROP)
        self.goal_sub = self.session.declare_subscriber(self.topics.goal, self._on_goal)
        self.odom_sub = self.session.declare_subscriber(self.topics.odom, self._on_odom)
        self.token = self.session.liveliness().declare_token(self.topics.alive)

    def _on_goal(self, sample) -> None:
        try:
            goal = parse_goal(sample.payload.to_bytes(), str(sample.encoding))
            self._accept_goal(goal)
        except MessageError as err:
            self._status_now(f"goal rejected: {err}")

    def _on_odom(self, sample) -> None:
        try:
            pose = parse_odometry(sample.payload.to_bytes(), str(sample.encoding))
        except MessageError as err:
            now = time.monotonic()
            if now - self._last_odom_note > 1.0:  # a broken 50 Hz stream must not flood the status topic
                self._last_odom_note = now
                self._status_now(f"odometry rejected: {err}")
            return
        with self._lock:
            self._odom = (pose, time.monotonic())

    def _accept_goal(self, goal: GoalMessage) -> None:
        grid = self.config.costmap.grid
        if goal.frame == "world":
            if self._fresh_odometry() is None:
                raise MessageError(f"a world-frame goal needs the robot's pose on {self.topics.odom} "
                                   f"(none newer than {self.config.odom_timeout_s:g} s)")
            self._set_goals(None, Pose2D(goal.x, goal.y, goal.theta))
            self._status_now("world goal accepted")
            return
        if not (grid.x_min <= goal.x <= grid.x_max and grid.y_min <= goal.y <= grid.y_max):
            raise MessageError(f"goal ({goal.x:.2f}, {goal.y:.2f}) is outside the planner's range "
                               f"(x {grid.x_min:g}..{grid.x_max:g} m, y {grid.y_min:g}..{grid.y_max:g} m)")
        self._set_goals(Pose2D(goal.x, goal.y, goal.theta), None)
        self._status_now("goal accepted")

    def _set_goals(self, goal_pb: Pose2D | None, goal_world: Pose2D | None) -> None:
        """A new goal replaces the old one and any route to it (a route still being planned is dropped)."""
        with self._lock:
            self._goal, self._world_goal = goal_pb, goal_world
            self._route, self._route_job, self._route_status = None, None, None

    def _fresh_odometry(self) -> Pose2D | None:
        with self._lock:
            odom = self._odom
        if odom is None or time.monotonic() - odom[1] > self.config.odom_timeout_s:
            return None
        return Pose2D(odom[0].x, odom[0].y, odom[0].theta)

    # -- threads ----------------------------------------------------------------------

    def _capture(self) -> None:
        """Reads the source; the newest frame wins (live, --realtime) or every frame waits its turn."""
        drop = self.config.realtime or self.source.kind == "realsense"
        pace = self.config.realtime and self.source.kind in ("synthetic", "dir")  # files pace themselves (SDK)
        next_at = time.monotonic()
        count = 0
        while not self.stop_event.is_set():
            if pace:
                next_at += self._period
                self.stop_event.wait(max(0.0, next_at - time.monotonic()))
            try:
                item = self.source.read()
            except SourceUnavailable as err:  # the source reconnects with its own back-off; status says so
                self.state, self.last_reason = "camera unavailable", str(err)
                self.stop_event.wait(0.05)
                continue
            except SourceError as err:  # a corrupt recording, an undecodable frame: stop serving, say why
                self.capture_error = err
                break
            if item is END_OF_STREAM:
                break
            while not self.stop_event.is_set():
                try:
                    self._frames.put((item, time.time_ns()), timeout=0.1 if not drop else 0)
                    break
                except queue.Full:
                    if drop:
                        try:
                            self._frames.get_nowait()
                            self.dropped += 1
                        except queue.Empty:
                            pass
            count += 1
            if self.config.frames is not None and count >= self.config.frames:
                break
        self._frames.put(None)  # end of stream

    def _watchdog(self) -> None:
        next_status = time.monotonic()
        while not self.stop_event.wait(0.02):
            now = time.monotonic()
            deadline = self.config.deadline_s or 3 * self._period
            active = self._goal is not None or self._world_goal is not None
            if active and now - self._last_valid > deadline and now - self._last_stop > deadline:
                self._publish_stop(f"no valid path for {deadline:.2f} s: stop")
                self._last_stop = now
            if now >= next_status:
                self._status_now()
                next_status = now + self.config.status_period_s

    # -- publishing ----------------------------------------------------------------------

    def _encode(self, msg: PathMessage) -> bytes:
        return {"s2p2-json": encode_json, "s2p2-binary": encode_binary, "ros2": encode_ros_path}[
            self.config.encoding](msg)

    def _publish(self, msg: PathMessage) -> None:
        msg.publish_ns = time.time_ns()
        self.path_pub.put(self._encode(msg))
        self.published += 1

    def _publish_stop(self, reason: str) -> None:
        goal = self._goal.as_array() if self._goal is not None else (0.0, 0.0, 0.0)
        self.state, self.last_reason = "stopped", reason
        self._publish(PathMessage(seq=STOP_SEQ, capture_ns=time.time_ns(), publish_ns=0,
                                  goal=tuple(map(float, goal)), valid=False, reason=reason,
                                  model=self.planner.name))

    def _status_now(self, note: str | None = None) -> None:
        summary = self.profiler.summary()
        e2e = summary.get("end_to_end", {})
        status = {"state": self.state, "note": note or "", "reason": self.last_reason, "published": self.published,
                  "dropped_frames": self.dropped, "model": self.planner.name,
                  "provider": getattr(getattr(self.planner, "engine", None), "provider", "classical"),
                  "latency_ms": {k: e2e.get(f"{k}_ms") for k in ("p50", "p90", "p99", "max")},
                  "stages_p50_ms": {name: st["p50_ms"] for name, st in summary.items()},
                  "fps": self.profiler.throughput() or 0.0}
        if self._route_status is not None:
            status["route"] = self._route_status
        self.status_pub.put(json.dumps(status).encode())

    # -- the loop ----------------------------------------------------------------------

    def run(self) -> int:
        self._open()
        info = self.source.info()
        self._period = 1.0 / (info.fps or 30.0)
        threads = [threading.Thread(target=self._capture, name="capture", daemon=True),
                   threading.Thread(target=self._watchdog, name="watchdog", daemon=True)]
        for t in threads:
            t.start()
        self.state = "running"
        try:
            while not self.stop_event.is_set():
                t_wait = time.perf_counter()
                try:
                    item = self._frames.get(timeout=0.1)
                except queue.Empty:
                    continue
                if item is None:
                    break
                frame, read_ns = item
                self._step(frame, time.perf_counter() - t_wait, read_ns)
        finally:
            self.stop_event.set()
            self._status_now("shutting down")
            for t in threads:
                t.join(timeout=1.0)
            self.token.undeclare()
            self.session.close()
            self.profiler.close()
            self.guard.close()
            engine = getattr(self.planner, "engine", None)
            report = engine.close() if engine is not None else None
            if report:
                print(f"onnxruntime profile: {report}")
        if self.capture_error is not None:
            print(f"s2p2-edge serve: error: the camera failed: {self.capture_error}", file=sys.stderr)
            return 1
        return 0

    def _step(self, frame: Frame, capture_wait_s: float, read_ns: int) -> None:
        with self._lock:
            goal, world_goal = self._goal, self._world_goal
        timer = FrameTimer()
        timer.add("capture_wait", capture_wait_s)
        if world_goal is not None:
            with timer.stage("route"):
                goal = self._route_goal(frame, world_goal)
            if goal is None:
                return
        if goal is None:
            self.state = "no goal"
            return
        plan = self.guard.plan(frame, goal)
        for stage, seconds in plan.timings.items():
            timer.add(stage, seconds)
        path, reason = plan.path, plan.reason
        valid = path is not None
        self.state, self.last_reason = ("planning" if valid else "blocked"), reason
        points = path.points.astype(np.float32) if valid else np.zeros((0, 3), np.float32)
        msg = PathMessage(seq=frame.seq, capture_ns=frame.timestamp_ns, publish_ns=time.time_ns(),
                          goal=(goal.x, goal.y, goal.theta), valid=valid, reason=reason, model=self.planner.name,
                          points=points)
        with timer.stage("serialise"):
            payload = self._encode(msg)
        with timer.stage("publish"):
            self.path_pub.put(payload)
            self.published += 1
        if valid:
            self._last_valid = time.monotonic()
        timer.add("end_to_end", max(0.0, (msg.publish_ns - latency_origin(frame.timestamp_ns, read_ns)) / 1e9))
        self.profiler.record(timer.durations, seq=frame.seq, valid=valid)

    def _route_goal(self, frame: Frame, world_goal: Pose2D) -> Pose2D | None:
        """This frame's local goal (projected body frame) on the route to ``world_goal``, or None after
        publishing this frame's path as invalid with the reason."""
        robot = self._fresh_odometry()
        if robot is None:
            self.state = "no odometry"
            self._publish_invalid(frame, f"odometry stale: no pose on {self.topics.odom} newer than "
                                         f"{self.config.odom_timeout_s:g} s")
            return None
        with self._lock:
            route, job = self._route, self._route_job
        if route is None:
            if job is None or job[0] != world_goal:  # plan on a worker: a PRM on a big map takes seconds
                try:
                    mount = frame_mounting(frame, self.planner.extrinsics)
                except GeometryError as err:
                    self._route_failed(world_goal, f"no camera mounting: {err}")
                    return None
                worker = threading.Thread(target=self._plan_route, args=(robot, world_goal, frame.intrinsics, mount),
                                          name="route", daemon=True)
                with self._lock:
                    self._route_job = (world_goal, worker)
                worker.start()
            self.state = "planning route"
            self._publish_invalid(frame, "planning the route")
            return None
        state = route.update(robot)
        self._route_status = route.progress(state)
        if state.done:
            with self._lock:
                self._world_goal = None
            self.state = "goal reached"
            self._publish_invalid(frame, "goal reached")
            self._status_now("goal reached")
            return None
        return state.goal_pb

    def _plan_route(self, robot: Pose2D, world_goal: Pose2D, intrinsics, mount) -> None:
        """The route thread: global path and Algorithm 2; the result counts only if the goal still holds."""
        try:
            route = self.navigator.plan(robot, world_goal, intrinsics, mount)
        except RouteError as err:
            self._route_failed(world_goal, str(err))
            return
        with self._lock:
            if self._world_goal != world_goal:  # a new goal arrived meanwhile
                return
            self._route = route  # from here on only the main thread touches it
        self._status_now(f"route planned: {len(route.goals)} goals over {route.length_m:.1f} m")

    def _route_failed(self, world_goal: Pose2D, why: str) -> None:
        with self._lock:
            if self._world_goal != world_goal:
                return
            self._world_goal = None
        self.state, self.last_reason = "route failed", f"route failed: {why}"
        self._status_now(f"route failed: {why}")

    def _publish_invalid(self, frame: Frame, reason: str) -> None:
        """This frame's path message, invalid (the controller stops), with the reason."""
        self.last_reason = reason
        self._publish(PathMessage(seq=frame.seq, capture_ns=frame.timestamp_ns, publish_ns=0,
                                  goal=(0.0, 0.0, 0.0), valid=False, reason=reason, model=self.planner.name))


def latency_origin(capture_ns: int, read_ns: int, max_age_ns: int = 5_000_000_000) -> int:
    """Where end-to-end latency starts: the frame's capture time when it is on this host's clock (live
    cameras and synthetic frames arrive within milliseconds of it), else the moment the frame was read
    (a recording's timestamps are when it was recorded, minutes or days ago)."""
    return capture_ns if 0 <= read_ns - capture_ns <= max_age_ns else read_ns


def install_signal_handlers(server: Server) -> None:
    def stop(signum, _frame):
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
