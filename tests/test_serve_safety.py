"""serve's safety net, tried as a hostile network, a frozen process and a careless operator would: no valid
path on a stale frame or behind the robot, failures stop the chair and exit non-zero, floods do not delay
a real goal. Loopback zenoh, bounded waits."""

import json
import math
import signal
import statistics
import threading
import time
from dataclasses import replace

import pytest

zenoh = pytest.importorskip("zenoh")

from zenoh_peer import Controller, free_port, serve  # noqa: E402

from s2p2_edge.geometry import Pose2D  # noqa: E402
from s2p2_edge.messages import STOP_SEQ  # noqa: E402
from s2p2_edge.serve import MIN_DEFAULT_DEADLINE_S, Arrival, ServeConfig, Server  # noqa: E402
from s2p2_edge.sources import make_source  # noqa: E402
from s2p2_edge.transport import ZenohOptions  # noqa: E402

DEADLINE = 0.3


def _frames(controller):
    with controller.lock:
        return [m for _, m in controller.paths if m.seq != STOP_SEQ]


def _stop(proc):
    proc.send_signal(signal.SIGTERM)
    try:
        return proc.communicate(timeout=20)
    except Exception:
        proc.kill()
        raise


def test_a_frozen_process_never_publishes_a_valid_path_on_an_old_frame(controller):
    """SIGSTOP for 1.5 s, then SIGCONT: the frame waiting in the queue is 1.5 s old and goes out invalid;
    every valid path carries its frame's age, never above the deadline."""
    proc = serve(
        controller.port,
        "--camera",
        "synthetic:3",
        "--frames",
        2000,
        "--realtime",
        "--fps",
        15,
        "--model",
        "astar",
        "--goal",
        "3,0,0",
        "--deadline",
        DEADLINE,
    )
    try:
        assert controller.wait_for(lambda: sum(m.valid for m in _frames(controller)) >= 5, 90), controller.notes()
        proc.send_signal(signal.SIGSTOP)
        time.sleep(1.5)
        before = len(_frames(controller))
        proc.send_signal(signal.SIGCONT)
        assert controller.wait_for(lambda: sum(m.valid for m in _frames(controller)[before:]) >= 3, 30)
    finally:
        _stop(proc)
    frames = _frames(controller)
    assert not controller.malformed
    assert all(0 <= m.age_ns <= DEADLINE * 1e9 for m in frames if m.valid), max(m.age_ns for m in frames if m.valid)
    assert any(m.valid for m in frames[before:])  # and planning resumed


def test_a_frame_older_than_the_deadline_goes_out_invalid_with_its_age():
    """Deterministic: the planning loop gets a frame that waited 1 s (a stalled loop, a frozen process)."""
    source = _Source(10_000, RuntimeError("unused"))
    c, server = _in_process(source, deadline_s=DEADLINE)
    server._open()
    try:
        with make_source("synthetic:3") as src:
            frame = src.read()
        now = time.time_ns()
        fresh = replace(frame, timestamp_ns=now)
        server.planning.step(fresh, 0.0, Arrival(now, time.monotonic() - 1.0))  # read 1 s ago
        assert c.wait_for(lambda: len(c.paths) >= 1, 10)
        msg = c.paths[-1][1]
        assert not msg.valid and "frame too old" in msg.reason and msg.age_ns >= 1e9
        # captured 2 s ago (a live camera's stale buffer), read just now: its age counts from the capture
        server.planning.step(
            replace(frame, timestamp_ns=now - 2_000_000_000),
            0.0,
            Arrival(time.time_ns(), time.monotonic(), capture_clock=True),
        )
        assert c.wait_for(lambda: len(c.paths) >= 2, 10)
        msg = c.paths[-1][1]
        assert not msg.valid and "frame too old" in msg.reason and msg.age_ns >= 2e9
        # a recording's frame (recorded seconds or days ago, read now) counts from when it was read
        server.planning.step(
            replace(frame, timestamp_ns=now - 3 * 10**9), 0.0, Arrival(time.time_ns(), time.monotonic())
        )
        server.planning.step(
            replace(frame, timestamp_ns=time.time_ns()), 0.0, Arrival(time.time_ns(), time.monotonic())
        )
        assert c.wait_for(lambda: len(c.paths) >= 4, 10)
        for _, msg in c.paths[2:4]:
            assert "frame too old" not in msg.reason and 0 <= msg.age_ns < DEADLINE * 1e9
    finally:
        server.token.undeclare()
        server.session.close()
        server.guard.close()
        c.close()


def test_route_mode_facing_away_from_the_route_publishes_nothing_valid(controller):
    """Odometry with theta = pi: the route's goal lies behind the robot. The old check let off-grid cells
    pass, and 90 of 90 paths behind the robot went out valid."""
    proc = serve(
        controller.port,
        "--camera",
        "synthetic:3",
        "--frames",
        2000,
        "--realtime",
        "--fps",
        15,
        "--model",
        "astar",
        "--goal-world",
        "25,0,0",
        "--odom-timeout",
        "1.0",
    )
    c = controller
    try:
        end = time.monotonic() + 60
        while time.monotonic() < end and len([m for m in _frames(c) if "not plannable" in m.reason]) < 20:
            c.send_odom(0.0, 0.0, math.pi)
            time.sleep(0.05)
    finally:
        _stop(proc)
    frames = _frames(c)
    assert len([m for m in frames if "not plannable" in m.reason]) >= 20, c.notes()
    assert not any(m.valid for m in frames)
    assert any("behind the robot" in m.reason for m in frames)


def test_far_world_goals_are_refused_and_route_failures_reported(controller):
    c = controller
    proc = serve(
        c.port,
        "--camera",
        "synthetic:3",
        "--frames",
        3000,
        "--realtime",
        "--fps",
        10,
        "--model",
        "astar",
        "--odom-timeout",
        "2.0",
    )
    try:
        assert c.wait_for(lambda: any(s["state"] == "no goal" for s in c.status), 60)

        def send(goal):
            c.send_odom(0.0, 0.0, 0.0)
            time.sleep(0.05)
            c.send_goal(json.dumps(goal).encode())

        for x in (1e300, 1e12, 1e4):
            send({"x": x, "y": 0.0, "theta": 0.0, "frame": "world"})
            time.sleep(0.6)  # notes about rejections are rate-limited to one per 0.5 s
        assert c.wait_for(lambda: c.status and c.status[-1].get("rejected_total", 0) >= 3, 20), c.notes()
        assert "beyond the limit" in c.notes()
        assert "planning the route" not in " ".join(m.reason for m in _frames(c))
        # a reachable world goal (straight line, 30 m) is planned; serve keeps publishing meanwhile
        send({"x": 30.0, "y": 0.0, "theta": 0.0, "frame": "world"})
        assert c.wait_for(lambda: (c.send_odom(0.0, 0.0, 0.0), "route planned" in c.notes())[1], 30), c.notes()
    finally:
        _stop(proc)


def test_a_valid_goal_takes_effect_within_a_frame_or_two_under_a_flood(controller):
    """About 650 malformed goals a second; real goals sent in between still take effect at once (before:
    1.95 s median, and 656 of 6,000 malformed goals crashed the callback)."""
    c = controller
    fps = 15
    proc = serve(
        c.port,
        "--camera",
        "synthetic:3",
        "--frames",
        3000,
        "--realtime",
        "--fps",
        fps,
        "--model",
        "astar",
        "--deadline",
        "1.0",
    )
    stop = threading.Event()
    sent = [0]
    hostile = [
        b'{"x": 1' + b"0" * 400 + b"}",
        b"[" * 100_000,
        b'{"x": true, "y": 0}',
        b'{"x": "3", "y": 0}',
        b'{"x": 3, "y": 0, "theta": 1e300}',
        b"\xff\xfe garbage",
        b'{"x": 0, "y": 0}',
    ]

    def flood():
        period = 1.0 / 650
        next_at = time.monotonic()
        while not stop.is_set():
            c.send_goal(hostile[sent[0] % len(hostile)])
            sent[0] += 1
            next_at += period
            time.sleep(max(0.0, next_at - time.monotonic()))

    flooder = threading.Thread(target=flood, daemon=True)
    try:
        assert c.wait_for(lambda: any(s["state"] == "no goal" for s in c.status), 60)
        flooder.start()
        delays = []
        for k in range(5):
            time.sleep(0.4)
            y = round(-0.4 + 0.2 * k, 2)
            t0 = time.monotonic()
            c.send_goal(json.dumps({"x": 3.0, "y": y, "theta": 0.0}).encode())
            assert c.wait_for(lambda y=y: any(abs(m.goal[1] - y) < 1e-6 for m in _frames(c)[-3:]), 10)
            delays.append(time.monotonic() - t0)
        stop.set()
        flooder.join(timeout=5)
        assert c.wait_for(lambda: c.status and c.status[-1].get("rejected_total", 0) >= 0.5 * sent[0], 10)
    finally:
        stop.set()
        out, err = _stop(proc)
    assert proc.returncode == 0, err
    assert "Traceback" not in err
    # one frame period for the next frame plus planning and transport, with room for a loaded 2-core CI machine
    assert statistics.median(delays) <= 2.0 / fps + 0.25, delays
    assert sent[0] >= 650 * 1.5


class _Source:
    """A synthetic source that raises ``error`` on read number ``fail_at`` (a driver bug, not a lost camera)."""

    kind = "failing"
    live = paces_itself = False  # as the synthetic source it wraps
    host_clock = True

    def __init__(self, fail_at, error):
        self.inner, self.reads, self.fail_at, self.error = make_source("synthetic:3"), 0, fail_at, error

    def info(self):
        return self.inner.info()

    def read(self):
        self.reads += 1
        if self.reads == self.fail_at:
            raise self.error
        time.sleep(1 / 15)
        return self.inner.read()


def _in_process(source, **config):
    port = free_port()
    c = Controller(port)
    server = Server(
        ServeConfig(
            model="astar",
            robot="testchair",
            goal=Pose2D(3.0, 0.0, 0.0),
            frames=200,
            status_period_s=0.2,
            zenoh=ZenohOptions(connect=[f"tcp/127.0.0.1:{port}"]),
            **config,
        ),
        source,
    )
    return c, server


def test_a_failing_capture_thread_stops_the_chair_and_exits_non_zero():
    source = _Source(8, RuntimeError("driver bug"))
    source.inner.open()
    c, server = _in_process(source)
    try:
        t0 = time.monotonic()
        assert server.run() == 1
        assert time.monotonic() - t0 < 30
        assert "capture" in server.failure and "driver bug" in server.failure
        assert c.wait_for(lambda: any("serve failed" in m.reason and not m.valid for _, m in c.paths), 10)
        assert c.wait_for(lambda: any(s.get("failure") for s in c.status), 10)
    finally:
        source.inner.close()
        c.close()


def test_a_failing_watchdog_stops_serve_instead_of_dying_silently():
    """The watchdog publishes the deadline stops and status; if it dies, serve must not go on without it."""
    source = _Source(10_000, RuntimeError("unused"))
    source.inner.open()
    c, server = _in_process(source)
    calls = [0]
    real = server.profiler.summary

    def flaky_summary():
        calls[0] += 1
        if calls[0] == 3:
            raise RuntimeError("dictionary changed size during iteration")
        return real()

    server.profiler.summary = flaky_summary
    try:
        assert server.run() == 1
        assert "watchdog" in server.failure
        assert c.wait_for(lambda: any("serve failed" in m.reason for _, m in c.paths), 10)
    finally:
        source.inner.close()
        c.close()


def test_the_default_deadline_leaves_room_for_the_fallback():
    source = _Source(10_000, RuntimeError("unused"))
    server = Server(ServeConfig(model="astar", goal=Pose2D(3.0, 0.0, 0.0)), source)
    server.period_s = 1 / 30
    assert server.deadline_s == MIN_DEFAULT_DEADLINE_S  # 3 frame periods (0.1 s) would be shorter
    server.period_s = 1 / 5
    assert server.deadline_s == pytest.approx(0.6)
    server.guard.close()


@pytest.mark.parametrize(
    "field, value",
    [
        ("deadline_s", math.nan),
        ("deadline_s", math.inf),
        ("deadline_s", -1.0),
        ("deadline_s", 100_000.0),
        ("deadline_s", 1e-9),
        ("odom_timeout_s", 1e9),
        ("odom_timeout_s", math.inf),
        ("range_m", 0.0),
        ("range_m", 1e300),
        ("deadline_s", True),
    ],
)
def test_serve_config_refuses_values_that_would_turn_the_safety_net_off(field, value):
    with pytest.raises(ValueError, match=field):
        ServeConfig(model="astar", **{field: value})


@pytest.mark.parametrize(
    "goal", [Pose2D(100.0, 0.0, 0.0), Pose2D(-2.0, 0.0, 0.0), Pose2D(0.1, 0.0, 0.0), Pose2D(3.0, 0.0, 1e300)]
)
def test_serve_config_refuses_goals_outside_the_planning_window(goal):
    with pytest.raises(Exception, match="goal"):
        ServeConfig(model="astar", goal=goal)


def test_a_re_sent_world_goal_does_not_restart_its_route_and_one_route_job_runs_at_a_time():
    """A controller that re-sends its goal at 10 Hz used to start a route thread per frame (35 threads,
    1.5 GB in 8 s on a big map) and never got a route."""
    from s2p2_edge.messages import GoalMessage, PoseMessage

    source = _Source(10_000, RuntimeError("unused"))
    c, server = _in_process(source)
    server.config.goal = None
    server.state.set_goals(None, None)
    calls, running, most = [0], [0], [0]
    real_plan = server.navigator.plan

    def slow_plan(*args):
        calls[0] += 1
        running[0] += 1
        most[0] = max(most[0], running[0])
        time.sleep(0.4)
        running[0] -= 1
        return real_plan(*args)

    server.navigator.plan = slow_plan
    server._open()
    try:
        with make_source("synthetic:3") as src:
            frame = src.read()
        for k in range(30):
            server.state.set_odometry(PoseMessage(0.0, 0.0, 0.0))
            goal = (20.0, 0.0) if k < 20 else (25.0, 1.0)  # the same goal 20 times, then another 10 times
            server.inbox.accept_goal(GoalMessage(*goal, 0.0, "world"))
            server.planning.step(
                replace(frame, timestamp_ns=time.time_ns()), 0.0, Arrival(time.time_ns(), time.monotonic())
            )
            time.sleep(0.05)
        assert c.wait_for(lambda: server.state.route() is not None and server.state.route().goals[-1].x == 25.0, 10)
        assert most[0] == 1 and calls[0] == 2, (most, calls)
    finally:
        server.token.undeclare()
        server.session.close()
        server.guard.close()
        c.close()


def test_odometry_with_an_old_stamp_on_this_clock_is_stale():
    from s2p2_edge.messages import PoseMessage

    source = _Source(10_000, RuntimeError("unused"))
    server = Server(ServeConfig(model="astar", odom_timeout_s=0.5), source)
    now = time.monotonic()
    # relayed 2 s late
    server.state.set_odometry(PoseMessage(1.0, 2.0, 0.0, stamp_ns=time.time_ns() - 2_000_000_000), now)
    assert server.fresh_odometry() is None
    server.state.set_odometry(PoseMessage(1.0, 2.0, 0.0, stamp_ns=time.time_ns()), now)
    assert server.fresh_odometry() == Pose2D(1.0, 2.0, 0.0)
    server.state.set_odometry(PoseMessage(1.0, 2.0, 0.0, stamp_ns=5_000_000_000), now)  # sim time: by arrival only
    assert server.fresh_odometry() == Pose2D(1.0, 2.0, 0.0)
    server.guard.close()
