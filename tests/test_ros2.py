"""ROS 2 without a bridge (s2p2_edge.ros2): rmw_zenoh's keys, attachments and graph tokens, byte-exact against
rmw_zenoh's design document, and serve's ROS 2 profile end to end on loopback, as an rmw_zenoh node checks it."""

import json
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from s2p2_edge import ros2
from s2p2_edge.errors import UsageError
from s2p2_edge.messages import (
    DIAGNOSTIC_WARN,
    MessageError,
    PathMessage,
    decode_ros_path,
    encode_ros_diagnostics,
    encode_ros_path,
)
from s2p2_edge.ros2 import Attachment, NodeName, QoS, Ros2Options

REPO = __import__("pathlib").Path(__file__).resolve().parents[1]

# rmw_zenoh's docs/design.md: the talker of its example (domain 2, std_msgs/String on /chatter, keep last 7)
STRING_HASH = "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
TALKER_ZID = "8b20917502ee955ac4476e0266340d5c"
TALKER_PUBLISHER = (
    f"@ros2_lv/2/{TALKER_ZID}/0/10/MP/%/%/talker/%chatter/std_msgs::msg::dds_::String_/{STRING_HASH}/::,7:,:,:,,"
)
# The Jazzy hashes the issue quotes (recomputed below, and by rosbags)
PATH_HASH = "RIHS01_1957a5bb3cee5da65c4e52e52b65a93df227efce4c20f8458b36e73066ca334b"
POSE_STAMPED_HASH = "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8"
ODOMETRY_HASH = "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0"


@pytest.fixture
def with_string(monkeypatch):
    monkeypatch.setitem(ros2.MESSAGES, "std_msgs/msg/String", [("data", "string")])


def test_type_hashes_are_rep_2011s(with_string):
    assert ros2.type_hash("std_msgs/msg/String") == STRING_HASH
    assert ros2.type_hash("nav_msgs/msg/Path") == PATH_HASH
    assert ros2.type_hash("geometry_msgs/msg/PoseStamped") == POSE_STAMPED_HASH
    assert ros2.type_hash("nav_msgs/msg/Odometry") == ODOMETRY_HASH
    rosbags = pytest.importorskip("rosbags.typesys")
    store = rosbags.get_typestore(rosbags.Stores.ROS2_JAZZY)  # an independent implementation
    for name in ros2.MESSAGES:
        assert ros2.type_hash(name) == store.hash_rihs01(name), name


def test_keys_and_tokens_are_the_design_documents(with_string):
    assert (
        ros2.topic_key(0, "/chatter", "std_msgs/msg/String") == f"0/chatter/std_msgs::msg::dds_::String_/{STRING_HASH}"
    )
    assert (
        ros2.topic_key(0, "/s2p2/path/", "nav_msgs/msg/Path") == f"0/s2p2/path/nav_msgs::msg::dds_::Path_/{PATH_HASH}"
    )
    talker = NodeName(2, TALKER_ZID, 0, "talker")
    assert talker.token() == f"@ros2_lv/2/{TALKER_ZID}/0/0/NN/%/%/talker"
    assert talker.entity_token(10, "MP", "/chatter", "std_msgs/msg/String", QoS(depth=7)) == TALKER_PUBLISHER
    node = NodeName(0, "abc", 3, "s2p2_edge", namespace="/chair7")
    assert node.entity_token(5, "MS", "/goal_pose", "geometry_msgs/msg/PoseStamped", QoS(depth=5)) == (
        f"@ros2_lv/0/abc/3/5/MS/%/%chair7/s2p2_edge/%goal_pose/geometry_msgs::msg::dds_::PoseStamped_/"
        f"{POSE_STAMPED_HASH}/::,5:,:,:,,"
    )
    assert ros2.qos_field(QoS(depth=42)) == "::,:,:,:,,"  # all rmw_zenoh's defaults: nothing written
    assert ros2.qos_field(QoS(depth=1, reliable=False, transient_local=True)) == "2:1:,1:,:,:,,"


def test_the_attachment_is_33_bytes_little_endian():
    att = Attachment(1, 1_766_000_000_123_456_789, bytes(range(16)))
    fixed = "010000000000000015cdb2b8a417821810000102030405060708090a0b0c0d0e0f"
    assert att.to_bytes().hex() == fixed and len(att.to_bytes()) == Attachment.SIZE
    assert int.from_bytes(bytes.fromhex("15cdb2b8a4178218"), "little") == 1_766_000_000_123_456_789
    assert Attachment.from_bytes(bytes.fromhex(fixed)) == att
    for bad, why in (
        (None, "no attachment"),
        (b"\x01" * 20, "20 bytes"),
        (bytes.fromhex(fixed[:32] + "08" + fixed[34:]), "8 bytes"),
    ):
        with pytest.raises(ValueError, match=why):
            Attachment.from_bytes(bad)


def test_the_gid_is_xxh3_128_of_the_token():
    xxhash = pytest.importorskip("xxhash")
    gid = ros2.gid(TALKER_PUBLISHER)
    assert len(gid) == 16 and gid == xxhash.xxh3_128_digest(TALKER_PUBLISHER.encode())[::-1]  # canonical is big-endian
    assert gid != ros2.gid(TALKER_PUBLISHER.replace("talker", "listener"))


@pytest.mark.parametrize(
    "bad",
    [
        dict(domain_id=233),
        dict(domain_id=-1),
        dict(node="9lives"),
        dict(node="a/b"),
        dict(path_topic="/s2p2//path"),
        dict(goal_topic="/goal pose"),
        dict(odom_topic="/s2p2/path"),
        dict(status_topic="/**"),
    ],
)
def test_ros2_options_refuse_what_ros_would(bad):
    with pytest.raises(UsageError):
        Ros2Options(**bad)
    assert Ros2Options(path_topic="s2p2/path").path_topic == "/s2p2/path"


def test_ros_path_and_diagnostics_read_back():
    msg = PathMessage(
        seq=3,
        capture_ns=1_766_000_000_000_000_123,
        publish_ns=0,
        goal=(3.0, 0.5, 0.2),
        valid=True,
        reason="",
        model="i3rs",
        points=[(0.1 * i, 0.02 * i, 0.0) for i in range(1, 26)],
    )
    stamp, frame_id, points = decode_ros_path(encode_ros_path(msg))
    assert stamp == msg.capture_ns and frame_id == msg.frame_id and np.allclose(points, msg.points)
    for corrupt in (
        b"",
        encode_ros_path(msg)[:-9],
        encode_ros_path(msg) + b"\x01\x02\x03\x04\x05",
        b"\x00\x01\x00\x00" + b"\xff" * 40,
    ):
        with pytest.raises(MessageError):
            decode_ros_path(corrupt)
    rosbags = pytest.importorskip("rosbags.typesys")
    store = rosbags.get_typestore(rosbags.Stores.ROS2_JAZZY)
    data = encode_ros_diagnostics(
        5_000_000_001,
        "s2p2_edge: planner",
        DIAGNOSTIC_WARN,
        "blocked: no path",
        "chair7",
        {"state": "blocked", "published": "12"},
    )
    array = store.deserialize_cdr(data, "diagnostic_msgs/msg/DiagnosticArray")
    (status,) = array.status
    assert (array.header.stamp.sec, array.header.stamp.nanosec) == (5, 1)
    assert (status.level, status.name, status.message, status.hardware_id) == (
        DIAGNOSTIC_WARN,
        "s2p2_edge: planner",
        "blocked: no path",
        "chair7",
    )
    assert [(v.key, v.value) for v in status.values] == [("state", "blocked"), ("published", "12")]


# --------------------------------------------------------------------------------------------------------
# End to end: serve --ros2 on loopback, seen by a peer that checks what an rmw_zenoh subscriber would


class RosPeer:
    """What an rmw_zenoh node on this host sees: the graph (``@ros2_lv/<domain>/**``), serve's path and
    diagnostics on their exact keys, each sample checked as rmw_zenoh_cpp does (attachment present) and more
    (sequence from 1 without gaps, GID of the publisher's token)."""

    def __init__(self, port: int, domain: int = 0) -> None:
        import zenoh

        config = zenoh.Config()
        config.insert_json5("mode", '"peer"')
        config.insert_json5("scouting/multicast/enabled", "false")
        config.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
        self.session = zenoh.open(config)
        self.domain, self.lock = domain, threading.Lock()
        self.tokens: dict[str, str] = {}  # token -> PUT / DELETE
        self.paths, self.attachments, self.diagnostics, self.problems = [], [], [], []
        path_key = self.path_key = ros2.topic_key(domain, "/s2p2/path", "nav_msgs/msg/Path")
        diag_key = ros2.topic_key(domain, "/diagnostics", "diagnostic_msgs/msg/DiagnosticArray")
        self.subs = [
            self.session.liveliness().declare_subscriber(f"@ros2_lv/{domain}/**", self._on_token, history=True),
            self.session.declare_subscriber(path_key, self._on_path),
            self.session.declare_subscriber(
                diag_key,
                lambda s: self.diagnostics.append(s.payload.to_bytes()) if str(s.key_expr) == diag_key else None,
            ),  # not our own wildcard puts
        ]

    def _on_token(self, sample) -> None:
        with self.lock:
            self.tokens[str(sample.key_expr)] = str(sample.kind).split(".")[-1]

    def _on_path(self, sample) -> None:
        if str(sample.key_expr) != self.path_key:  # the test's own wildcard puts, delivered locally
            return
        try:
            att = Attachment.from_bytes(sample.attachment.to_bytes() if sample.attachment is not None else None)
            stamp, frame_id, points = decode_ros_path(sample.payload.to_bytes())
        except (ValueError, MessageError) as err:
            with self.lock:
                self.problems.append(str(err))
            return
        if sample.encoding is not None and str(sample.encoding) not in ("zenoh/bytes", ""):
            self.problems.append(f"an encoding: {sample.encoding}")
        with self.lock:
            self.attachments.append(att)
            self.paths.append((stamp, frame_id, points))

    def publisher_token(self, topic: str) -> str | None:
        mangled = "/" + topic.replace("/", "%") + "/"
        with self.lock:
            found = [t for t, kind in self.tokens.items() if "/MP/" in t and mangled in t and kind == "PUT"]
        return found[0] if found else None

    def wait_for(self, predicate, timeout=60.0) -> bool:
        from zenoh_peer import wait_until

        return wait_until(predicate, timeout)

    def send_goal(self, x: float, y: float, yaw: float, frame_id: str = "base_link", seq: int = 1) -> None:
        """As RViz's 2D Goal Pose over rmw_zenoh: CDR PoseStamped, no encoding, the attachment."""
        from test_serve import _ros_pose_stamped

        key = ros2.topic_key(self.domain, "/goal_pose", "geometry_msgs/msg/PoseStamped")
        att = Attachment(seq, time.time_ns(), bytes(16)).to_bytes()
        self.session.put(key, _ros_pose_stamped(x, y, yaw, frame_id), attachment=att)

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()
        self.session.close()


def test_serve_speaks_rmw_zenoh_end_to_end():
    pytest.importorskip("zenoh")
    pytest.importorskip("xxhash")
    rosbags = pytest.importorskip("rosbags.typesys")
    from zenoh_peer import free_port

    port = free_port()
    peer = RosPeer(port)
    cmd = [
        sys.executable,
        "-m",
        "s2p2_edge",
        "serve",
        "--robot",
        "testchair",
        "--ros2",
        "--connect",
        f"tcp/127.0.0.1:{port}",
        "--camera",
        "synthetic:3",
        "--realtime",
        "--fps",
        10,
        "--frames",
        600,
    ]
    proc = subprocess.Popen(list(map(str, cmd)), cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        # the graph: serve's node, its publishers and subscriptions
        assert peer.wait_for(lambda: peer.publisher_token("/s2p2/path") is not None, 60), peer.tokens
        node = [t for t, kind in peer.tokens.items() if "/NN/" in t]
        assert len(node) == 1 and node[0].endswith("/NN/%/%/s2p2_edge")
        token = peer.publisher_token("/s2p2/path")
        assert token.endswith(f"/MP/%/%/s2p2_edge/%s2p2%path/nav_msgs::msg::dds_::Path_/{PATH_HASH}/::,1:,:,:,,")
        assert peer.wait_for(
            lambda: any(
                "/MS/" in t and "%goal_pose/geometry_msgs::msg::dds_::PoseStamped_/" + POSE_STAMPED_HASH in t
                for t in list(peer.tokens)
            ),
            10,
        ), peer.tokens
        assert peer.wait_for(
            lambda: any(
                "/MS/" in t and "%odom/nav_msgs::msg::dds_::Odometry_/" + ODOMETRY_HASH in t for t in list(peer.tokens)
            ),
            10,
        ), peer.tokens
        # no goal yet: no path. Goals put on wildcards that cover serve's goal keys reach its subscribers
        # (and pass a router's access control, which matches put keys by inclusion): they are refused.
        assert peer.wait_for(lambda: len(peer.diagnostics) >= 1, 30) and not peer.paths
        from test_serve import _ros_pose_stamped

        wild = _ros_pose_stamped(2.0, 1.0, 0.0, "base_link")
        for key in (
            "**",
            "0/**",
            "0/*/geometry_msgs::msg::dds_::PoseStamped_/*",
            "s2p2/*/goal",
            "$*2p2/testchair/goal",
        ):
            peer.session.put(key, wild, attachment=Attachment(1, time.time_ns(), bytes(16)).to_bytes())
        store = rosbags.get_typestore(rosbags.Stores.ROS2_JAZZY)

        def rejected() -> str:
            status = store.deserialize_cdr(peer.diagnostics[-1], "diagnostic_msgs/msg/DiagnosticArray").status[0]
            return {v.key: v.value for v in status.values}.get("rejected", "")

        assert peer.wait_for(lambda: "wildcard puts are refused" in rejected(), 20), rejected()
        time.sleep(0.5)
        assert not peer.paths, "a wildcard goal steered serve"
        # RViz's 2D Goal Pose steers serve: paths that end at the goal
        peer.send_goal(3.0, -0.5, 0.3)
        assert peer.wait_for(
            lambda: any(len(p) == 25 and np.hypot(*(p[-1, :2] - (3.0, -0.5))) < 0.6 for _, _, p in list(peer.paths)), 30
        )
        # zenoh-bridge-ros2dds's form (raw CDR, no encoding, no attachment) on the s2p2 goal topic steers it too
        peer.session.put("s2p2/testchair/goal", _ros_pose_stamped(2.5, 0.8, 0.0, "base_link"))
        assert peer.wait_for(
            lambda: any(
                len(p) == 25 and np.hypot(*(p[-1, :2] - (2.5, 0.8))) < 0.6 for _, _, p in list(peer.paths)[-5:]
            ),
            30,
        )
        # echo --ros2 reads it as a ROS node would: in the graph, no gaps, fresh
        echo = subprocess.run(
            [
                sys.executable,
                "-m",
                "s2p2_edge",
                "echo",
                "--ros2",
                "--mode",
                "client",
                "--connect",
                f"tcp/127.0.0.1:{port}",
                "--seconds",
                "3",
                "--deadline",
                "1",
            ],
            cwd=REPO,
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert echo.returncode == 0, echo.stderr
        lines = [x for x in echo.stdout.splitlines() if x.startswith("path")]
        # (the first may have a gap: echo joined mid-stream); a blocked frame's stop is a Path with no poses
        assert len(lines) >= 5 and all("[" not in x for x in lines[1:]), echo.stdout
        assert sum("VALID -> (" in x for x in lines) >= len(lines) // 2, echo.stdout
        # the status as diagnostics
        assert peer.wait_for(lambda: len(peer.diagnostics) >= 2, 30)
        status = store.deserialize_cdr(peer.diagnostics[-1], "diagnostic_msgs/msg/DiagnosticArray").status[0]
        values = {v.key: v.value for v in status.values}
        assert status.name == "s2p2_edge: planner" and status.hardware_id == "testchair" and "state" in values
    finally:
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err[-2000:]
    assert not peer.problems, peer.problems[:5]
    seqs = [a.sequence for a in peer.attachments]
    assert seqs[0] == 1 and seqs == list(range(1, len(seqs) + 1))  # from 1, none lost on loopback
    assert {a.gid for a in peer.attachments} == {ros2.gid(token)}  # the GID rmw_zenoh derives from the token
    # serve gone: its tokens go with it
    assert peer.wait_for(lambda: all(kind == "DELETE" for t, kind in peer.tokens.items() if "s2p2_edge" in t), 20)
    peer.close()


def test_the_path_check_flags_what_a_ros_node_would_drop_or_distrust():
    from types import SimpleNamespace as S

    options = Ros2Options()
    check = ros2.RosPathCheck(options)
    token = NodeName(0, "abc", 0, "s2p2_edge").entity_token(1, "MP", options.path_topic, "nav_msgs/msg/Path", QoS(1))
    msg = PathMessage(
        seq=1,
        capture_ns=1,
        publish_ns=0,
        goal=(3.0, 0.0, 0.0),
        valid=True,
        reason="",
        model="m",
        points=[(0.1 * i, 0.0, 0.0) for i in range(1, 26)],
    )
    payload = S(to_bytes=lambda: encode_ros_path(msg))

    def sample(seq, gid, key=check.key, kind="SampleKind.PUT", data=payload):
        att = None if seq is None else S(to_bytes=lambda: Attachment(seq, 0, gid).to_bytes())
        return S(attachment=att, payload=data, key_expr=key, kind=kind)

    assert check.on_sample(sample(None, b""))[0].startswith("dropped: no attachment")
    note, got, trusted = check.on_sample(sample(1, ros2.gid(token)))
    assert "not in the graph" in note and got is not None and not trusted
    check.on_token(S(key_expr=token, kind="SampleKind.PUT"))
    assert check.on_sample(sample(2, ros2.gid(token)))[::2] == ("2", True)
    note, _, trusted = check.on_sample(sample(5, ros2.gid(token)))
    assert "sequence 2 -> 5" in note and not trusted
    # a put on a wildcard that covers the key, or a delete, is not a path, whatever it carries
    for bad in (
        sample(6, ros2.gid(token), key="**"),
        sample(6, ros2.gid(token), key="0/s2p2/**"),
        sample(6, ros2.gid(token), kind="SampleKind.DELETE"),
    ):
        note, got, trusted = check.on_sample(bad)
        assert note.startswith("dropped") and got is None and not trusted, note
    check.on_token(S(key_expr=token.replace("/MP/", "/MP/").replace("s2p2_edge", "*"), kind="SampleKind.PUT"))
    check.on_token(S(key_expr=token, kind="SampleKind.DELETE"))
    assert "not in the graph" in check.on_sample(sample(6, ros2.gid(token)))[0]
    assert check.on_sample(sample(7, ros2.gid(token), data=S(to_bytes=lambda: b"\x00\x01\x00\x00\x01")))[0].startswith(
        "malformed"
    )
    nan = PathMessage(
        seq=1,
        capture_ns=1,
        publish_ns=0,
        goal=(3.0, 0.0, 0.0),
        valid=True,
        reason="",
        model="m",
        points=[(float("nan"), 0.0, 0.0)] * 25,
    )
    assert "not finite" in check.on_sample(sample(8, ros2.gid(token), data=S(to_bytes=lambda: encode_ros_path(nan))))[0]


def _cli(*args, env=None):
    import os

    return subprocess.run(
        [sys.executable, "-m", "s2p2_edge", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=REPO,
        env={**os.environ, **(env or {})},
    )


@pytest.mark.parametrize(
    "args, env, fragment",
    [
        (["--ros-domain-id", 233], None, "domain id"),
        ([], {"ROS_DOMAIN_ID": "seven"}, "ROS_DOMAIN_ID"),
        (["--ros-goal-topic", "/goal pose"], None, "not a ROS 2 name"),
        (["--ros-odom-topic", "/s2p2/path"], None, "must differ"),
        (["--ros-node", "2fast"], None, "node name"),
    ],
)
def test_ros2_user_mistakes_are_one_line(args, env, fragment):
    r = _cli("serve", "--camera", "synthetic", "--ros2", *args, env=env)
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr[-2000:]
    lines = [x for x in r.stderr.splitlines() if x.strip()]
    assert len(lines) == 1 and fragment in lines[0], r.stderr
