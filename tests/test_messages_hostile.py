"""Goals, odometry and paths from a hostile network or a careless operator (issue 12): every reader raises
MessageError and nothing else, and accepts only finite, plausible, well-typed values."""

import json
import math
import random
import struct
import time

import pytest

from s2p2_edge.messages import (
    MAX_BODY_M,
    MAX_FRAME_ID_BYTES,
    MAX_INPUT_BYTES,
    MAX_STAMP_NS,
    MAX_WORLD_M,
    GoalMessage,
    MessageError,
    PathMessage,
    PoseMessage,
    _CdrWriter,
    decode_binary,
    decode_json,
    decode_ros_pose_stamped,
    encode_binary,
    encode_json,
    parse_goal,
    parse_odometry,
)

LEVEL = (0.0, 0.0, 0.0, 1.0)
CDR = "application/cdr"
CDR_POSE = "application/cdr;geometry_msgs/msg/PoseStamped"
CDR_ODOM = "application/cdr;nav_msgs/msg/Odometry"
JSON = "application/json"
ENCODINGS = [
    JSON,
    CDR,
    CDR_POSE,
    CDR_ODOM,
    "zenoh/bytes",
    "",
    "application/octet-stream",
    "text/plain;charset=utf-8",
    "application/cdr;sensor_msgs/msg/Imu",
    "application/json;s2p2/Goal/1",
    "APPLICATION/CDR",
    ";",
    "cdr;",
    "zenoh/bytes;nav_msgs/msg/Odometry",
    "application/cdr;geometry_msgs::msg::dds_::PoseStamped_",
    "x" * 300,
    "\udcff\x00",
    "application/cdr;" + "\u00e9" * 100,
]


def yaw_q(yaw):
    return (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))


def _header(w, sec, nanosec, frame_id, raw_frame):
    w.put("i", sec)
    w.put("I", nanosec)
    if raw_frame is None:
        w.string(frame_id)
    else:  # a string exactly as given, length prefix included
        w.put("I", len(raw_frame))
        w.buf += raw_frame


def pose_stamped(x=1.0, y=2.0, z=0.0, q=LEVEL, frame_id="map", sec=1, nanosec=2, raw_frame=None, tail=b""):
    w = _CdrWriter()
    _header(w, sec, nanosec, frame_id, raw_frame)
    w.put("d" * 7, x, y, z, *q)
    return b"\x00\x01\x00\x00" + bytes(w.buf) + tail


def odometry(x=12.3, y=-4.5, z=0.0, q=LEVEL, frame_id="odom", child="base_link", sec=1, nanosec=2, raw_frame=None):
    w = _CdrWriter()
    _header(w, sec, nanosec, frame_id, raw_frame)
    w.string(child)
    w.put("d" * 7, x, y, z, *q)
    w.put("d" * 36, *[0.01] * 36)
    w.put("d" * 6, 0.5, 0.0, 0.0, 0.0, 0.0, 0.1)
    w.put("d" * 36, *[0.02] * 36)
    return b"\x00\x01\x00\x00" + bytes(w.buf)


def goal_json(**kv):
    return json.dumps({"x": 3.0, "y": 0.5, "theta": 0.1, **kv}).encode()


def odom_json(**kv):
    return json.dumps({"x": 12.3, "y": -4.5, "theta": 1.0, "stamp_ns": 1_700_000_000_000_000_000, **kv}).encode()


def rejected(fn, payload, encoding, match=None):
    with pytest.raises(MessageError, match=match):
        fn(payload, encoding)


# --------------------------------------------------------------------------- the cases of issue 12


def test_issue_12_goals():
    rejected(parse_goal, b'{"x": 1' + b"0" * 400 + b', "y": 0}', JSON, "integer")  # was OverflowError
    rejected(parse_goal, b'{"x": 1' + b"0" * 400 + b'.0, "y": 0}', JSON, "range")
    rejected(parse_goal, b'{"x": 1e400, "y": 0}', JSON, "range")
    t = time.perf_counter()
    rejected(parse_goal, b"[" * 100_000 + b"]" * 100_000, JSON, "bytes")  # was RecursionError
    rejected(parse_goal, b"[" * 2000 + b"]" * 2000, JSON, "nests")  # within the size limit
    rejected(parse_goal, b'{"x": ' + b"[" * 1500 + b"]" * 1500 + b', "y": 1}', JSON)
    assert time.perf_counter() - t < 0.5
    rejected(parse_goal, b'{"x": true, "y": 0}', JSON, "numbers: x is a boolean")
    rejected(parse_goal, b'{"x": 1, "y": false}', JSON, "boolean")
    rejected(parse_goal, b'{"x": "3.0", "y": 0}', JSON, "numbers: x is a string")
    rejected(parse_goal, b'{"x": 1, "y": null}', JSON, "null")
    rejected(parse_goal, goal_json(theta=1e300), JSON, "theta")
    rejected(parse_goal, goal_json(theta="0.5"), JSON, "theta is a string")
    for q in (
        (0.0, 0.0, 0.0, 0.0),
        (0.0, 0.0, math.inf, 1.0),
        (-math.inf,) * 4,
        (0.0, 0.0, math.nan, 1.0),
        (0.0, 0.0, 0.0, 2.0),
        (0.0, 0.0, 0.0, 0.98),
    ):
        rejected(parse_goal, pose_stamped(q=q), CDR_POSE, "orientation")


def test_issue_12_odometry():
    for bad in (odom_json(x=True), odom_json(theta=False), odom_json(x="12.3"), odom_json(y=[1])):
        rejected(parse_odometry, bad, JSON, "numbers")
    rejected(parse_odometry, odom_json(x=1e300), JSON, "range")
    rejected(parse_odometry, odom_json(x=MAX_WORLD_M * 1.0001), JSON, "range")
    for stamp in (True, 1.7e18, "1700000000000000000", -1, MAX_STAMP_NS + 1):
        rejected(parse_odometry, odom_json(stamp_ns=stamp), JSON, "stamp_ns")
    # a nav_msgs/Odometry labelled application/cdr without a schema: decoded as an Odometry, not as a
    # PoseStamped (which read its child_frame_id as the position: x = -7.35e223)
    for enc in (CDR, CDR_ODOM, "", "zenoh/bytes", "application/cdr;nav_msgs::msg::dds_::Odometry_"):
        pose = parse_odometry(odometry(x=12.3, y=-4.5, q=yaw_q(0.5)), enc)
        assert (pose.x, pose.y, pose.stamp_ns) == (12.3, -4.5, 1_000_000_002)
        assert math.isclose(pose.theta, 0.5, abs_tol=1e-12)
    rejected(parse_odometry, odometry(), CDR_POSE, "labelled geometry_msgs/msg/PoseStamped but its content is a nav")
    rejected(parse_odometry, pose_stamped(), CDR_ODOM, "labelled nav_msgs/msg/Odometry but its content is a geom")
    rejected(parse_goal, odometry(), CDR, "not a goal")
    rejected(parse_goal, odometry(), "", "not a goal")
    rejected(parse_goal, pose_stamped(), CDR_ODOM, "not a goal")
    for q in ((0.0, 0.0, 0.0, 0.0), (math.nan, 0.0, 0.0, 1.0), (0.0, 0.0, 0.0, 1.02)):
        rejected(parse_odometry, odometry(q=q), CDR, "orientation")
        rejected(parse_odometry, pose_stamped(q=q), CDR, "orientation")
    rejected(parse_odometry, odometry(x=1e300), CDR, "range")
    rejected(parse_odometry, odometry(z=math.inf), CDR, "z")


def test_odometry_reads_what_rosbags_writes():
    rosbags = pytest.importorskip("rosbags.typesys")
    import numpy as np

    store = rosbags.get_typestore(rosbags.Stores.ROS2_HUMBLE)
    T = store.types
    header = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=1, nanosec=2), frame_id="odom")
    pose = T["geometry_msgs/msg/Pose"](
        position=T["geometry_msgs/msg/Point"](x=12.3, y=-4.5, z=0.0),
        orientation=T["geometry_msgs/msg/Quaternion"](*yaw_q(0.5)),
    )
    zero = T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
    msg = T["nav_msgs/msg/Odometry"](
        header=header,
        child_frame_id="base_link",
        pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.full(36, 0.01)),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](
            twist=T["geometry_msgs/msg/Twist"](linear=zero, angular=zero), covariance=np.zeros(36)
        ),
    )
    data = bytes(store.serialize_cdr(msg, "nav_msgs/msg/Odometry"))
    assert len(data) == len(odometry())  # the test's own builder has the same layout
    for enc in (CDR, CDR_ODOM, ""):
        got = parse_odometry(data, enc)
        assert (got.x, got.y, got.stamp_ns) == (12.3, -4.5, 1_000_000_002) and math.isclose(got.theta, 0.5)
    ps = bytes(
        store.serialize_cdr(
            T["geometry_msgs/msg/PoseStamped"](header=header, pose=pose), "geometry_msgs/msg/PoseStamped"
        )
    )
    assert ps == pose_stamped(12.3, -4.5, q=yaw_q(0.5), frame_id="odom")
    assert parse_odometry(ps, "") == PoseMessage(12.3, -4.5, parse_odometry(ps, CDR).theta, 1_000_000_002)


# --------------------------------------------------------------------------- the rules, one by one


def test_goal_json_keys_frames_and_bounds():
    rejected(parse_goal, b'{"x": 1, "y": 0, "thetta": 1.5}', JSON, "unknown key 'thetta'")
    rejected(parse_goal, b'{"x": 1, "y": 0, "x": 9}', JSON, "repeats")
    rejected(parse_goal, goal_json(frame="map"), JSON, "frame")
    rejected(parse_goal, goal_json(frame=1), JSON, "frame")
    rejected(parse_goal, goal_json(frame=None), JSON, "frame")
    assert parse_goal(goal_json(x=MAX_BODY_M, y=-MAX_BODY_M), JSON).x == MAX_BODY_M
    rejected(parse_goal, goal_json(x=MAX_BODY_M + 0.1), JSON, r"\|x\| <= 1000 m for a pb goal")
    g = parse_goal(goal_json(x=MAX_WORLD_M, y=-5e4, frame="world"), JSON)
    assert (g.x, g.y, g.frame) == (MAX_WORLD_M, -5e4, "world")
    rejected(parse_goal, goal_json(y=MAX_WORLD_M * 1.001, frame="world"), JSON, "world goal")
    assert parse_goal(b'{"x": 1, "y": 0}', JSON).theta == 0.0
    assert isinstance(parse_goal(b'{"x": 1, "y": -0}', JSON).y, float)


@pytest.mark.parametrize(
    "theta,expected",
    [
        (0.5, 0.5),
        (math.pi, math.pi),
        (-math.pi, math.pi),
        (1.5 * math.pi, -0.5 * math.pi),
        (4 * math.pi, 0.0),
        (-3.5 * math.pi, 0.5 * math.pi),
        (2 * math.pi + 0.25, 0.25),
    ],
)
def test_theta_is_normalised_to_minus_pi_pi(theta, expected):
    for parse, payload in ((parse_goal, goal_json(theta=theta)), (parse_odometry, odom_json(theta=theta))):
        got = parse(payload, JSON).theta
        assert -math.pi < got <= math.pi and math.isclose(got, expected, abs_tol=1e-12)


def test_theta_beyond_4_pi_is_rejected():
    rejected(parse_goal, goal_json(theta=4 * math.pi + 1e-9), JSON, "4 pi")
    rejected(parse_odometry, odom_json(theta=-13.0), JSON, "4 pi")


def test_odometry_json_keys():
    assert parse_odometry(odom_json(), JSON).stamp_ns == 1_700_000_000_000_000_000
    assert parse_odometry(b'{"x": 1, "y": 2, "theta": 0}', JSON) == PoseMessage(1.0, 2.0, 0.0, None)
    assert parse_odometry(b'{"x": 1, "y": 2, "theta": 0, "stamp_ns": null}', JSON).stamp_ns is None
    assert parse_odometry(odom_json(stamp_ns=0), JSON).stamp_ns == 0
    rejected(parse_odometry, b'{"x": 1, "y": 2}', JSON, "lacks 'theta'")
    rejected(parse_odometry, odom_json(vx=0.5), JSON, "unknown key 'vx'")


def test_cdr_goal_frames():
    for frame_id in ("map", "odom", "world", "/map"):
        assert parse_goal(pose_stamped(frame_id=frame_id), CDR).frame == "world"
    for frame_id in ("base_link", "base_footprint", "s2p2_projected_body", "/base_link"):
        assert parse_goal(pose_stamped(frame_id=frame_id), CDR).frame == "pb"
    # a frame serve cannot transform from is refused, not read as the robot's own frame (a world goal in
    # odom_combined would otherwise send the chair 3 m ahead)
    for frame_id in ("Map", "earth", "utm", "odom_combined", "camera_link", "map ", "//map"):
        rejected(parse_goal, pose_stamped(frame_id=frame_id), CDR, "not one serve knows")
    rejected(parse_goal, pose_stamped(frame_id=""), CDR, "frame_id is empty")
    rejected(parse_goal, pose_stamped(frame_id="/"), CDR, "frame_id is empty")
    assert parse_odometry(pose_stamped(frame_id=""), CDR).x == 1.0  # odometry ignores frame_id
    rejected(parse_goal, pose_stamped(x=MAX_BODY_M + 1, frame_id="base_link"), CDR, "pb goal")
    assert parse_goal(pose_stamped(x=MAX_BODY_M + 1, frame_id="map"), CDR).x == MAX_BODY_M + 1
    rejected(parse_goal, pose_stamped(x=MAX_WORLD_M + 1, frame_id="map"), CDR, "world goal")


def test_cdr_tilt():
    def rolled(angle):
        return (math.sin(angle / 2), 0.0, 0.0, math.cos(angle / 2))

    assert parse_goal(pose_stamped(q=rolled(0.3)), CDR).frame == "world"
    rejected(parse_goal, pose_stamped(q=rolled(0.4)), CDR, "tilted")
    rejected(parse_goal, pose_stamped(q=(0.0, 1.0, 0.0, 0.0)), CDR, "tilted")  # upside down
    rejected(parse_odometry, odometry(q=(0.0, math.sin(0.2), 0.0, math.cos(0.2))), CDR, "tilted")
    # a unit quaternion a little off 1 is normalised; the heading is still exact
    g = parse_goal(pose_stamped(q=tuple(v * 1.009 for v in yaw_q(1.0))), CDR)
    assert math.isclose(g.theta, 1.0, abs_tol=1e-12)


def test_cdr_layout_rules():
    good = pose_stamped()
    assert parse_goal(good, CDR) == GoalMessage(1.0, 2.0, 0.0, "world")
    assert parse_goal(good + b"\0\0\0", CDR).x == 1.0  # up to 3 bytes of padding
    rejected(parse_goal, good + b"\0\0\0\0", CDR)
    rejected(parse_goal, good + b"\0\0\1", CDR, "after its end")
    rejected(parse_goal, good[:-1], CDR_POSE, "truncated")
    rejected(parse_goal, b"\x00\x01\x00\x00\x01", CDR_POSE, "truncated")
    rejected(parse_goal, b"\x00\x00\x00\x00" + good[4:], CDR, "little-endian")  # big-endian CDR
    rejected(parse_goal, b"\x00\x01\x00\x01" + good[4:], CDR, "options")
    rejected(parse_goal, b"\x00\x07\x00\x00" + good[4:], CDR, "little-endian")  # PL_CDR2 etc.
    rejected(parse_goal, pose_stamped(raw_frame=b"map"), CDR)  # no NUL
    rejected(parse_goal, pose_stamped(raw_frame=b""), CDR, "NUL")
    rejected(parse_goal, pose_stamped(raw_frame=b"ma\0p\0"), CDR, "NUL")
    rejected(parse_goal, pose_stamped(raw_frame=b"\xff\xfe\0"), CDR, "UTF-8")
    rejected(parse_goal, pose_stamped(frame_id="map\n"), CDR, "control")
    rejected(parse_goal, pose_stamped(frame_id="b" * MAX_FRAME_ID_BYTES), CDR, "not one serve knows")
    rejected(parse_goal, pose_stamped(frame_id="b" * (MAX_FRAME_ID_BYTES + 1)), CDR, "long")
    rejected(parse_goal, pose_stamped(frame_id="bäse"), CDR, "not one serve knows")
    rejected(parse_goal, pose_stamped(nanosec=1_000_000_000), CDR, "stamp")
    rejected(parse_goal, pose_stamped(sec=-1), CDR, "stamp")
    rejected(parse_goal, good, "application/cdr;sensor_msgs/msg/Imu", "schema")
    assert parse_goal(good, "application/cdr;geometry_msgs::msg::dds_::PoseStamped_").x == 1.0
    assert parse_goal(good, "zenoh/bytes").x == 1.0 and parse_goal(good, "").x == 1.0
    assert decode_ros_pose_stamped(good) == (1.0, 2.0, 0.0, "map")
    with pytest.raises(MessageError):
        decode_ros_pose_stamped(odometry())


def test_json_framing_rules():
    assert parse_goal(goal_json(), "zenoh/bytes").x == 3.0
    assert parse_goal(goal_json(), "").x == 3.0
    assert parse_goal(goal_json(), "text/plain;charset=utf-8").x == 3.0
    assert parse_goal(b" \n" + goal_json() + b"\n", JSON).x == 3.0
    for top in (b"null", b'"x"', b"1", b"[]", b"true", b"{}"):
        rejected(parse_goal, top, JSON)
        rejected(parse_odometry, top, JSON)
    rejected(parse_goal, b'{"x": "\xff", "y": 0}', JSON, "UTF-8")
    rejected(parse_goal, goal_json().decode().encode("utf-16"), JSON, "UTF-8")
    rejected(parse_goal, b"\xef\xbb\xbf" + goal_json(), JSON, "JSON")
    rejected(parse_goal, b'{"x": Infinity, "y": 0}', JSON, "Infinity")
    rejected(parse_goal, b'{"x": -Infinity, "y": 0}', JSON, "Infinity")
    rejected(parse_goal, goal_json(), CDR, "not CDR")  # JSON labelled CDR: the content decides, the label lies
    rejected(parse_goal, pose_stamped(), JSON, "content is CDR")  # and CDR labelled JSON
    assert parse_goal(pose_stamped(), "zenoh/bytes;nav_msgs/msg/Path").frame == "world"  # a non-CDR label says nothing
    rejected(parse_goal, b" " * (MAX_INPUT_BYTES + 1), JSON, "bytes")


def test_anything_that_is_not_bytes_or_a_string_encoding():
    t = time.perf_counter()
    for fn in (parse_goal, parse_odometry):
        for data in ("{}", None, 10**10, [1], 1.5, object()):
            rejected(fn, data, JSON, "bytes")
        for enc in (None, 5, b"application/json", ["application/json"]):
            rejected(fn, goal_json(), enc, "encoding")
        rejected(fn, goal_json(), "application/cdr;" + "x" * 10_000, "encoding")
        rejected(fn, b"\0" * 10_000_000, CDR, "bytes")
    assert parse_goal(memoryview(goal_json()), JSON).x == 3.0
    assert parse_odometry(bytearray(odom_json()), JSON).x == 12.3
    for decode in (decode_json, decode_binary):
        for data in ("{}", None, 10**10):
            with pytest.raises(MessageError):
                decode(data)
    assert time.perf_counter() - t < 1.0


# --------------------------------------------------------------------------- fuzzing


def _mutations(rng, seed: bytes, count: int):
    """Truncations, bit flips, byte edits and splices of a valid message."""
    for n in range(len(seed) + 1):
        if n == len(seed) or rng.random() < 0.5:
            yield seed[:n]
    for _ in range(count):
        b = bytearray(seed)
        op = rng.randrange(6)
        if op == 0 and b:  # bit flips
            for _ in range(rng.randint(1, 8)):
                i = rng.randrange(len(b))
                b[i] ^= 1 << rng.randrange(8)
        elif op == 1 and b:  # random bytes overwritten
            for _ in range(rng.randint(1, 4)):
                b[rng.randrange(len(b))] = rng.randrange(256)
        elif op == 2:  # insert
            i = rng.randrange(len(b) + 1)
            b[i:i] = bytes(rng.randrange(256) for _ in range(rng.randint(1, 9)))
        elif op == 3 and b:  # delete
            i = rng.randrange(len(b))
            del b[i : i + rng.randint(1, 9)]
        elif op == 4:  # a hostile number, key or structure spliced in
            i = rng.randrange(len(b) + 1)
            b[i:i] = rng.choice(
                [
                    b"1e309",
                    b"-0",
                    b"1" * 30,
                    b"true",
                    b"null",
                    b'"',
                    b"\\",
                    b"[",
                    b"{",
                    b"}",
                    b"NaN",
                    b'"x":',
                    b",",
                    b"\xff",
                    b"\x00",
                    b"\xff\xff\xff\x7f",
                    b"\x00\x00\xf0\x7f",
                ]
            )
        else:  # an aligned double or length replaced by a hostile one
            if len(b) >= 12:
                i = rng.randrange(4, len(b) - 7) & ~3
                b[i : i + 8] = struct.pack(
                    "<d", rng.choice([math.nan, math.inf, -math.inf, 1e300, -1e300, 0.0, 5e-324, 1.0, -1.0])
                )
        yield bytes(b)


def _check_goal(g):
    assert isinstance(g, GoalMessage) and g.frame in ("pb", "world")
    limit = MAX_WORLD_M if g.frame == "world" else MAX_BODY_M
    assert all(type(v) is float and math.isfinite(v) for v in (g.x, g.y, g.theta))
    assert abs(g.x) <= limit and abs(g.y) <= limit and -math.pi < g.theta <= math.pi


def _check_pose(p):
    assert isinstance(p, PoseMessage)
    assert all(type(v) is float and math.isfinite(v) for v in (p.x, p.y, p.theta))
    assert abs(p.x) <= MAX_WORLD_M and abs(p.y) <= MAX_WORLD_M and -math.pi < p.theta <= math.pi
    assert p.stamp_ns is None or (type(p.stamp_ns) is int and 0 <= p.stamp_ns <= MAX_STAMP_NS)


def test_fuzz_goal_and_odometry_parsers_raise_only_message_error():
    rng = random.Random(12)
    seeds = [
        goal_json(),
        goal_json(frame="world"),
        odom_json(),
        b'{"x":1,"y":2,"theta":0}',
        pose_stamped(),
        pose_stamped(frame_id="base_link", q=yaw_q(2.0)),
        odometry(),
        odometry(child=""),
    ]
    cases = [bytes(rng.randrange(256) for _ in range(rng.randrange(0, 900))) for _ in range(300)]
    cases += [b"\x00\x01\x00\x00" + bytes(rng.randrange(256) for _ in range(rng.randrange(0, 800))) for _ in range(300)]
    for seed in seeds:
        cases += list(_mutations(rng, seed, 350))
    cases += [b"{" * n + b"}" * n for n in (1, 10, 17, 999, 5000)] + [b'{"x": ' * 300 + b"1" + b"}" * 300]
    accepted = 0
    start = time.perf_counter()
    for data in cases:
        for fn, check in ((parse_goal, _check_goal), (parse_odometry, _check_pose)):
            for enc in (rng.choice(ENCODINGS), rng.choice((JSON, CDR, ""))):
                try:
                    result = fn(data, enc)
                except MessageError as err:
                    assert str(err)
                    continue
                check(result)
                accepted += 1
    elapsed = time.perf_counter() - start
    assert len(cases) > 3000 and accepted > 0
    assert elapsed < 30, f"{4 * len(cases)} parses took {elapsed:.1f} s"


def _path(valid=True, age_ns=1_234_567):
    import numpy as np

    pts = np.stack([np.linspace(0.2, 5.0, 25), np.linspace(0, 1, 25), np.zeros(25)], axis=1).astype(np.float32)
    return PathMessage(
        seq=7,
        capture_ns=1_700_000_000_000_000_000,
        publish_ns=1_700_000_000_020_000_000,
        goal=(5.0, 1.0, 0.3),
        valid=valid,
        reason="" if valid else "blocked",
        model="i3rs:x.onnx",
        points=pts if valid else np.zeros((0, 3), np.float32),
        age_ns=age_ns,
    )


def test_fuzz_path_decoders_raise_only_message_error():
    import numpy as np

    rng = random.Random(8)
    unsafe = _path(False)
    unsafe.code = "unsafe"
    v3 = encode_binary(_path())
    v2 = v3[:4] + struct.pack("<H", 2) + v3[6:60] + v3[62:]
    v1 = v3[:4] + struct.pack("<H", 1) + v3[6:32] + v3[40:60] + v3[62:]
    assert decode_binary(v2).seq == decode_binary(v1).seq == 7  # the seeds are sound
    seeds = [encode_json(_path()), encode_json(unsafe), v3, v2, v1, encode_binary(unsafe)]
    cases = [bytes(rng.randrange(256) for _ in range(rng.randrange(0, 500))) for _ in range(200)]
    for seed in seeds:
        cases += list(_mutations(rng, seed, 400))
    cases += [
        b"[" * 100_000,
        b'{"schema": "s2p2/Path/1", "points": ' + b"[" * 50_000 + b"]" * 50_000 + b"}",
        b"S2P2\x02\x00\x01\x00" + b"\xff" * 52,
        b"S2P2\x04\x00" + v3[6:],
        b"\0" * 1_000_000,
    ]
    start = time.perf_counter()
    for data in cases:
        for decode in (decode_json, decode_binary):
            try:
                msg = decode(data)
            except MessageError as err:
                assert str(err)
                continue
            assert isinstance(msg, PathMessage) and isinstance(msg.valid, bool)
            assert msg.points.shape == (len(msg.points), 3) and np.isfinite(msg.points).all()
            assert msg.valid == (len(msg.points) > 0) and msg.age_ns >= -1
            assert all(isinstance(s, str) for s in (msg.reason, msg.model, msg.frame_id))
    assert time.perf_counter() - start < 30


def test_path_decoders_are_strict():
    d = json.loads(encode_json(_path()))
    for key, value in (
        ("seq", True),
        ("seq", -1),
        ("seq", "7"),
        ("age_ns", -2),
        ("age_ns", 1.5),
        ("valid", 1),
        ("reason", None),
        ("points", [[1, 2]]),
        ("points", [[1, 2, "3"]]),
        ("points", []),
        ("points", [[1e39, 0, 0]]),
        ("goal", {"x": 1, "y": 2}),
        ("capture_ns", 2**63),
        ("code", 5),
        ("code", "No Path"),
        ("code", "x" * 100),
    ):
        with pytest.raises(MessageError):
            decode_json(json.dumps({**d, key: value}).encode())
    assert decode_json(json.dumps({**d, "future_field": 1}).encode()).seq == 7  # extra keys are ignored
    v3 = bytearray(encode_binary(_path()))
    for offset, patch in (
        (6, b"\x03\x00"),
        (6, b"\x00\x00"),
        (32, struct.pack("<q", -2)),
        (62, struct.pack("<f", math.nan)),
        (40, struct.pack("<f", math.inf)),
        (60, struct.pack("<H", 1)),
    ):  # a code length the message does not hold
        bad = bytearray(v3)
        bad[offset : offset + len(patch)] = patch
        with pytest.raises(MessageError):
            decode_binary(bytes(bad))
    bad = bytearray(v3)
    bad[-19:-18] = b"\xff"  # inside frame_id: not UTF-8
    with pytest.raises(MessageError, match="UTF-8"):
        decode_binary(bytes(bad))
