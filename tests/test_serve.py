"""serve end to end on loopback zenoh: serve in its own process, the test as the controller."""

import json
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

zenoh = pytest.importorskip("zenoh")

from zenoh_peer import REPO, Controller, free_port, serve  # noqa: E402

from s2p2_edge.outcomes import outcome_of  # noqa: E402


def test_every_frame_gets_a_path_in_order(controller):
    proc = serve(
        controller.port,
        "--camera",
        "synthetic:3",
        "--frames",
        15,
        "--goal",
        "3.5,0,0",
        "--encoding",
        "s2p2-binary",
        "--deadline",
        "2",
    )
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    assert controller.wait_for(lambda: len([m for _, m in controller.paths if m.seq < 2**31]) >= 15, 10)
    frames = [m for enc, m in controller.paths if m.seq < 2**31]
    assert [m.seq for m in frames] == list(range(15))  # every frame, in order
    assert all("octet-stream" in enc and "s2p2/Path/1" in enc for enc, _ in controller.paths)
    for m in frames:
        assert m.capture_ns <= m.publish_ns and m.goal == pytest.approx((3.5, 0.0, 0.0))
        if m.valid:
            assert m.points.shape == (25, 3) and np.isfinite(m.points).all()
        else:
            assert len(m.points) == 0 and m.reason
        # the typed outcome: a code this version knows, which says whether there is a path
        assert outcome_of(m.code) is not None and outcome_of(m.code).valid == m.valid, (m.code, m.reason)
    assert any(m.valid for m in frames)
    assert controller.status and {"state", "latency_ms", "dropped_frames", "model", "provider", "code"} <= set(
        controller.status[-1]
    )


def test_goals_over_zenoh_and_malformed_goals(controller):
    proc = serve(controller.port, "--camera", "synthetic:3", "--frames", 400, "--realtime", "--fps", 15)
    try:
        assert controller.wait_for(lambda: any(s["state"] == "no goal" for s in controller.status), 60)
        assert not controller.paths  # no goal: no path
        controller.send_goal(b'{"x": 1, "y": NaN}')
        controller.send_goal(b'{"x": 50, "y": 0}')
        controller.send_goal(b"garbage")
        # every rejection is counted by reason on status; notes are rate-limited so a flood cannot flood status
        assert controller.wait_for(lambda: any(s.get("rejected_total", 0) >= 3 for s in controller.status), 20)
        assert "goal rejected" in controller.notes()
        reasons = " ".join(controller.status[-1]["rejected"]) + controller.notes()
        assert "NaN" in reasons and "outside the planning window" in reasons and "not valid JSON" in reasons
        controller.send_goal(b'{"x": 3.0, "y": 0.5, "theta": 0.2}')
        assert controller.wait_for(
            lambda: any(m.goal == pytest.approx((3.0, 0.5, 0.2), abs=1e-6) for _, m in controller.paths), 30
        )
        assert controller.alive and controller.alive[0] == "SampleKind.PUT"
    finally:
        proc.send_signal(signal.SIGTERM)
        t0 = time.monotonic()
        proc.wait(timeout=20)
    assert proc.returncode == 0 and time.monotonic() - t0 < 1.0  # clean shutdown on SIGTERM within a second
    assert controller.wait_for(lambda: "SampleKind.DELETE" in controller.alive, 10)  # the token is gone


def test_liveliness_token_vanishes_when_serve_is_killed(controller):
    proc = serve(controller.port, "--camera", "synthetic:3", "--frames", 1000, "--realtime", "--fps", 5)
    try:
        assert controller.wait_for(lambda: "SampleKind.PUT" in controller.alive, 60)
    finally:
        proc.kill()
        proc.wait(timeout=10)
    assert controller.wait_for(lambda: "SampleKind.DELETE" in controller.alive, 30)


def test_bad_serve_arguments_are_one_line(controller):
    r = subprocess.run(
        [sys.executable, "-m", "s2p2_edge", "serve", "--goal", "1,2,3,4", "--camera", "synthetic"],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=60,
    )
    assert r.returncode == 2 and "x,y,theta" in r.stderr and "Traceback" not in r.stderr
    r = subprocess.run(
        [sys.executable, "-m", "s2p2_edge", "serve", "--model", "/nope.onnx", "--goal", "1,0,0"],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=60,
    )
    assert r.returncode == 2 and "does not exist" in r.stderr and "Traceback" not in r.stderr


def test_serve_from_a_recording_with_ros2_paths_and_profile(controller, tmp_path):
    rosbags = pytest.importorskip("rosbags.typesys")
    store = rosbags.get_typestore(rosbags.Stores.ROS2_HUMBLE)
    rec = tmp_path / "run.db3"
    r = subprocess.run(
        [sys.executable, "-m", "s2p2_edge", "record", "--camera", "synthetic:5", "--frames", "8", "--out", str(rec)],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    profile = tmp_path / "profile.jsonl"
    proc = serve(
        controller.port,
        "--camera",
        f"file:{rec}",
        "--goal",
        "3,0,0",
        "--encoding",
        "ros2",
        "--profile-out",
        profile,
        "--deadline",
        "2",
    )
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    assert controller.wait_for(lambda: len(controller.cdr) >= 8, 10)
    frames = list(controller.cdr)
    assert len(frames) >= 8 and all("application/cdr" in enc and "nav_msgs/msg/Path" in enc for enc, _ in frames)
    paths = [store.deserialize_cdr(data, "nav_msgs/msg/Path") for _, data in frames]
    assert all(len(p.poses) in (0, 25) for p in paths) and any(len(p.poses) == 25 for p in paths)
    lines = [json.loads(x) for x in profile.read_text().splitlines()]
    assert len(lines) == 8
    assert {"capture_wait", "inference", "serialise", "publish", "end_to_end"} <= set(lines[0]["stages_ms"])


def test_a_stalled_pipeline_publishes_a_stop(controller):
    """Frames arrive once a second (a stalled camera); with a 0.3 s deadline stops go out in between."""
    proc = serve(
        controller.port,
        "--camera",
        "synthetic:3",
        "--frames",
        4,
        "--realtime",
        "--fps",
        1,
        "--goal",
        "3,0,0",
        "--deadline",
        "0.3",
    )
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    stops = [m for _, m in controller.paths if not m.valid and "stop" in m.reason]
    assert len(stops) >= 2 and all(len(m.points) == 0 for m in stops)


def _ros_pose_stamped(x, y, yaw, frame_id):
    rosbags = pytest.importorskip("rosbags.typesys")
    store = rosbags.get_typestore(rosbags.Stores.ROS2_HUMBLE)
    t = store.types
    msg = t["geometry_msgs/msg/PoseStamped"](
        header=t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=1, nanosec=0), frame_id=frame_id),
        pose=t["geometry_msgs/msg/Pose"](
            position=t["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
            orientation=t["geometry_msgs/msg/Quaternion"](
                x=0.0, y=0.0, z=float(np.sin(yaw / 2)), w=float(np.cos(yaw / 2))
            ),
        ),
    )
    return bytes(store.serialize_cdr(msg, "geometry_msgs/msg/PoseStamped"))


def test_cdr_goals_over_zenoh_and_a_zenoh_config_file(controller, tmp_path):
    """A ROS 2 PoseStamped goal (as zenoh-bridge-ros2dds forwards it) changes the path's goal; serve's zenoh
    settings come from a JSON5 file passed through as is."""
    config = tmp_path / "planner.json5"
    config.write_text(
        '{ mode: "peer", connect: { endpoints: ["tcp/127.0.0.1:%d"] },\n'
        "  scouting: { multicast: { enabled: false } } }\n" % controller.port
    )
    cmd = [
        sys.executable,
        "-m",
        "s2p2_edge",
        "serve",
        "--robot",
        "testchair",
        "--zenoh-config",
        str(config),
        "--camera",
        "synthetic:3",
        "--frames",
        400,
        "--realtime",
        "--fps",
        15,
    ]
    proc = subprocess.Popen(list(map(str, cmd)), cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert controller.wait_for(lambda: any(s["state"] == "no goal" for s in controller.status), 60)
        cdr = zenoh.Encoding.APPLICATION_CDR.with_schema("geometry_msgs/msg/PoseStamped")
        controller.send_goal(_ros_pose_stamped(3.0, -0.5, 0.3, "base_link"), cdr)
        assert controller.wait_for(
            lambda: any(m.goal == pytest.approx((3.0, -0.5, 0.3), abs=1e-5) for _, m in controller.paths), 30
        )
        controller.send_goal(b"\x00\x01\x00\x00\x01", cdr)  # truncated CDR
        assert controller.wait_for(lambda: "goal rejected" in controller.notes(), 20)
        assert "truncated" in controller.notes()
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=20)
    assert proc.returncode == 0


def test_a_camera_that_disappears_is_reported_and_serving_resumes():
    """In process: a source that is unavailable for a while (as a RealSense unplugged and re-plugged)."""
    from s2p2_edge.serve import ServeConfig, Server
    from s2p2_edge.sources import SourceUnavailable, make_source
    from s2p2_edge.geometry import Pose2D
    from s2p2_edge.transport import ZenohOptions

    class Flaky:
        kind = "flaky"
        live = paces_itself = True  # a live camera: newest frame wins, at the camera's rate
        host_clock = False

        def __init__(self):
            self.inner, self.reads = make_source("synthetic:3"), 0

        def info(self):
            return self.inner.info()

        def read(self):
            self.reads += 1
            if 10 <= self.reads < 40:  # about 1.5 s without frames
                time.sleep(0.05)
                raise SourceUnavailable("no RealSense camera found (unplugged)")
            time.sleep(1 / 15)
            return self.inner.read()

    port = free_port()
    c = Controller(port)
    try:
        source = Flaky()
        source.inner.open()
        server = Server(
            ServeConfig(
                model="astar",
                robot="testchair",
                goal=Pose2D(3.0, 0.0, 0.0),
                frames=40,
                deadline_s=0.3,
                status_period_s=0.2,
                zenoh=ZenohOptions(connect=[f"tcp/127.0.0.1:{port}"]),
            ),
            source,
        )
        assert server.run() == 0
        source.inner.close()
        assert c.wait_for(lambda: len(c.paths) >= 20, 10)
        assert any(s["state"] == "camera unavailable" and "unplugged" in s["reason"] for s in c.status)
        seqs = [m.seq for _, m in c.paths]
        stops = [i for i, s in enumerate(seqs) if s == 2**32 - 1]
        assert stops, "no stop while the camera was gone"
        assert {c.paths[i][1].code for i in stops} == {"deadline"}  # the watchdog's stops say so
        assert any(m.valid for _, m in c.paths[stops[-1] :]), "no valid path after the camera came back"
    finally:
        c.close()


def test_a_fixed_camera_mounting_is_used_and_bad_ones_are_one_line():
    import math as _math

    from s2p2_edge.calibration import parse_mount
    from s2p2_edge.safety import GuardedPlanner
    from s2p2_edge.planner import make_path_planner
    from s2p2_edge.sources import make_source
    from s2p2_edge.geometry import Pose2D

    mount = parse_mount("0.52,12,1")
    assert (mount.height, mount.pitch, mount.roll) == pytest.approx((0.52, _math.radians(12), _math.radians(1)))
    with make_source("synthetic:2") as src:
        frame = src.read()
    guard = GuardedPlanner(make_path_planner("astar", extrinsics=mount), overlap=False)
    assert guard.plan(frame, Pose2D(3.0, 0.0, 0.0)).extrinsics == mount  # not the frame's own mounting
    for bad in ("0.5", "a,b", "9,10", "0.5,nan"):
        with pytest.raises(ValueError, match="--mount"):
            parse_mount(bad)


def test_latency_starts_at_capture_on_the_host_clock_else_at_reading():
    from s2p2_edge.serve import latency_origin

    now = time.time_ns()
    assert latency_origin(now - 20_000_000, now) == now - 20_000_000  # a live frame, 20 ms old
    assert latency_origin(now - 3600 * 10**9, now) == now  # a recording made an hour ago
    assert latency_origin(now + 10**9, now) == now  # a clock ahead of ours


def test_status_says_which_mounting_serve_plans_with(controller, gmrpd):
    """Real D415 frames carry no mounting: serve fits the first frame's ground and tracks it, and says so on
    status; with --mount it says the fixed one."""
    proc = serve(controller.port, "--camera", f"dir:{gmrpd}", "--frames", 3, "--goal", "3,0,0", "--deadline", "2")
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    assert controller.wait_for(lambda: any(s.get("mounting", {}).get("frames", 0) >= 3 for s in controller.status), 10)
    mounting = [s["mounting"] for s in controller.status if s.get("mounting", {}).get("frames", 0) >= 3][-1]
    assert mounting["source"] == "tracked" and mounting["no_depth"] == 0
    height, pitch, roll = mounting["estimate"]
    assert 0.45 < height < 0.6 and 3.0 < pitch < 16.0 and abs(roll) < 3.0  # the D415 on the wheelchair
    assert mounting["misfits"] >= 1  # the three frames are three mountings: the others get their own ground
    controller.status.clear()
    proc = serve(
        controller.port,
        "--camera",
        f"dir:{gmrpd}",
        "--frames",
        1,
        "--goal",
        "3,0,0",
        "--deadline",
        "2",
        "--mount",
        "0.52,10",
    )
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    assert controller.wait_for(lambda: any("mounting" in s for s in controller.status), 10)
    assert controller.status[-1]["mounting"] == {"source": "fixed", "estimate": [0.52, 10.0, 0.0]}


@pytest.mark.parametrize("planner", ["dwa", "apf"])
def test_serve_runs_the_local_baselines_under_its_check(controller, planner):
    """The paper's local baselines (nav/) run in serve as any planner does: on the frame's costmap, every path
    checked, each message with its outcome code (APF's local minima come out as no_path or the fallback's)."""
    proc = serve(
        controller.port,
        "--planner",
        planner,
        "--camera",
        "synthetic:3",
        "--frames",
        8,
        "--goal",
        "3,0,0",
        "--deadline",
        "2",
    )
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    assert controller.wait_for(lambda: len([m for _, m in controller.paths if m.seq < 2**31]) >= 8, 10)
    frames = [m for _, m in controller.paths if m.seq < 2**31]
    assert {m.model for m in frames} == {planner}
    assert all(outcome_of(m.code) is not None and outcome_of(m.code).valid == m.valid for m in frames)
    assert any(m.valid and m.code == "ok" for m in frames)  # its own paths, checked and published
