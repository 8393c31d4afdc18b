"""serve's parts, each on its own and without zenoh: the publisher and its counters, the watchdog, the capture
thread, the shared state, the goal and odometry inbox, the route tracker and the planning step. What the parts
do together over a real session is tested in test_serve.py and test_serve_safety.py."""

from __future__ import annotations

import json
import queue
import threading
import time
from dataclasses import replace

import numpy as np
import pytest

from s2p2_edge.decode import DecodedPath
from s2p2_edge.geometry import GeometryError, Pose2D
from s2p2_edge.messages import STOP_SEQ, GoalMessage, MessageError, PathMessage, decode_ros_path, get_codec
from s2p2_edge.outcomes import Outcome
from s2p2_edge.profiling import FrameProfiler
from s2p2_edge.safety import GuardedPlan
from s2p2_edge.serve import ServeConfig, ServeState
from s2p2_edge.serve.capture import Arrival, Capture
from s2p2_edge.serve.inbox import Inbox
from s2p2_edge.serve.planning import Planning
from s2p2_edge.serve.publisher import PathPublisher
from s2p2_edge.serve.route import Hold, RouteTracker
from s2p2_edge.serve.watchdog import Watchdog
from s2p2_edge.sources import END_OF_STREAM, SourceError, SourceUnavailable, make_source


@pytest.fixture(scope="module")
def frame():
    with make_source("synthetic:3") as src:
        return src.read()


def _publisher(encoding="s2p2-json", ros=False):
    out, ros_out = [], []
    pub = PathPublisher(get_codec(encoding), "astar", out.append, ros_out.append if ros else None)
    return pub, out, ros_out


def _decode(payload: bytes, encoding: str = "s2p2-json") -> PathMessage:
    return get_codec(encoding).decode(payload)


def _path(seq: int, valid: bool = True) -> PathMessage:
    points = np.zeros((25, 3), np.float32) if valid else np.zeros((0, 3), np.float32)
    return PathMessage(
        seq=seq,
        capture_ns=time.time_ns(),
        publish_ns=0,
        goal=(3.0, 0.0, 0.0),
        valid=valid,
        reason="",
        model="astar",
        points=points,
        code=(Outcome.OK if valid else Outcome.UNSAFE).value,
    )


# -- the publisher ----------------------------------------------------------------------


def test_the_publisher_sends_every_message_on_every_topic_in_one_order_and_counts_it():
    pub, out, ros_out = _publisher(ros=True)
    before = pub.counters()
    assert before.count == 0
    threads = [
        threading.Thread(target=lambda k=k: [pub.publish(_path(100 * k + i, valid=i % 2 == 0)) for i in range(50)])
        for k in range(4)
    ]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    sent = [_decode(p) for p in out]
    seqs = [m.seq for m in sent]
    assert len(out) == len(ros_out) == 200 and sorted(seqs) == sorted(100 * k + i for k in range(4) for i in range(50))
    after = pub.counters()
    assert after.count == 200 and after.last_valid > before.last_valid
    # the ROS topic got the same messages in the same order (one at a time on both)
    assert [decode_ros_path(p)[0] for p in ros_out] == [m.capture_ns for m in sent]


def test_a_valid_path_whose_frame_grew_older_than_the_deadline_goes_out_invalid():
    pub, out, _ = _publisher()
    msg = _path(7)
    payload = pub.stamp_and_encode(msg, age_s=0.5, deadline_s=0.3)
    pub.send(msg, payload)
    sent = _decode(out[-1])
    assert not sent.valid and sent.code == Outcome.STALE_FRAME.value and "after planning" in sent.reason
    assert len(sent.points) == 0 and sent.age_ns == 500_000_000
    assert pub.counters().last_code == Outcome.STALE_FRAME.value


def test_a_publisher_without_a_session_refuses_instead_of_dropping():
    pub = PathPublisher(get_codec("s2p2-json"), "astar")
    with pytest.raises(RuntimeError, match="not attached"):
        pub.publish(_path(1))
    assert pub.counters().count == 0


def test_a_stop_is_invalid_and_belongs_to_no_frame():
    pub, out, _ = _publisher("s2p2-binary")
    pub.stop("no valid path", Outcome.DEADLINE, (3.0, 0.5, 0.0))
    msg = _decode(out[-1], "s2p2-binary")
    assert msg.seq == STOP_SEQ and not msg.valid and msg.code == "deadline" and msg.goal == pytest.approx((3, 0.5, 0))


# -- the watchdog -----------------------------------------------------------------------


def _watchdog(goal=Pose2D(3.0, 0.0, 0.0), deadline=0.3):
    state = ServeState(goal)
    pub, out, _ = _publisher()
    statuses = []

    def stop(reason, code):
        pub.stop(reason, code)

    dog = Watchdog(state, pub, lambda: deadline, stop, lambda: statuses.append(time.monotonic()), 1.0)
    return dog, state, pub, out, statuses


def test_the_watchdog_stops_the_chair_once_per_deadline_while_no_valid_path_goes_out():
    dog, state, pub, out, statuses = _watchdog()
    t0 = pub.counters().last_valid
    assert not dog.tick(t0 + 0.1)  # within the deadline
    assert dog.tick(t0 + 0.31)
    stop = _decode(out[-1])
    assert not stop.valid and stop.code == Outcome.DEADLINE.value and stop.seq == STOP_SEQ
    assert not dog.tick(t0 + 0.4)  # one stop per deadline, not one per tick
    assert dog.tick(t0 + 0.62)
    pub.publish(_path(1))  # a valid path: the deadline counts from it
    assert not dog.tick(pub.counters().last_valid + 0.2)
    assert len(statuses) == 1  # status is on its own period (1 s), independent of the stops


def test_the_watchdog_publishes_no_stop_without_a_goal_but_keeps_status_going():
    dog, state, pub, out, statuses = _watchdog(goal=None)
    now = time.monotonic()
    for k in range(5):
        assert not dog.tick(now + 2.0 * k)
    assert out == [] and len(statuses) == 5


def test_the_watchdog_thread_ends_on_its_event():
    dog, *_ = _watchdog()
    stop = threading.Event()
    t = threading.Thread(target=dog.run, args=(stop,))
    t.start()
    time.sleep(0.1)
    stop.set()
    t.join(timeout=2)
    assert not t.is_alive()


# -- the capture -----------------------------------------------------------------------


class _Script:
    """A source that returns what it is given, in turn (frames, errors to raise, END_OF_STREAM)."""

    kind, paces_itself, host_clock = "script", True, True

    def __init__(self, items, live=False):
        self.items, self.live = list(items), live

    def read(self):
        item = self.items.pop(0) if self.items else END_OF_STREAM
        if isinstance(item, Exception):
            raise item
        return item


def _drain(frames: queue.Queue):
    got = []
    while True:
        item = frames.get(timeout=5)
        if item is None:
            return got
        got.append(item)


def test_a_recording_waits_its_turn_and_a_live_camera_drops_stale_frames(frame):
    for live, expect_dropped in ((False, 0), (True, 9)):
        state, frames, stop = ServeState(), queue.Queue(maxsize=1), threading.Event()
        capture = Capture(_Script([replace(frame, seq=i) for i in range(10)], live=live), frames, state, stop, 1 / 30)
        t = threading.Thread(target=capture.run)
        t.start()
        if live:  # nobody takes the frames while it reads: all but the newest are dropped
            assert _wait(lambda state=state, n=expect_dropped: state.dropped == n)
        got = _drain(frames)
        t.join(timeout=5)
        assert not t.is_alive()
        assert state.dropped == expect_dropped
        assert [f.seq for f, _ in got] == ([9] if live else list(range(10)))
        assert all(isinstance(a, Arrival) and a.capture_clock for _, a in got)


def test_a_failing_source_ends_the_capture_with_its_error_and_an_unavailable_camera_is_retried(frame):
    state, frames, stop = ServeState(), queue.Queue(maxsize=4), threading.Event()
    capture = Capture(
        _Script([SourceUnavailable("unplugged"), frame, SourceError("corrupt frame 2"), frame]),
        frames,
        state,
        stop,
        1 / 30,
    )
    capture.run()
    assert state.reason == "unplugged" and state.state == "camera unavailable"
    assert isinstance(capture.error, SourceError) and "corrupt" in str(capture.error)
    assert frames.get_nowait()[0] is frame and frames.get_nowait() is None  # the frame before, then the end


def test_the_capture_stops_after_its_frame_count(frame):
    state, frames, stop = ServeState(), queue.Queue(maxsize=8), threading.Event()
    Capture(_Script([frame] * 6), frames, state, stop, 1 / 30, max_frames=3).run()
    items = [frames.get_nowait() for _ in range(frames.qsize())]
    assert len(items) == 4 and items[-1] is None and all(i is not None for i in items[:-1])


def test_a_capture_whose_reader_is_gone_does_not_wait_for_ever_to_end(frame):
    state, frames, stop = ServeState(), queue.Queue(maxsize=1), threading.Event()
    frames.put("the planning loop stopped before taking this")
    stop.set()
    t = threading.Thread(target=Capture(_Script([frame]), frames, state, stop, 1 / 30).run)
    t.start()
    t.join(timeout=2)
    assert not t.is_alive()


# -- the shared state ------------------------------------------------------------------


def test_rejections_are_counted_bounded_and_their_notes_rate_limited():
    state = ServeState()
    dues = [state.reject("goal", f"reason {k}: detail") for k in range(200)]
    assert dues[0] and not any(dues[1:])  # one note per 0.5 s
    snap = state.snapshot()
    assert snap["rejected_total"] <= 200 and len(snap["rejected"]) <= 64


def test_a_route_planned_for_an_old_goal_is_not_kept():
    state = ServeState(world_goal=Pose2D(20.0, 0.0, 0.0))
    state.set_goals(None, Pose2D(25.0, 0.0, 0.0))  # a new goal while the first route was planned
    assert not state.set_route(Pose2D(20.0, 0.0, 0.0), object())
    assert state.route() is None
    assert state.set_route(Pose2D(25.0, 0.0, 0.0), "route") and state.route() == "route"
    state.set_goals(Pose2D(3.0, 0.0, 0.0), None)  # a local goal drops the route
    assert state.route() is None and state.goals().world is None


def test_the_first_failure_is_the_one_reported():
    state = ServeState()
    state.fail("the capture thread failed: X")
    state.fail("the watchdog thread failed: Y")
    assert state.failure == "the capture thread failed: X" == state.snapshot()["failure"]


# -- the inbox -------------------------------------------------------------------------


def _inbox(**config):
    state, notes = ServeState(), []
    return Inbox(ServeConfig(model="astar", **config), state, notes.append, "chair/odom"), state, notes


def test_hostile_goals_are_counted_and_never_raise():
    inbox, state, notes = _inbox()
    hostile = [
        b"[" * 100_000,
        b"\xff\xfe",
        b'{"x": true, "y": 0}',
        b'{"x": 3, "y": 0, "theta": 1e300}',
        b'{"x": 100, "y": 0}',
        b'{"x": 3, "y": 0, "frame": "world"}',
    ]
    for data in hostile:
        inbox.goal(lambda data=data: data, "application/json")

    def broken():
        raise MessageError("put on another key")

    inbox.goal(broken, "application/json")
    assert state.snapshot()["rejected_total"] == len(hostile) + 1
    assert state.goals() == type(state.goals())()  # none taken
    assert len(notes) == 1 and "goal rejected" in notes[0]  # rate-limited
    inbox.goal(lambda: json.dumps({"x": 3.0, "y": 0.5, "theta": 0.0}).encode(), "application/json")
    assert state.goals().local == Pose2D(3.0, 0.5, 0.0)


def test_a_world_goal_needs_fresh_odometry_and_a_resent_one_keeps_its_route():
    inbox, state, notes = _inbox(odom_timeout_s=0.5)
    with pytest.raises(MessageError, match="odom"):
        inbox.accept_goal(GoalMessage(20.0, 0.0, 0.0, "world"))
    inbox.odometry(lambda: json.dumps({"x": 0.0, "y": 0.0, "theta": 0.0}).encode(), "application/json")
    inbox.accept_goal(GoalMessage(20.0, 0.0, 0.0, "world"))
    assert state.set_route(Pose2D(20.0, 0.0, 0.0), "route")
    inbox.accept_goal(GoalMessage(20.0, 0.0, 0.0, "world"))  # re-sent at 10 Hz by a controller
    assert state.route() == "route"
    inbox.odometry(lambda: b"not json", "application/json")
    assert state.snapshot()["rejected_total"] == 1


# -- the route tracker ------------------------------------------------------------------


class _Navigator:
    def __init__(self, route=None, error=None):
        self.route, self.error, self.calls = route, error, 0

    def plan(self, robot, goal, intrinsics, mount):
        self.calls += 1
        if self.error is not None:
            raise self.error
        return self.route


class _Progress:
    def __init__(self, goal_pb, done=False):
        self.goal_pb, self.done = goal_pb, done


class _Route:
    goals, length_m = [Pose2D(20.0, 0.0, 0.0)], 20.0

    def __init__(self, goal_pb, done=False):
        self.progress_state = _Progress(goal_pb, done)

    def update(self, robot):
        return self.progress_state

    def progress(self, state):
        return {"done": state.done}


def _tracker(navigator, odometry=Pose2D(0.0, 0.0, 0.0), mounting=lambda frame: frame.extrinsics):
    world = Pose2D(20.0, 0.0, 0.0)
    state, notes = ServeState(world_goal=world), []
    return RouteTracker(state, navigator, lambda: odometry, mounting, notes.append, "odometry stale"), state, notes


def _wait(predicate, timeout=5.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end and not predicate():
        time.sleep(0.01)
    return predicate()


def test_the_route_is_planned_on_one_worker_and_its_goals_taken_in_turn(frame):
    world = Pose2D(20.0, 0.0, 0.0)
    nav = _Navigator(_Route(Pose2D(4.0, 0.5, 0.0)))
    tracker, state, notes = _tracker(nav)
    first = tracker.local_goal(frame, world)
    assert isinstance(first, Hold) and first.code is Outcome.ROUTE_PLANNING
    assert _wait(lambda: state.route() is not None and state.route_job() is None)
    assert nav.calls == 1 and any("route planned" in n for n in notes)
    assert tracker.local_goal(frame, world) == Pose2D(4.0, 0.5, 0.0)
    state.route().progress_state = _Progress(Pose2D(-1.0, 0.0, 0.0))
    assert tracker.local_goal(frame, world).code is Outcome.GOAL_BEHIND
    state.route().progress_state = _Progress(Pose2D(0.2, 0.0, 0.0), done=True)
    done = tracker.local_goal(frame, world)
    assert done.code is Outcome.GOAL_REACHED and done.note == "goal reached" and state.goals().world is None


def test_without_odometry_or_mounting_the_route_holds_and_says_why(frame):
    world = Pose2D(20.0, 0.0, 0.0)
    tracker, state, _ = _tracker(_Navigator(), odometry=None)
    assert tracker.local_goal(frame, world).code is Outcome.NO_ODOMETRY

    def no_mounting(frame):
        raise GeometryError("no ground")

    tracker, state, notes = _tracker(_Navigator(), mounting=no_mounting)
    hold = tracker.local_goal(frame, world)
    assert hold.code is Outcome.NO_MOUNTING and state.goals().world is None
    assert state.snapshot()["route"]["failed"] == "no_mounting" and "route failed" in notes[-1]


def test_a_route_planner_that_crashes_drops_the_goal_and_says_so(frame):
    world = Pose2D(20.0, 0.0, 0.0)
    tracker, state, notes = _tracker(_Navigator(error=MemoryError("map too big")))
    tracker.local_goal(frame, world)
    assert _wait(lambda: state.goals().world is None)
    assert state.snapshot()["route"]["failed"] == "internal" and "MemoryError" in state.reason
    assert _wait(lambda: state.route_job() is None)


# -- the planning step -----------------------------------------------------------------


class _Guard:
    """A guard whose plan takes ``seconds`` and gives ``plan``."""

    mounts, last_map = None, None

    def __init__(self, plan, seconds=0.0):
        self.result, self.seconds, self.calls = plan, seconds, 0

    def plan(self, frame, goal, odometry):
        self.calls += 1
        time.sleep(self.seconds)
        return self.result


def _planning(guard, goal=Pose2D(3.0, 0.0, 0.0), deadline=0.3):
    state = ServeState(goal)
    pub, out, _ = _publisher()
    tracker = RouteTracker(state, _Navigator(), lambda: None, lambda f: f.extrinsics, lambda n: None, "stale")
    planning = Planning(
        state, guard, tracker, pub, FrameProfiler(capacity=16), lambda: None, lambda: deadline, lambda n: None
    )
    return planning, state, out


def _valid_plan():
    return GuardedPlan(DecodedPath(np.zeros((25, 3)), True), "", {"infer": 0.01}, source="planner")


def test_a_valid_plan_goes_out_valid_with_its_age_and_its_stages_timed(frame):
    planning, state, out = _planning(_Guard(_valid_plan()))
    planning.step(replace(frame, timestamp_ns=time.time_ns()), 0.002, Arrival(time.time_ns(), time.monotonic(), True))
    msg = _decode(out[-1])
    assert msg.valid and msg.code == "ok" and msg.seq == frame.seq and 0 <= msg.age_ns < 0.3e9
    assert state.state == "planning"
    assert {"capture_wait", "infer", "serialise", "publish", "end_to_end"} <= set(planning.profiler.summary())


def test_a_stale_frame_is_not_planned_and_a_slow_plan_goes_out_invalid(frame):
    guard = _Guard(_valid_plan(), seconds=0.4)
    planning, state, out = _planning(guard)
    planning.step(frame, 0.0, Arrival(time.time_ns(), time.monotonic() - 1.0))  # waited 1 s in the queue
    msg = _decode(out[-1])
    assert not msg.valid and msg.code == "stale_frame" and guard.calls == 0 and state.state == "stale frame"
    planning.step(frame, 0.0, Arrival(time.time_ns(), time.monotonic()))  # fresh, but planning takes 0.4 s
    msg = _decode(out[-1])
    assert guard.calls == 1 and not msg.valid and "after planning" in msg.reason


def test_without_a_goal_nothing_is_planned_or_published(frame):
    guard = _Guard(_valid_plan())
    planning, state, out = _planning(guard, goal=None)
    planning.step(frame, 0.0, Arrival(time.time_ns(), time.monotonic()))
    assert out == [] and guard.calls == 0 and state.state == "no goal"


def test_the_planning_loop_plans_every_queued_frame_until_the_end(frame):
    guard = _Guard(_valid_plan())
    planning, state, out = _planning(guard)
    frames = queue.Queue()
    for i in range(3):
        frames.put((replace(frame, seq=i, timestamp_ns=time.time_ns()), Arrival(time.time_ns(), time.monotonic())))
    frames.put(None)
    planning.run(frames, threading.Event())
    assert [_decode(p).seq for p in out] == [0, 1, 2]
