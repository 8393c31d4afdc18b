"""serve's server: opens the zenoh session (and the ROS 2 node, the live view), wires the parts of
:mod:`s2p2_edge.serve` to it and runs them until the source ends, a signal arrives or a part fails. The
guarantees it keeps are written in the package's docstring."""

from __future__ import annotations

import json
import logging
import queue
import signal
import threading
import time
from dataclasses import replace

from ..calibration import MountTracker, mount_values
from ..geometry import Pose2D
from ..memory import GroundMemory
from ..messages import (
    DIAGNOSTIC_ERROR,
    DIAGNOSTIC_OK,
    DIAGNOSTIC_WARN,
    ODOMETRY,
    POSE_STAMPED,
    encode_ros_diagnostics,
    get_codec,
)
from ..nav.global_planner import GlobalPlanner
from ..nav.navigator import Navigator
from ..outcomes import Outcome
from ..planner import ClassicalPlanner, make_path_planner
from ..profiling import FrameProfiler
from ..ros2 import QoS, Ros2Node, Ros2Options, topic_key
from ..safety import GuardedPlanner
from ..sources import FrameSource, SourceError
from ..transport import Topics, open_session, sample_bytes
from .capture import Capture
from .config import EXIT_FAILED, EXIT_INTERRUPTED, EXIT_OK, ServeConfig
from .inbox import Inbox
from .planning import Planning
from .publisher import PathPublisher
from .route import RouteTracker
from .state import ServeState
from .watchdog import Watchdog

log = logging.getLogger(__name__)


class Server:
    def __init__(self, config: ServeConfig, source: FrameSource) -> None:
        self.config, self.source = config, source
        engine = replace(config.engine, profile_prefix=config.ort_profile) if config.ort_profile else config.engine
        self.planner = make_path_planner(config.model, extrinsics=config.mount, engine=engine, seg_net=config.seg_model)
        self.profiler = FrameProfiler(capacity=1024, jsonl_path=config.profile_out)
        fallback = ClassicalPlanner(config.fallback) if config.fallback != "blocked" else None
        # With odometry on the odom topic, the check remembers what the camera saw (s2p2_edge.memory).
        # Without --mount, the mounting is fitted to the first frame's ground and tracked (s2p2_edge.calibration).
        self.guard = GuardedPlanner(
            self.planner,
            fallback,
            config.costmap,
            footprint=config.footprint,
            memory=GroundMemory(),
            mounts=MountTracker() if config.mount is None else None,
        )
        self.topics = Topics.for_robot(config.robot, config.prefix)
        self.state = ServeState(config.goal, config.world_goal)
        self.publisher = PathPublisher(get_codec(config.encoding), self.planner.name)  # attached in _open
        self.inbox = Inbox(config, state=self.state, note=self.note, odom_topic=self.topics.odom)
        self.navigator = Navigator(
            config.route_map,
            GlobalPlanner(config.global_planner),
            config.range_m,
            config.reach_m,
            config.reach_m,
            max_distance_m=config.max_world_goal_m,
        )
        stale = f"odometry stale: no pose on {self.topics.odom} newer than {config.odom_timeout_s:g} s"
        self.route = RouteTracker(
            self.state, self.navigator, self.fresh_odometry, self.guard.mounting, self.note, stale
        )
        self.planning = Planning(
            self.state,
            self.guard,
            self.route,
            self.publisher,
            self.profiler,
            self.fresh_odometry,
            lambda: self.deadline_s,
            self.note,
        )
        self.watchdog = Watchdog(
            self.state,
            self.publisher,
            lambda: self.deadline_s,
            self.publish_stop,
            self.publish_status,
            config.status_period_s,
        )
        self.capture: Capture | None = None  # made in run(), once the source's frame rate is known
        self.ros: Ros2Node | None = None  # the ROS 2 node, once the session is open (config.ros2)
        self.stop_event = threading.Event()
        self.signal: int | None = None  # the signal that stopped serve (SIGINT -> exit 130)
        self.period_s = 1.0 / 30.0

    @property
    def deadline_s(self) -> float:
        """Seconds without a valid path before a stop; also the oldest a frame may be to be planned on."""
        return self.config.deadline_for(self.period_s)

    @property
    def failure(self) -> str | None:
        """A part that failed (serve stops and exits 1)."""
        return self.state.failure

    @property
    def capture_error(self) -> SourceError | None:
        """The source's failure that ended the capture (serve exits 1)."""
        return self.capture.error if self.capture is not None else None

    def fresh_odometry(self) -> Pose2D | None:
        return self.state.fresh_odometry(self.config.odom_timeout_s)

    # -- zenoh ----------------------------------------------------------------------

    def _open(self) -> None:
        import zenoh

        self.session = open_session(self.config.zenoh)
        encoding = zenoh.Encoding(self.publisher.codec.encoding)
        path_pub = self.session.declare_publisher(
            self.topics.path,
            encoding=encoding,
            congestion_control=zenoh.CongestionControl.DROP,
            priority=zenoh.Priority.INTERACTIVE_HIGH,
            express=True,
        )
        self.status_pub = self.session.declare_publisher(
            self.topics.status,
            encoding=zenoh.Encoding.APPLICATION_JSON.with_schema("s2p2/Status/1"),
            congestion_control=zenoh.CongestionControl.DROP,
        )
        self.goal_sub = self.session.declare_subscriber(
            self.topics.goal,
            lambda sample: self.inbox.goal(lambda: sample_bytes(sample, self.topics.goal), str(sample.encoding)),
        )
        self.odom_sub = self.session.declare_subscriber(
            self.topics.odom,
            lambda sample: self.inbox.odometry(lambda: sample_bytes(sample, self.topics.odom), str(sample.encoding)),
        )
        self.token = self.session.liveliness().declare_token(self.topics.alive)
        ros_put = None
        if self.config.ros2 is not None:
            self.ros, ros_path = self._open_ros2(self.config.ros2)
            ros_put = ros_path.put
        self.publisher.attach(path_pub.put, ros_put)

    def _open_ros2(self, options: Ros2Options):
        """The ROS 2 node and its path publisher: the path (keep last 1, as a controller wants only the newest),
        the diagnostics, and goals and odometry whose type the key names (so they are read as CDR of that type,
        whatever encoding the sample carries: rmw_zenoh and zenoh-bridge-ros2dds set none)."""
        node = Ros2Node(self.session, options)
        ros_path = node.publisher(options.path_topic, "nav_msgs/msg/Path", QoS(depth=1), express=True)
        self.ros_status = node.publisher(options.status_topic, "diagnostic_msgs/msg/DiagnosticArray", QoS(depth=10))
        for topic, kind, handle, qos in (
            (options.goal_topic, POSE_STAMPED, self.inbox.goal, QoS(depth=5)),
            (options.odom_topic, ODOMETRY, self.inbox.odometry, QoS()),
        ):
            key = topic_key(options.domain_id, topic, kind)
            node.subscriber(
                topic,
                kind,
                lambda sample, key=key, handle=handle, kind=kind: handle(
                    lambda: sample_bytes(sample, key), f"application/cdr;{kind}"
                ),
                qos,
            )
        return node, ros_path

    # -- status and stops ------------------------------------------------------------

    def note(self, note: str) -> None:
        """A status message with ``note`` from a callback or worker thread; a failure to send it is logged,
        never raised into zenoh's or the route's thread."""
        try:
            self.publish_status(note)
        except Exception:  # noqa: BLE001 - the status topic is best effort; the path topic carries safety
            log.exception("could not publish status")

    def publish_stop(self, reason: str, code: Outcome) -> None:
        goal = self.state.goals().local
        self.state.set_state("stopped", reason)
        self.publisher.stop(reason, code, goal.as_array() if goal is not None else (0.0, 0.0, 0.0))

    def status(self, note: str | None = None) -> dict:
        """What the status topic says now (docs/messages.md)."""
        summary = self.profiler.summary()
        e2e = summary.get("end_to_end", {})
        p99 = e2e.get("p99_ms")
        snap = self.state.snapshot()
        mounting, route = snap.pop("mounting"), snap.pop("route")
        published = self.publisher.counters()
        deadline = self.deadline_s
        status = {
            "state": snap["state"],
            "note": note or "",
            "reason": snap["reason"],
            "code": published.last_code,
            "published": published.count,
            **{k: snap[k] for k in ("dropped_frames", "rejected", "rejected_total", "failure")},
            "mounting": {"source": "fixed", "estimate": mount_values(self.config.mount)}
            if self.config.mount is not None
            else {"source": "tracked", **(mounting or {"estimate": None, "frames": 0})},
            "model": self.planner.name,
            "provider": getattr(getattr(self.planner, "engine", None), "provider", "classical"),
            "insecure": self.config.insecure,
            "deadline_s": round(deadline, 4),
            "pipeline_slower_than_deadline": bool(p99 is not None and p99 / 1e3 > deadline),
            "latency_ms": {k: e2e.get(f"{k}_ms") for k in ("p50", "p90", "p99", "max")},
            "stages_p50_ms": {name: st["p50_ms"] for name, st in summary.items()},
            "fps": self.profiler.throughput() or 0.0,
        }
        if route is not None:
            status["route"] = route
        return status

    def publish_status(self, note: str | None = None) -> None:
        status = self.status(note)
        self.status_pub.put(json.dumps(status).encode())
        if self.ros is not None:
            self.ros_status.put(self._diagnostics(status))

    #: States in which the chair gets no path to follow: a warning on ROS 2's diagnostics.
    WARN_STATES = ("blocked", "stopped", "stale frame", "no odometry", "camera unavailable", "route failed")

    def _diagnostics(self, status: dict) -> bytes:
        """serve's status as one diagnostic_msgs/DiagnosticStatus: ERROR after a failure, WARN while the chair
        gets no path, else OK; every status field a key-value (JSON for the nested ones)."""
        level = (
            DIAGNOSTIC_ERROR
            if status["failure"]
            else DIAGNOSTIC_WARN
            if status["state"] in self.WARN_STATES
            else DIAGNOSTIC_OK
        )
        message = status["state"] + (f": {status['reason']}" if status["reason"] else "")
        values = {k: v if isinstance(v, str) else json.dumps(v) for k, v in status.items()}
        return encode_ros_diagnostics(
            time.time_ns(), "s2p2_edge: planner", level, message[:200], self.config.robot, values
        )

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
        self.state.fail(why)
        self.stop_event.set()
        try:
            self.publish_stop(f"serve failed: {why}", Outcome.INTERNAL)
            self.publish_status(f"serve failed: {why}")
        except Exception:  # noqa: BLE001 - the session itself may be what failed
            log.exception("could not publish the stop after a failure")

    # -- the loop ----------------------------------------------------------------------

    def run(self) -> int:
        """Serves until the source ends or a signal arrives: 0, 1 when the camera or a thread failed (said in
        ``capture_error`` / ``failure`` and on status), 130 when stopped by SIGINT."""
        if self.config.foxglove_port is not None or self.config.record_mcap is not None:
            from ..live_view import LiveView  # foxglove-sdk is optional: imported only when asked for

            self.publisher.live = LiveView(self.config.foxglove_port, self.config.record_mcap)
        try:
            self._open()
        except BaseException:  # no session: the live view must not outlive this call (its server, its file)
            self._close_live()
            raise
        info = self.source.info()
        self.period_s = 1.0 / (info.fps or 30.0)
        frames: queue.Queue = queue.Queue(maxsize=1)
        self.capture = Capture(
            self.source,
            frames,
            self.state,
            self.stop_event,
            self.period_s,
            realtime=self.config.realtime,
            max_frames=self.config.frames,
        )
        threads = [
            self._thread(self.capture.run, "capture"),
            self._thread(lambda: self.watchdog.run(self.stop_event), "watchdog"),
        ]
        for t in threads:
            t.start()
        self.state.set_state("running")
        try:
            self.planning.run(frames, self.stop_event)
        except Exception as err:  # noqa: BLE001 - the planning loop itself: stop the chair, say why, exit 1
            log.exception("the planning loop failed")
            self._fail(f"the planning loop failed: {type(err).__name__}: {err}")
        finally:
            self.stop_event.set()
            self.note("shutting down")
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
        live, self.publisher.live = self.publisher.live, None
        if live is None:
            return
        try:
            live.close()
        except Exception:  # noqa: BLE001 - the recording is best effort; shutting down the chair's planner is not
            log.exception("could not close the live view")

    def failure_message(self) -> str | None:
        """Why :meth:`run` returned 1, in one line (None when it did not)."""
        if self.failure is not None:
            return f"serve failed: {self.failure}"
        if self.capture_error is not None:
            return f"the camera failed: {self.capture_error}"
        return None


def install_signal_handlers(server: Server) -> None:
    def stop(signum, _frame):
        server.signal = signum
        server.stop_event.set()

    signal.signal(signal.SIGINT, stop)
    signal.signal(signal.SIGTERM, stop)
