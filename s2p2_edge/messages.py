"""Messages between the planner and the motion controller: paths out, goals in.

Paths, two encodings (chosen by serve's ``--encoding``):

* ``s2p2``: our own schema ``s2p2/Path/1``, as JSON (zenoh encoding ``application/json;s2p2/Path/1``)
  or as the fixed little-endian binary layout below (``application/octet-stream;s2p2/Path/1``)::

      offset  size  field
      0       4     magic b"S2P2"
      4       2     version (uint16) = 1
      6       2     flags (uint16): bit 0 = valid
      8       8     seq (uint64)
      16      8     capture_ns (int64): the frame's capture time, ns since the Unix epoch
      24      8     publish_ns (int64): when the message was published, same clock
      32      12    goal x, y (m), theta (rad) (3 x float32), projected body frame
      44      2     n points (uint16): 25 when valid, 0 when not
      46      2     len(reason), 48: len(model), 50: len(frame_id) (uint16 each)
      52      12 n  points x, y, z (float32, metres, body frame)
      ...           reason, model, frame_id (UTF-8, in that order)

  A stop that serve sends on its deadline has seq ``STOP_SEQ`` (2^32 - 1). JSON carries the same fields: ``schema, seq, capture_ns, publish_ns, frame_id, goal {x, y, theta},
  valid, reason, model, points [[x, y, z] x 25]`` (``points`` is empty when not valid).

* ``ros2``: ``nav_msgs/msg/Path`` in CDR (little endian, with the 4-byte encapsulation header), as
  zenoh-bridge-ros2dds forwards it to a ROS 2 graph; encoding ``application/cdr;nav_msgs/msg/Path``.
  An invalid path (a stop) is a Path with no poses, the ROS convention for "do not move".

Goals: JSON ``{"x": m, "y": m, "theta": rad, "frame": "pb" | "world"}`` (frame optional, ``pb`` by
default) or CDR ``geometry_msgs/msg/PoseStamped``, told apart by the sample's encoding.

Odometry (the robot's pose in the world frame, for world goals and routes): JSON ``{"x": m, "y": m,
"theta": rad, "stamp_ns": int}`` (``stamp_ns`` optional: the time of the pose, ns since the Unix
epoch; kept for logs: serve judges freshness by the arrival time, since the controller's clock and the
planner's need not agree), CDR ``geometry_msgs/msg/PoseStamped`` or CDR
``nav_msgs/msg/Odometry`` (its ``pose.pose``; the encoding's schema says which), e.g. from
zenoh-bridge-ros2dds.
"""

from __future__ import annotations

import json
import math
import struct
from dataclasses import dataclass, field

import numpy as np

from .errors import S2P2Error

SCHEMA = "s2p2/Path/1"
MAGIC = b"S2P2"
_HEADER = struct.Struct("<4sHHQqq3fHHHH")
FRAME_ID = "s2p2_projected_body"
#: The sequence number of stop messages serve sends when its deadline passes (not tied to a frame).
STOP_SEQ = 2**32 - 1


class MessageError(S2P2Error):
    """A message that does not parse or holds values the planner cannot accept."""


@dataclass
class PathMessage:
    seq: int
    capture_ns: int
    publish_ns: int
    goal: tuple[float, float, float]
    valid: bool
    reason: str = ""
    model: str = ""
    points: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.float32))
    frame_id: str = FRAME_ID


# --------------------------------------------------------------------------- our schema


def encode_json(msg: PathMessage) -> bytes:
    pts = np.asarray(msg.points, dtype=np.float64).reshape(-1, 3) if msg.valid else np.zeros((0, 3))
    return json.dumps({
        "schema": SCHEMA, "seq": msg.seq, "capture_ns": msg.capture_ns, "publish_ns": msg.publish_ns,
        "frame_id": msg.frame_id, "goal": dict(zip(("x", "y", "theta"), map(float, msg.goal))), "valid": msg.valid,
        "reason": msg.reason, "model": msg.model, "points": [[round(v, 5) for v in p] for p in pts.tolist()],
    }).encode()


def decode_json(data: bytes) -> PathMessage:
    try:
        d = json.loads(data)
        if d.get("schema") != SCHEMA:
            raise MessageError(f"not an {SCHEMA} message")
        pts = np.asarray(d["points"], dtype=np.float32).reshape(-1, 3)
        return PathMessage(seq=int(d["seq"]), capture_ns=int(d["capture_ns"]), publish_ns=int(d["publish_ns"]),
                           goal=(float(d["goal"]["x"]), float(d["goal"]["y"]), float(d["goal"]["theta"])),
                           valid=bool(d["valid"]), reason=str(d["reason"]), model=str(d["model"]), points=pts,
                           frame_id=str(d["frame_id"]))
    except (ValueError, KeyError, TypeError) as err:
        raise MessageError(f"malformed {SCHEMA} JSON: {err}") from None


def encode_binary(msg: PathMessage) -> bytes:
    pts = np.asarray(msg.points, dtype="<f4").reshape(-1, 3) if msg.valid else np.zeros((0, 3), "<f4")
    reason, model, frame = (s.encode() for s in (msg.reason, msg.model, msg.frame_id))
    head = _HEADER.pack(MAGIC, 1, 1 if msg.valid else 0, msg.seq, msg.capture_ns, msg.publish_ns, *msg.goal,
                        len(pts), len(reason), len(model), len(frame))
    return head + pts.tobytes() + reason + model + frame


def decode_binary(data: bytes) -> PathMessage:
    if len(data) < _HEADER.size:
        raise MessageError(f"binary path message too short ({len(data)} bytes)")
    magic, version, flags, seq, cap, pub, gx, gy, gt, n, lr, lm, lf = _HEADER.unpack_from(data)
    if magic != MAGIC or version != 1:
        raise MessageError("not an s2p2/Path/1 binary message")
    off = _HEADER.size
    if len(data) != off + 12 * n + lr + lm + lf:
        raise MessageError("binary path message has the wrong length")
    pts = np.frombuffer(data, dtype="<f4", count=3 * n, offset=off).reshape(n, 3).copy()
    off += 12 * n
    reason, model, frame = (data[a:b].decode() for a, b in ((off, off + lr), (off + lr, off + lr + lm),
                                                             (off + lr + lm, off + lr + lm + lf)))
    return PathMessage(seq, cap, pub, (gx, gy, gt), bool(flags & 1), reason, model, pts, frame)


# --------------------------------------------------------------------------- CDR (ROS 2)


class _CdrWriter:
    """Little-endian CDR with alignment relative to the start of the payload (after the encapsulation)."""

    def __init__(self) -> None:
        self.buf = bytearray()

    def _align(self, n: int) -> None:
        self.buf += b"\0" * (-len(self.buf) % n)

    def put(self, fmt: str, *values) -> None:
        size = struct.calcsize("<" + fmt[0])
        self._align(size)
        self.buf += struct.pack("<" + fmt, *values)

    def string(self, text: str) -> None:
        raw = text.encode() + b"\0"
        self.put("I", len(raw))
        self.buf += raw

    def header(self, stamp_ns: int, frame_id: str) -> None:
        self.put("i", stamp_ns // 1_000_000_000)
        self.put("I", stamp_ns % 1_000_000_000)
        self.string(frame_id)


class _CdrReader:
    def __init__(self, data: bytes) -> None:
        if len(data) < 4 or data[:2] != b"\x00\x01":
            raise MessageError("not little-endian CDR (expected the encapsulation header 00 01 00 00)")
        self.data, self.pos = data[4:], 0

    def get(self, fmt: str):
        size = struct.calcsize("<" + fmt[0])
        self.pos += -self.pos % size
        values = struct.unpack_from("<" + fmt, self.data, self.pos)
        self.pos += struct.calcsize("<" + fmt)
        return values

    def string(self) -> str:
        (n,) = self.get("I")
        raw = self.data[self.pos:self.pos + n]
        if len(raw) != n:
            raise MessageError("CDR string runs past the end of the message")
        self.pos += n
        return raw.rstrip(b"\0").decode()


def encode_ros_path(msg: PathMessage) -> bytes:
    """nav_msgs/msg/Path (header.stamp = the capture time); an invalid path has no poses."""
    w = _CdrWriter()
    w.header(msg.capture_ns, msg.frame_id)
    pts = np.asarray(msg.points, dtype=np.float64).reshape(-1, 3) if msg.valid else np.zeros((0, 3))
    w.put("I", len(pts))
    for i, (x, y, z) in enumerate(pts):
        w.header(msg.capture_ns, msg.frame_id)
        w.put("ddd", x, y, z)
        # orientation: along the path (towards the next node; the last node keeps the goal's heading)
        yaw = math.atan2(pts[i + 1][1] - y, pts[i + 1][0] - x) if i + 1 < len(pts) else msg.goal[2]
        w.put("dddd", 0.0, 0.0, math.sin(yaw / 2.0), math.cos(yaw / 2.0))
    return b"\x00\x01\x00\x00" + bytes(w.buf)


def decode_ros_pose_stamped(data: bytes) -> tuple[float, float, float, str]:
    """geometry_msgs/msg/PoseStamped CDR -> (x, y, yaw, frame_id)."""
    x, y, yaw, frame, _ = _decode_ros_pose(data, odometry=False)
    return x, y, yaw, frame


def _decode_ros_pose(data: bytes, odometry: bool) -> tuple[float, float, float, str, int]:
    """PoseStamped or nav_msgs/msg/Odometry CDR -> (x, y, yaw, frame_id, stamp_ns)."""
    name = "nav_msgs/msg/Odometry" if odometry else "geometry_msgs/msg/PoseStamped"
    try:
        r = _CdrReader(data)
        sec, = r.get("i")
        nanosec, = r.get("I")
        frame = r.string()
        if odometry:
            r.string()  # child_frame_id
        x, y, _ = r.get("ddd")
        qx, qy, qz, qw = r.get("dddd")
    except (struct.error, UnicodeDecodeError):
        raise MessageError(f"truncated or corrupt {name}") from None
    yaw = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
    return x, y, yaw, frame, sec * 1_000_000_000 + nanosec


# --------------------------------------------------------------------------- goals


@dataclass(frozen=True)
class GoalMessage:
    x: float
    y: float
    theta: float
    frame: str = "pb"  # 'pb' (projected body frame) or 'world'


def parse_goal(data: bytes, encoding: str) -> GoalMessage:
    """A goal sample (JSON or CDR PoseStamped by its encoding) -> GoalMessage, or a MessageError saying why."""
    if "cdr" in encoding:
        x, y, theta, frame_id = decode_ros_pose_stamped(bytes(data))
        frame = "world" if frame_id in ("map", "odom", "world") else "pb"
    else:
        try:
            d = json.loads(bytes(data))
            if not isinstance(d, dict):
                raise MessageError("a goal is a JSON object with x, y and theta")
            x, y, theta = float(d["x"]), float(d["y"]), float(d.get("theta", 0.0))
            frame = str(d.get("frame", "pb"))
        except json.JSONDecodeError as err:
            raise MessageError(f"goal is not valid JSON: {err.msg}") from None
        except KeyError as missing:
            raise MessageError(f"goal lacks {missing}") from None
        except (TypeError, ValueError):
            raise MessageError("goal values must be numbers") from None
    if not all(math.isfinite(v) for v in (x, y, theta)):
        raise MessageError("goal holds NaN or infinite values")
    if frame not in ("pb", "world"):
        raise MessageError(f"goal frame must be 'pb' or 'world', got '{frame}'")
    return GoalMessage(x, y, theta, frame)


# --------------------------------------------------------------------------- odometry


@dataclass(frozen=True)
class PoseMessage:
    """The robot's pose in the world frame (metres, radians) and when it held (ns since the Unix epoch, or
    None when the message did not say)."""

    x: float
    y: float
    theta: float
    stamp_ns: int | None = None


def parse_odometry(data: bytes, encoding: str) -> PoseMessage:
    """An odometry sample (JSON, CDR PoseStamped or CDR nav_msgs/Odometry, by its encoding) -> PoseMessage,
    or a MessageError saying why."""
    stamp: int | None
    if "cdr" in encoding:
        x, y, theta, _, stamp = _decode_ros_pose(bytes(data), odometry="Odometry" in encoding)
    else:
        try:
            d = json.loads(bytes(data))
            if not isinstance(d, dict):
                raise MessageError("odometry is a JSON object with x, y and theta")
            x, y, theta = float(d["x"]), float(d["y"]), float(d["theta"])
            stamp = int(d["stamp_ns"]) if d.get("stamp_ns") is not None else None
        except json.JSONDecodeError as err:
            raise MessageError(f"odometry is not valid JSON: {err.msg}") from None
        except KeyError as missing:
            raise MessageError(f"odometry lacks {missing}") from None
        except (TypeError, ValueError, OverflowError):
            raise MessageError("odometry values must be numbers") from None
    if not all(math.isfinite(v) for v in (x, y, theta)):
        raise MessageError("odometry holds NaN or infinite values")
    return PoseMessage(x, y, theta, stamp)
