"""Path and goal messages: our schema (JSON and binary) and ROS 2 CDR, read back by an independent library."""

import json
import math
import struct

import numpy as np
import pytest

from s2p2_edge.messages import (
    AGE_UNKNOWN,
    MessageError,
    PathMessage,
    decode_binary,
    decode_json,
    decode_ros_pose_stamped,
    encode_binary,
    encode_json,
    encode_ros_path,
    parse_goal,
)


def _msg(valid=True):
    pts = np.stack([np.linspace(0.2, 5.0, 25), np.linspace(0, 1, 25), np.zeros(25)], axis=1).astype(np.float32)
    return PathMessage(
        seq=42,
        capture_ns=1_700_000_000_123_456_789,
        publish_ns=1_700_000_000_200_000_000,
        goal=(5.0, 1.0, 0.3),
        valid=valid,
        reason="" if valid else "blocked",
        model="i3rs:x.onnx",
        points=pts if valid else np.zeros((0, 3), np.float32),
    )


@pytest.mark.parametrize("valid", [True, False])
def test_own_schema_round_trips(valid):
    msg = _msg(valid)
    for enc, dec in ((encode_json, decode_json), (encode_binary, decode_binary)):
        back = dec(enc(msg))
        assert (back.seq, back.capture_ns, back.publish_ns, back.valid, back.reason, back.model) == (
            msg.seq,
            msg.capture_ns,
            msg.publish_ns,
            msg.valid,
            msg.reason,
            msg.model,
        )
        np.testing.assert_allclose(back.goal, msg.goal, rtol=1e-6)
        np.testing.assert_allclose(back.points, msg.points, atol=1e-5)
        assert len(back.points) == (25 if valid else 0)
    # binary layout version 3: a 62-byte header (60 in version 2, before code; 52 in version 1, before age_ns)
    assert len(encode_binary(_msg(True))) == 62 + 25 * 12 + len("i3rs:x.onnx") + len("s2p2_projected_body")


def test_the_outcome_code_round_trips_and_older_layouts_decode_without_it():
    msg = _msg(False)
    msg.code, msg.reason = "unsafe", "path rejected: segment 3 crosses an obstacle"
    assert decode_json(encode_json(msg)).code == "unsafe" == json.loads(encode_json(msg))["code"]
    v3 = encode_binary(msg)
    assert decode_binary(v3).code == "unsafe"
    # version 2 (no code): the same without len(code) and the code's bytes
    v2 = v3[:4] + struct.pack("<H", 2) + v3[6:60] + v3[62 : -len("unsafe")]
    old = decode_binary(v2)
    assert old.code == "" and old.reason == msg.reason and old.model == msg.model and old.age_ns == msg.age_ns
    d = json.loads(encode_json(msg))
    del d["code"]
    assert decode_json(json.dumps(d).encode()).code == ""
    # a code this version does not know (a newer serve) is kept; anything that is not a code is refused
    msg.code = "some_future_outcome"
    assert decode_binary(encode_binary(msg)).code == "some_future_outcome"
    for bad in ("Unsafe", "no path", "x" * 65, "unsafe\n", "ünsafe", "a;b"):
        msg.code = bad
        for enc, dec in ((encode_json, decode_json), (encode_binary, decode_binary)):
            with pytest.raises(MessageError, match="not an outcome code"):
                dec(enc(msg))


def test_outcomes_say_which_codes_carry_a_path():
    from s2p2_edge.outcomes import VALID, Outcome, outcome_of

    assert {o.value for o in VALID} == {"ok", "shortened", "fallback", "goal_moved"}
    assert outcome_of("deadline") is Outcome.DEADLINE and not Outcome.DEADLINE.valid and Outcome.OK.valid
    assert outcome_of("a newer one") is None and str(Outcome.NO_PATH) == "no_path"


def test_age_ns_round_trips_and_old_messages_decode_with_age_unknown():
    msg = _msg(True)
    msg.age_ns = 23_456_789
    assert decode_json(encode_json(msg)).age_ns == 23_456_789
    assert decode_binary(encode_binary(msg)).age_ns == 23_456_789
    assert json.loads(encode_json(msg))["age_ns"] == 23_456_789
    assert PathMessage(1, 2, 3, (0.0, 0.0, 0.0), False).age_ns == 0  # serve fills it in
    # a version 1 binary message (no age_ns), as old recordings hold it
    v3 = encode_binary(msg)
    v1 = v3[:4] + struct.pack("<H", 1) + v3[6:32] + v3[40:60] + v3[62:]  # no age_ns, no len(code) (code '')
    old = decode_binary(v1)
    assert old.age_ns == AGE_UNKNOWN == -1 and old.seq == 42 and old.valid and old.model == "i3rs:x.onnx"
    np.testing.assert_allclose(old.points, msg.points)
    np.testing.assert_allclose(old.goal, msg.goal, rtol=1e-6)
    # an s2p2/Path/1 JSON message from before age_ns
    d = json.loads(encode_json(msg))
    del d["age_ns"]
    assert decode_json(json.dumps(d).encode()).age_ns == AGE_UNKNOWN


def test_malformed_paths_are_rejected():
    for bad in (b"", b"S2P2", encode_binary(_msg())[:-3], b"XXXX" + encode_binary(_msg())[4:]):
        with pytest.raises(MessageError):
            decode_binary(bad)
    with pytest.raises(MessageError):
        decode_json(b'{"schema": "other"}')


def test_ros_path_cdr_reads_back_with_rosbags():
    rosbags = pytest.importorskip("rosbags.typesys")
    store = rosbags.get_typestore(rosbags.Stores.ROS2_HUMBLE)
    msg = _msg(True)
    path = store.deserialize_cdr(encode_ros_path(msg), "nav_msgs/msg/Path")
    assert path.header.frame_id == "s2p2_projected_body"
    assert path.header.stamp.sec == 1_700_000_000 and path.header.stamp.nanosec == 123_456_789
    assert len(path.poses) == 25
    xyz = np.array([[p.pose.position.x, p.pose.position.y, p.pose.position.z] for p in path.poses])
    np.testing.assert_allclose(xyz, msg.points, atol=1e-6)
    q = path.poses[-1].pose.orientation
    assert math.isclose(2 * math.atan2(q.z, q.w), 0.3, abs_tol=1e-9)
    stop = store.deserialize_cdr(encode_ros_path(_msg(False)), "nav_msgs/msg/Path")
    assert len(stop.poses) == 0  # a stop: an empty path


def test_goals_json_and_cdr():
    g = parse_goal(json.dumps({"x": 3.0, "y": -1.0, "theta": 0.5}).encode(), "application/json")
    assert (g.x, g.y, g.theta, g.frame) == (3.0, -1.0, 0.5, "pb")
    assert parse_goal(b'{"x": 1, "y": 2, "frame": "world"}', "application/json").frame == "world"
    rosbags = pytest.importorskip("rosbags.typesys")
    store = rosbags.get_typestore(rosbags.Stores.ROS2_HUMBLE)
    T = store.types
    pose = T["geometry_msgs/msg/PoseStamped"](
        header=T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=1, nanosec=2), frame_id="map"),
        pose=T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=4.0, y=0.5, z=0.0),
            orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(0.35), w=math.cos(0.35)),
        ),
    )
    data = store.serialize_cdr(pose, "geometry_msgs/msg/PoseStamped")
    x, y, yaw, frame = decode_ros_pose_stamped(bytes(data))
    assert (x, y, frame) == (4.0, 0.5, "map") and math.isclose(yaw, 0.7, abs_tol=1e-9)
    assert parse_goal(bytes(data), "application/cdr").frame == "world"


@pytest.mark.parametrize(
    "payload,reason",
    [
        (b"not json", "not valid JSON"),
        (b'{"y": 1}', "lacks"),
        (b'{"x": "a", "y": 1}', "numbers"),
        (b'{"x": NaN, "y": 1}', "NaN"),
        (b'{"x": 1, "y": 1, "frame": "moon"}', "frame"),
        (b"[1, 2]", "JSON object"),
    ],
)
def test_bad_goals_say_why(payload, reason):
    with pytest.raises(MessageError, match=reason):
        parse_goal(payload, "application/json")


def test_every_outcome_code_is_documented_and_every_documented_code_exists():
    import re
    from pathlib import Path

    from s2p2_edge.outcomes import Outcome

    doc = (Path(__file__).resolve().parents[1] / "docs" / "messages.md").read_text()
    table = doc[doc.index("### Outcome codes") :]
    table = table[: table.index("\n\n", table.index("| code |"))]
    rows = [line.split("|")[1:3] for line in table.splitlines() if line.startswith("| `")]
    documented = {code: valid.strip() for cell, valid in rows for code in re.findall(r"`([a-z_]+)`", cell)}
    assert set(documented) == {o.value for o in Outcome}
    assert all((documented[o.value] == "yes") == o.valid for o in Outcome)


def test_echo_counts_a_valid_path_only_while_its_frame_is_young():
    """echo's line for each path sample, as a controller must judge it: valid and younger than the deadline,
    valid but stale, invalid, malformed, or a payload it cannot read."""
    import numpy as np

    from s2p2_edge.echo import describe_path
    from s2p2_edge.messages import PathMessage, get_codec

    codec = get_codec("s2p2-json")
    points = np.tile(np.array([[1.0, 0.5, 0.0]], np.float32), (25, 1))

    def path(valid, age_ns):
        return codec.encode(
            PathMessage(
                seq=4,
                capture_ns=1,
                publish_ns=2,
                goal=(3.0, 0.0, 0.0),
                valid=valid,
                reason="" if valid else "unsafe",
                model="m",
                age_ns=age_ns,
                points=points if valid else np.zeros((0, 3), np.float32),
            )
        )

    line, fresh = describe_path(path(True, 100_000_000), codec.encoding, 0.3)
    assert fresh and line.startswith("path 4: VALID -> (1.00, 0.50) age 100 ms")
    assert describe_path(path(True, 400_000_000), codec.encoding, 0.3) == (
        "path 4: STALE -> (1.00, 0.50) age 400 ms",
        False,
    )
    assert describe_path(path(True, -1), codec.encoding, 0.3)[1] is False  # a publisher that does not say
    assert describe_path(path(False, 0), codec.encoding, 0.3) == ("path 4: invalid age 0 ms unsafe", False)
    assert describe_path(b"{not json", codec.encoding, 0.3)[0].startswith("path: malformed")
    assert describe_path(b"\x00" * 7, "application/octet-stream", 0.3) == (
        "path: 7 bytes of application/octet-stream",
        False,
    )
