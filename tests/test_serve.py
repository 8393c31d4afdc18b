"""serve end to end on loopback zenoh: serve in its own process, the test as the controller."""

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

zenoh = pytest.importorskip("zenoh")

from s2p2_edge.messages import decode_binary, decode_json  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Controller:
    """A zenoh peer listening on a loopback port, recording what the planner publishes."""

    def __init__(self, port: int, robot: str = "testchair") -> None:
        config = zenoh.Config()
        config.insert_json5("mode", '"peer"')
        config.insert_json5("scouting/multicast/enabled", "false")
        config.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
        self.session = zenoh.open(config)
        self.prefix = f"s2p2/{robot}"
        self.paths, self.status, self.alive, self.cdr = [], [], [], []
        self.lock = threading.Lock()
        self.subs = [
            self.session.declare_subscriber(f"{self.prefix}/path", self._on_path),
            self.session.declare_subscriber(f"{self.prefix}/status",
                                            lambda s: self.status.append(json.loads(s.payload.to_bytes()))),
            self.session.liveliness().declare_subscriber(f"{self.prefix}/alive",
                                                         lambda s: self.alive.append(str(s.kind))),
        ]

    def _on_path(self, sample):
        data, enc = sample.payload.to_bytes(), str(sample.encoding)
        if "cdr" in enc:
            self.cdr.append((enc, data))
            return
        msg = decode_json(data) if "json" in enc else decode_binary(data)
        with self.lock:
            self.paths.append((enc, msg))

    def send_goal(self, payload: bytes):
        self.session.put(f"{self.prefix}/goal", payload, encoding=zenoh.Encoding.APPLICATION_JSON)

    def wait_for(self, predicate, timeout=60.0):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if predicate():
                return True
            time.sleep(0.05)
        return False

    def close(self):
        for s in self.subs:
            s.undeclare()
        self.session.close()


def serve(port, *extra):
    cmd = [sys.executable, "-m", "s2p2_edge", "serve", "--robot", "testchair", "--connect",
           f"tcp/127.0.0.1:{port}", *map(str, extra)]
    return subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=dict(os.environ))


@pytest.fixture
def controller():
    port = free_port()
    c = Controller(port)
    c.port = port
    yield c
    c.close()


def test_every_frame_gets_a_path_in_order(controller):
    proc = serve(controller.port, "--camera", "synthetic:3", "--frames", 15, "--goal", "3.5,0,0",
                 "--encoding", "s2p2-binary", "--deadline", "5")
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
    assert any(m.valid for m in frames)
    assert controller.status and {"state", "latency_ms", "dropped_frames", "model", "provider"} <= \
        set(controller.status[-1])


def test_goals_over_zenoh_and_malformed_goals(controller):
    proc = serve(controller.port, "--camera", "synthetic:3", "--frames", 400, "--realtime", "--fps", 15)
    try:
        assert controller.wait_for(lambda: any(s["state"] == "no goal" for s in controller.status), 60)
        assert not controller.paths  # no goal: no path
        controller.send_goal(b'{"x": 1, "y": NaN}')
        controller.send_goal(b'{"x": 50, "y": 0}')
        controller.send_goal(b"garbage")
        assert controller.wait_for(lambda: sum("goal rejected" in s["note"] for s in controller.status) >= 3, 20)
        notes = " ".join(s["note"] for s in controller.status)
        assert "NaN" in notes and "outside the planner's range" in notes and "not valid JSON" in notes
        controller.send_goal(b'{"x": 3.0, "y": 0.5, "theta": 0.2}')
        assert controller.wait_for(lambda: any(m.goal == pytest.approx((3.0, 0.5, 0.2), abs=1e-6)
                                               for _, m in controller.paths), 30)
        assert controller.alive and controller.alive[0] == "SampleKind.PUT"
    finally:
        proc.send_signal(signal.SIGTERM)
        t0 = time.monotonic()
        proc.wait(timeout=20)
    assert proc.returncode == 0 and time.monotonic() - t0 < 5  # clean shutdown on SIGTERM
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
    r = subprocess.run([sys.executable, "-m", "s2p2_edge", "serve", "--goal", "1,2", "--camera", "synthetic"],
                       capture_output=True, text=True, cwd=REPO, timeout=60)
    assert r.returncode == 2 and "x,y,theta" in r.stderr and "Traceback" not in r.stderr
    r = subprocess.run([sys.executable, "-m", "s2p2_edge", "serve", "--model", "/nope.onnx", "--goal", "1,0,0"],
                       capture_output=True, text=True, cwd=REPO, timeout=60)
    assert r.returncode == 2 and "does not exist" in r.stderr and "Traceback" not in r.stderr


def test_serve_from_a_recording_with_ros2_paths_and_profile(controller, tmp_path):
    rosbags = pytest.importorskip("rosbags.typesys")
    store = rosbags.get_typestore(rosbags.Stores.ROS2_HUMBLE)
    rec = tmp_path / "run.db3"
    r = subprocess.run([sys.executable, "-m", "s2p2_edge", "record", "--camera", "synthetic:5", "--frames", "8",
                        "--out", str(rec)], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert r.returncode == 0, r.stderr
    profile = tmp_path / "profile.jsonl"
    proc = serve(controller.port, "--camera", f"file:{rec}", "--goal", "3,0,0", "--encoding", "ros2",
                 "--profile-out", profile, "--deadline", "5")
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
    proc = serve(controller.port, "--camera", "synthetic:3", "--frames", 4, "--realtime", "--fps", 1,
                 "--goal", "3,0,0", "--deadline", "0.3")
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    stops = [m for _, m in controller.paths if not m.valid and "stop" in m.reason]
    assert len(stops) >= 2 and all(len(m.points) == 0 for m in stops)
