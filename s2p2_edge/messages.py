"""Messages between the planner and the motion controller: paths out, goals and odometry in.

Everything read from the network is hostile until checked: :func:`parse_goal`, :func:`parse_odometry`,
:func:`decode_json`, :func:`decode_binary` and :func:`decode_ros_pose_stamped` raise
:class:`MessageError` and nothing else, whatever the bytes and whatever the encoding string (a zenoh
callback that raised anything else would die silently). The rules and their bounds are listed in
docs/messages.md ("Validation") and are the constants below.

Paths, in the encodings of the codec table :data:`CODECS` (chosen by serve's ``--encoding``; the
built-in ones below):

* ``s2p2``: our own schema ``s2p2/Path/1``, as JSON (zenoh encoding ``application/json;s2p2/Path/1``)
  or as the fixed little-endian binary layout below (``application/octet-stream;s2p2/Path/1``),
  layout version 3 (62-byte header)::

      offset  size  field
      0       4     magic b"S2P2"
      4       2     version (uint16) = 3
      6       2     flags (uint16): bit 0 = valid, the other bits 0
      8       8     seq (uint64)
      16      8     capture_ns (int64): the frame's capture time, ns since the Unix epoch
      24      8     publish_ns (int64): when the message was published, same clock
      32      8     age_ns (int64): the frame's age at publication (publish time minus the moment serve
                    read the frame), ns; -1 = unknown
      40      12    goal x, y (m), theta (rad) (3 x float32), projected body frame
      52      2     n points (uint16): 25 when valid, 0 when not
      54      2     len(reason), 56: len(model), 58: len(frame_id), 60: len(code) (uint16 each)
      62      12 n  points x, y, z (float32, metres, body frame)
      ...           reason, model, frame_id, code (UTF-8, in that order)

  ``code`` is the outcome in a word (:class:`s2p2_edge.outcomes.Outcome`). Version 2 is the same without
  ``len(code)`` and the code (a 60-byte header, points at 60); version 1 (old recordings) also without
  ``age_ns``: goal at 32, n at 44, the lengths at 46, 48, 50 and the points at 52. :func:`decode_binary`
  reads all three; a version 2 or 1 message decodes with code '', a version 1 one with ``age_ns`` = -1
  (``AGE_UNKNOWN``).

  A stop that serve sends on its deadline has seq ``STOP_SEQ`` (2^32 - 1). JSON carries the same
  fields: ``schema, seq, capture_ns, publish_ns, age_ns, frame_id, goal {x, y, theta}, valid, reason,
  code, model, points [[x, y, z] x 25]`` (``points`` is empty when not valid; a message without ``age_ns``
  decodes with -1, one without ``code`` with '').

* ``ros2``: ``nav_msgs/msg/Path`` in CDR (little endian, with the 4-byte encapsulation header), as
  zenoh-bridge-ros2dds forwards it to a ROS 2 graph; encoding ``application/cdr;nav_msgs/msg/Path``.
  An invalid path (a stop) is a Path with no poses, the ROS convention for "do not move". It has no
  field for ``age_ns`` (nor ``seq``, ``reason``, ``model``).

Goals: JSON ``{"x": m, "y": m, "theta": rad, "frame": "pb" | "world"}`` (``theta`` optional, 0 by
default; ``frame`` optional, ``pb`` by default; no other keys) or CDR ``geometry_msgs/msg/PoseStamped``.

Odometry (the robot's pose in the world frame, for world goals and routes): JSON ``{"x": m, "y": m,
"theta": rad, "stamp_ns": int}`` (``stamp_ns`` optional: the time of the pose, ns since the Unix
epoch; kept for logs: serve judges freshness by the arrival time, since the controller's clock and the
planner's need not agree), CDR ``geometry_msgs/msg/PoseStamped`` or CDR ``nav_msgs/msg/Odometry``
(its ``pose.pose``), e.g. from zenoh-bridge-ros2dds.

JSON or CDR is told by the content: CDR starts with its encapsulation's 00, JSON never does. The
encoding may say so too (a MIME type the codec table gives a form: ``application/json``,
``application/cdr``); one that contradicts the content is rejected; any other (``zenoh/bytes`` or none,
as rmw_zenoh and zenoh-bridge-ros2dds send, ``application/octet-stream``, ``text/plain``...) says
nothing. Which CDR type is told by the topic (the ROS 2 keys of ``s2p2_edge.ros2`` name it), the
encoding's schema (``application/cdr;nav_msgs/msg/Odometry``) and the content's exact length; a schema
that contradicts the content is rejected.
"""

from __future__ import annotations

import json
import math
import struct
from dataclasses import dataclass, field
from typing import Callable, cast

import numpy as np

from .errors import S2P2Error
from .registry import Registry

SCHEMA = "s2p2/Path/1"
MAGIC = b"S2P2"
#: The binary layout :func:`encode_binary` writes; :func:`decode_binary` also reads version 1.
BINARY_VERSION = 3
_HEADER_V1 = struct.Struct("<4sHHQqq3fHHHH")  # 52 bytes, no age
_HEADER_V2 = struct.Struct("<4sHHQqqq3fHHHH")  # 60 bytes, no code
_HEADER = struct.Struct("<4sHHQqqq3fHHHHH")  # 62 bytes, version 3
#: The most characters of an outcome code (s2p2_edge.outcomes) a message may carry.
MAX_CODE_CHARS = 64
FRAME_ID = "s2p2_projected_body"
#: The sequence number of stop messages serve sends when its deadline passes (not tied to a frame).
STOP_SEQ = 2**32 - 1
#: ``age_ns`` of a message that did not say (binary version 1, JSON without ``age_ns``).
AGE_UNKNOWN = -1

# -- validation bounds (docs/messages.md, "Validation") --------------------------------------------------
#: Largest goal or odometry payload (a PoseStamped is about 80 bytes, an Odometry about 720, JSON < 200).
MAX_INPUT_BYTES = 4096
#: Largest s2p2/Path/1 JSON message decode_json reads (25 points take about 1 KiB).
MAX_PATH_JSON_BYTES = 65536
#: |x|, |y|, |z| of a world-frame pose (odometry, world goals), metres.
MAX_WORLD_M = 1e5
#: |x|, |y|, |z| of a projected-body-frame goal, metres (serve then checks its planning window).
MAX_BODY_M = 1e3
#: |theta| before it is normalised to (-pi, pi], radians.
MAX_ABS_THETA = 4.0 * math.pi
#: A quaternion is a unit quaternion when | |q| - 1 | is at most this.
MAX_QUATERNION_NORM_ERROR = 0.01
#: The largest roll/pitch tilt (the angle between the pose's z axis and the world's), radians (20 deg).
MAX_TILT_RAD = 0.35
#: The longest CDR frame_id / child_frame_id, bytes (without the NUL terminator).
MAX_FRAME_ID_BYTES = 256
#: stamp_ns must lie in 0 .. 2100-01-01T00:00:00Z.
MAX_STAMP_NS = 4_102_444_800 * 1_000_000_000
#: CDR frame_ids that make a goal a world goal, and those that make it a projected-body-frame goal (a
#: leading "/" is ignored); any other frame_id is refused: serve cannot transform from frames it does not know.
WORLD_FRAME_IDS = ("map", "odom", "world")
BODY_FRAME_IDS = ("base_link", "base_footprint", FRAME_ID)
_MAX_ENCODING_CHARS = 256
_MAX_JSON_CONTAINERS = 16  # "[" and "{" in a goal / odometry payload (one object is enough)
_MAX_INT_DIGITS = 20  # a JSON integer longer than this is rejected before int() sees it

POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
ODOMETRY = "nav_msgs/msg/Odometry"
_SCHEMAS = {
    name: kind
    for kind in (POSE_STAMPED, ODOMETRY)
    for name in (
        kind,
        kind.replace("/msg/", "/"),
        kind.replace("/msg/", "::msg::dds_::") + "_",
        kind.replace("/msg/", "::msg::"),
    )
}
# What can still escape from the standard library on hostile input; turned into MessageError at the
# public functions (belt and braces: the checks below are meant to catch everything first).
_PARSE_ERRORS = (ValueError, TypeError, KeyError, IndexError, OverflowError, RecursionError, struct.error)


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
    #: The frame's age when the message was published: publish time minus the moment serve read the frame,
    #: ns (serve fills it in); ``AGE_UNKNOWN`` (-1) when a decoded message did not carry it.
    age_ns: int = 0
    #: The outcome in a word (s2p2_edge.outcomes.Outcome: ``ok``, ``fallback``, ``unsafe``, ``deadline``...);
    #: '' when a decoded message did not carry it (from before codes).
    code: str = ""


# --------------------------------------------------------------------------- checks shared by every reader


def _show(value: object, limit: int = 40) -> str:
    """A value for an error message: repr, cut short (hostile strings can be long or odd)."""
    text = ascii(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _kind(value: object) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "a boolean"
    return cast("dict[type, str]", {str: "a string", list: "an array", dict: "an object"}).get(
        type(value), type(value).__name__
    )


def _payload(data: object, what: str, limit: int | None) -> bytes:
    """The sample's bytes, refused before any parsing when they are not bytes or more than ``limit``."""
    if isinstance(data, memoryview):
        size = data.nbytes
    elif isinstance(data, (bytes, bytearray)):
        size = len(data)
    else:  # never bytes(data): bytes(10**10) would allocate 10 GB
        raise MessageError(f"{what} must be bytes, not {type(data).__name__}")
    if limit is not None and size > limit:
        raise MessageError(f"{what} is {size} bytes, more than the {limit} allowed")
    return bytes(data)


def _finite(value: float, what: str, name: str) -> float:
    if not math.isfinite(value):
        raise MessageError(f"{what} {name} is {value}: NaN and infinite values are not accepted")
    return value


def _within(value: float, limit: float, what: str, name: str, where: str) -> float:
    _finite(value, what, name)
    if abs(value) > limit:
        raise MessageError(f"{what} {name} = {value:.6g} m is out of range (|{name}| <= {limit:g} m {where})")
    return value


def _heading(theta: float, what: str) -> float:
    """A finite angle of at most 4 pi, normalised to (-pi, pi]."""
    _finite(theta, what, "theta")
    if abs(theta) > MAX_ABS_THETA:
        raise MessageError(f"{what} theta = {theta:.6g} rad is out of range (|theta| <= 4 pi)")
    wrapped = math.remainder(theta, math.tau)
    return math.pi if wrapped <= -math.pi else wrapped


def _stamp(value: object, what: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise MessageError(f"{what} stamp_ns must be an integer, not {_kind(value)}")
    if not 0 <= value <= MAX_STAMP_NS:
        raise MessageError(f"{what} stamp_ns = {value} is out of range (0 .. {MAX_STAMP_NS}, year 2100)")
    return value


def _yaw(qx: float, qy: float, qz: float, qw: float, what: str) -> float:
    """The heading of a finite, unit, nearly level quaternion."""
    if not all(math.isfinite(v) for v in (qx, qy, qz, qw)):
        raise MessageError(f"{what} orientation holds NaN or infinite values")
    norm = math.hypot(qx, qy, qz, qw)
    if not abs(norm - 1.0) <= MAX_QUATERNION_NORM_ERROR:
        raise MessageError(
            f"{what} orientation is not a unit quaternion (norm {norm:.6g}, expected 1 "
            f"within {MAX_QUATERNION_NORM_ERROR:g})"
        )
    qx, qy, qz, qw = qx / norm, qy / norm, qz / norm, qw / norm
    tilt = math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (qx * qx + qy * qy))))
    if tilt > MAX_TILT_RAD:
        raise MessageError(
            f"{what} orientation is tilted {math.degrees(tilt):.1f} deg from level (at most "
            f"{math.degrees(MAX_TILT_RAD):.0f} deg): not a pose of a wheelchair"
        )
    return math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))


# --------------------------------------------------------------------------- strict JSON


def _load_json(raw: bytes, what: str, max_containers: int | None) -> object:
    """json.loads, strict: UTF-8 only, no NaN/Infinity, no integer of more than 20 digits, no number that
    overflows a float, no repeated key, no nesting that recurses deeply."""
    if max_containers is not None and raw.count(b"[") + raw.count(b"{") > max_containers:
        raise MessageError(f"{what} is not a flat JSON object: it nests arrays or objects")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as err:
        raise MessageError(f"{what} is not valid JSON: not UTF-8 (byte {err.start})") from None

    def constant(name: str) -> float:
        raise MessageError(f"{what} holds {name}: NaN and infinite values are not accepted")

    def integer(digits: str) -> int:
        if len(digits.lstrip("-")) > _MAX_INT_DIGITS:
            raise MessageError(f"{what} holds an integer of {len(digits)} digits: out of range")
        return int(digits)

    def real(digits: str) -> float:
        value = float(digits)
        if not math.isfinite(value):
            raise MessageError(f"{what} holds {_show(digits, 24)}: out of the range of a float")
        return value

    def pairs(items: list[tuple[str, object]]) -> dict:
        out: dict = {}
        for key, value in items:
            if key in out:
                raise MessageError(f"{what} repeats the key {_show(key)}")
            out[key] = value
        return out

    try:
        return json.loads(text, parse_constant=constant, parse_int=integer, parse_float=real, object_pairs_hook=pairs)
    except json.JSONDecodeError as err:
        raise MessageError(f"{what} is not valid JSON: {err.msg} (character {err.pos})") from None
    except RecursionError:
        raise MessageError(f"{what} is not valid JSON for it: nested too deep") from None


def _json_object(value: object, what: str, required: tuple[str, ...], optional: tuple[str, ...]) -> dict:
    if not isinstance(value, dict):
        raise MessageError(
            f"a {what} is a JSON object with {', '.join(required)}"
            + (f" (and optionally {', '.join(optional)})" if optional else "")
        )
    unknown = sorted(k for k in value if k not in required and k not in optional)
    if unknown:
        raise MessageError(
            f"{what} has unknown key {_show(unknown[0])} (the keys are {', '.join(sorted(required + optional))})"
        )
    for key in required:
        if key not in value:
            raise MessageError(f"{what} lacks '{key}'")
    return value


def _json_number(d: dict, key: str, what: str) -> float:
    value = d[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise MessageError(f"{what} values must be numbers: {key} is {_kind(value)}")
    return _finite(float(value), what, key)  # ints have at most 20 digits: no OverflowError


def _json_int(d: dict, key: str, what: str, low: int, high: int) -> int:
    value = d[key]
    if isinstance(value, bool) or not isinstance(value, int):
        raise MessageError(f"{what} {key} must be an integer, not {_kind(value)}")
    if not low <= value <= high:
        raise MessageError(f"{what} {key} = {value} is out of range ({low} .. {high})")
    return value


def _json_str(d: dict, key: str, what: str) -> str:
    if not isinstance(d[key], str):
        raise MessageError(f"{what} {key} must be a string, not {_kind(d[key])}")
    return d[key]


# --------------------------------------------------------------------------- encodings


def _split_encoding(encoding: str) -> tuple[str, str]:
    """A zenoh encoding string -> (its MIME type, lower-case, and its schema)."""
    mime, _, schema = encoding.partition(";")
    return mime.strip().lower(), schema.strip()


def _classify(encoding: object, raw: bytes) -> tuple[str, str | None]:
    """-> ("json" | "cdr", the CDR type the encoding's schema names, or None when it names none)."""
    if not isinstance(encoding, str):
        raise MessageError(f"the encoding must be a string, not {type(encoding).__name__}")
    if len(encoding) > _MAX_ENCODING_CHARS:
        raise MessageError(f"unsupported encoding of {len(encoding)} characters")
    mime, schema = _split_encoding(encoding)
    kind = _SCHEMAS.get(schema)
    # The content decides (CDR starts with its encapsulation's 00, JSON text never does); a label that says
    # otherwise is refused rather than believed. zenoh/bytes or no encoding (rmw_zenoh, zenoh-bridge-ros2dds),
    # octet-stream, text/plain...: the content alone.
    form = "cdr" if raw[:1] == b"\x00" else "json"
    labelled = _label_form(mime)
    if labelled is not None and labelled != form:
        raise MessageError(
            f"labelled {mime} but the content is "
            + ("CDR (it starts with 00)" if form == "cdr" else f"not CDR (it starts with {raw[:1].hex() or 'nothing'})")
        )
    if form == "json":
        return "json", None
    if schema and kind is None and labelled == "cdr":
        raise MessageError(f"unsupported CDR schema {_show(schema)} (expected {POSE_STAMPED} or {ODOMETRY})")
    return "cdr", kind


# --------------------------------------------------------------------------- our schema


def encode_json(msg: PathMessage) -> bytes:
    pts = np.asarray(msg.points, dtype=np.float64).reshape(-1, 3) if msg.valid else np.zeros((0, 3))
    return json.dumps(
        {
            "schema": SCHEMA,
            "seq": msg.seq,
            "capture_ns": msg.capture_ns,
            "publish_ns": msg.publish_ns,
            "age_ns": int(msg.age_ns),
            "frame_id": msg.frame_id,
            "goal": dict(zip(("x", "y", "theta"), map(float, msg.goal))),
            "valid": msg.valid,
            "reason": msg.reason,
            "code": str(msg.code),
            "model": msg.model,
            "points": [[round(v, 5) for v in p] for p in pts.tolist()],
        }
    ).encode()


_PATH_KEYS = ("schema", "seq", "capture_ns", "publish_ns", "frame_id", "goal", "valid", "reason", "model", "points")
_INT64 = (-(2**63), 2**63 - 1)
_MAX_POINTS = 65535


def decode_json(data: bytes) -> PathMessage:
    """An s2p2/Path/1 JSON message -> PathMessage, or a MessageError saying why (unknown keys are ignored:
    fields may be added to the schema, as age_ns was)."""
    try:
        return _decode_json(data)
    except _PARSE_ERRORS as err:
        raise MessageError(f"malformed {SCHEMA} JSON ({type(err).__name__})") from None


def _decode_json(data: bytes) -> PathMessage:
    what = f"{SCHEMA} JSON"
    d = _load_json(_payload(data, what, MAX_PATH_JSON_BYTES), what, None)
    if not isinstance(d, dict) or d.get("schema") != SCHEMA:
        raise MessageError(f"not an {SCHEMA} message")
    for key in _PATH_KEYS:
        if key not in d:
            raise MessageError(f"malformed {what}: lacks '{key}'")
    seq = _json_int(d, "seq", what, 0, 2**64 - 1)
    capture_ns, publish_ns = (_json_int(d, k, what, *_INT64) for k in ("capture_ns", "publish_ns"))
    age_ns = _json_int(d, "age_ns", what, AGE_UNKNOWN, _INT64[1]) if "age_ns" in d else AGE_UNKNOWN
    goal = d["goal"]
    if not isinstance(goal, dict) or not all(k in goal for k in ("x", "y", "theta")):
        raise MessageError(f"malformed {what}: goal must be an object with x, y and theta")
    gx, gy, gt = (_json_number(goal, k, f"{what} goal") for k in ("x", "y", "theta"))
    valid = d["valid"]
    if not isinstance(valid, bool):
        raise MessageError(f"malformed {what}: valid must be true or false, not {_kind(valid)}")
    reason, model, frame_id = (_json_str(d, k, what) for k in ("reason", "model", "frame_id"))
    code = _code(_json_str(d, "code", what) if "code" in d else "", what)
    points = d["points"]
    if not isinstance(points, list) or len(points) > _MAX_POINTS:
        raise MessageError(f"malformed {what}: points must be an array of at most {_MAX_POINTS} [x, y, z]")
    if valid != bool(points):
        raise MessageError(f"malformed {what}: a valid path has points and an invalid one none")
    rows = []
    for p in points:
        if not isinstance(p, list) or len(p) != 3:
            raise MessageError(f"malformed {what}: a point is [x, y, z]")
        rows.append([_json_number(dict(zip("xyz", p)), k, f"{what} point") for k in "xyz"])
    with np.errstate(over="ignore"):  # a value beyond float32 becomes inf, rejected just below
        pts = np.asarray(rows, dtype=np.float32).reshape(-1, 3)
    if not np.isfinite(pts).all():
        raise MessageError(f"malformed {what}: a point is out of the range of float32")
    return PathMessage(
        seq=seq,
        capture_ns=capture_ns,
        publish_ns=publish_ns,
        goal=(gx, gy, gt),
        valid=valid,
        reason=reason,
        model=model,
        points=pts,
        frame_id=frame_id,
        age_ns=age_ns,
        code=code,
    )


def _code(code: str, what: str) -> str:
    """An outcome code as a message carries it: '' or a short lower-case word (one this version does not know,
    from a newer serve, is kept: :func:`s2p2_edge.outcomes.outcome_of` says None for it)."""
    if code and (
        len(code) > MAX_CODE_CHARS or not code.replace("_", "").isalnum() or not code.isascii() or code != code.lower()
    ):
        raise MessageError(f"malformed {what}: code {_show(code)} is not an outcome code")
    return code


def encode_binary(msg: PathMessage) -> bytes:
    """Layout version 3 (with age_ns and the outcome code); see the module docstring."""
    pts = np.asarray(msg.points, dtype="<f4").reshape(-1, 3) if msg.valid else np.zeros((0, 3), "<f4")
    reason, model, frame, code = (str(s).encode() for s in (msg.reason, msg.model, msg.frame_id, msg.code))
    head = _HEADER.pack(
        MAGIC,
        BINARY_VERSION,
        1 if msg.valid else 0,
        msg.seq,
        msg.capture_ns,
        msg.publish_ns,
        int(msg.age_ns),
        *msg.goal,
        len(pts),
        len(reason),
        len(model),
        len(frame),
        len(code),
    )
    return head + pts.tobytes() + reason + model + frame + code


def decode_binary(data: bytes) -> PathMessage:
    """A binary s2p2/Path/1 message, layout version 3, 2 (code '') or 1 (also age_ns = AGE_UNKNOWN) ->
    PathMessage, or a MessageError saying why."""
    try:
        return _decode_binary(data)
    except _PARSE_ERRORS as err:
        raise MessageError(f"malformed binary path message ({type(err).__name__})") from None


def _decode_binary(data: bytes) -> PathMessage:
    raw = _payload(data, "binary path message", None)
    if raw[:4] != MAGIC:
        raise MessageError("not an s2p2/Path/1 binary message (no S2P2 magic)")
    if len(raw) < 6:
        raise MessageError(f"binary path message too short ({len(raw)} bytes)")
    (version,) = struct.unpack_from("<H", raw, 4)
    header = {1: _HEADER_V1, 2: _HEADER_V2, 3: _HEADER}.get(version)
    if header is None:
        raise MessageError(f"unsupported s2p2/Path/1 binary layout version {version} (this reads 1 to 3)")
    if len(raw) < header.size:
        raise MessageError(f"binary path message too short ({len(raw)} bytes)")
    lc = 0
    if version == 3:
        _, _, flags, seq, cap, pub, age, gx, gy, gt, n, lr, lm, lf, lc = header.unpack_from(raw)
    elif version == 2:
        _, _, flags, seq, cap, pub, age, gx, gy, gt, n, lr, lm, lf = header.unpack_from(raw)
    else:
        _, _, flags, seq, cap, pub, gx, gy, gt, n, lr, lm, lf = header.unpack_from(raw)
        age = AGE_UNKNOWN
    if flags & ~1:
        raise MessageError(f"binary path message has unknown flags {flags:#06x}")
    valid = bool(flags & 1)
    if valid != (n > 0):
        raise MessageError("binary path message: a valid path has points and an invalid one none")
    if age < AGE_UNKNOWN:
        raise MessageError(f"binary path message has a negative age ({age} ns)")
    off = header.size
    if len(raw) != off + 12 * n + lr + lm + lf + lc:
        raise MessageError("binary path message has the wrong length")
    pts = np.frombuffer(raw, dtype="<f4", count=3 * n, offset=off).reshape(n, 3).astype(np.float32)
    if not (np.isfinite(pts).all() and all(math.isfinite(v) for v in (gx, gy, gt))):
        raise MessageError("binary path message holds NaN or infinite values")
    off += 12 * n
    try:
        reason, model, frame, code = (
            raw[a : a + k].decode("utf-8")
            for a, k in ((off, lr), (off + lr, lm), (off + lr + lm, lf), (off + lr + lm + lf, lc))
        )
    except UnicodeDecodeError:
        raise MessageError("binary path message holds a string that is not UTF-8") from None
    return PathMessage(
        seq, cap, pub, (gx, gy, gt), valid, reason, model, pts, frame, age, _code(code, "binary path message")
    )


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

    def payload(self) -> bytes:
        """The message with its encapsulation header, padded to a multiple of 4 bytes as ROS 2 serialises it
        (readers such as rosbags check the length)."""
        self._align(4)
        return b"\x00\x01\x00\x00" + bytes(self.buf)

    def header(self, stamp_ns: int, frame_id: str) -> None:
        self.put("i", stamp_ns // 1_000_000_000)
        self.put("I", stamp_ns % 1_000_000_000)
        self.string(frame_id)


_U32 = struct.Struct("<I")
_STAMP = struct.Struct("<iI")
_POSE = struct.Struct("<7d")
#: nav_msgs/Odometry after pose.pose: pose.covariance (36 doubles), twist.twist (6), twist.covariance (36).
_ODOMETRY_TAIL = (36 + 6 + 36) * 8


def _align(pos: int, n: int) -> int:
    return pos + (-pos % n)


class _CdrReader:
    """Little-endian CDR (encapsulation 00 01, options 00 00) with every read bounds-checked."""

    def __init__(self, data: bytes, name: str) -> None:
        self.name = name
        if len(data) < 4:
            raise MessageError(f"truncated or corrupt {name}: {len(data)} bytes")
        if data[:2] != b"\x00\x01":
            raise MessageError(
                f"{name} is not little-endian CDR (encapsulation {data[:2].hex(' ')}, expected 00 01 00 00)"
            )
        if data[2:4] != b"\x00\x00":
            raise MessageError(f"{name} has CDR options {data[2:4].hex(' ')} (expected 00 00)")
        self.data, self.pos = data[4:], 0

    def take(self, size: int, align: int) -> int:
        start = _align(self.pos, align)
        if start + size > len(self.data):
            raise MessageError(
                f"truncated or corrupt {self.name}: it ends at byte {len(self.data) + 4}, "
                f"a field needs {start + size + 4}"
            )
        self.pos = start + size
        return start

    def unpack(self, st: struct.Struct, align: int) -> tuple:
        return st.unpack_from(self.data, self.take(st.size, align))

    def string(self, name: str) -> str:
        (n,) = self.unpack(_U32, 4)
        if n == 0:
            raise MessageError(f"corrupt {self.name}: {name} has no NUL terminator")
        if n - 1 > MAX_FRAME_ID_BYTES:
            raise MessageError(f"{self.name} {name} is {n - 1} bytes long (at most {MAX_FRAME_ID_BYTES})")
        start = self.take(n, 1)
        raw = self.data[start : start + n]
        if raw[-1] != 0 or 0 in raw[:-1]:
            raise MessageError(f"corrupt {self.name}: {name} is not one NUL-terminated string")
        try:
            text = raw[:-1].decode("utf-8")
        except UnicodeDecodeError:
            raise MessageError(f"corrupt {self.name}: {name} is not UTF-8") from None
        if any(c < " " or c == "\x7f" for c in text):
            raise MessageError(f"corrupt {self.name}: {name} holds control characters")
        return text

    def kind_by_length(self) -> str | None:
        """After the header: the type whose exact length this payload has (PoseStamped and Odometry
        lengths cannot coincide while frame_ids are at most MAX_FRAME_ID_BYTES), or None."""
        size = len(self.data)
        end = _align(self.pos, 8) + _POSE.size
        if end <= size <= end + 3:
            return POSE_STAMPED
        at = _align(self.pos, 4)
        if at + 4 <= size:
            (n,) = _U32.unpack_from(self.data, at)
            end = _align(at + 4 + n, 8) + _POSE.size + _ODOMETRY_TAIL
            if end <= size <= end + 3:
                return ODOMETRY
        return None

    def end(self) -> None:
        rest = self.data[self.pos :]
        if len(rest) > 3 or any(rest):
            raise MessageError(f"corrupt {self.name}: {len(rest)} bytes after its end")


@dataclass(frozen=True)
class _CdrPose:
    kind: str
    frame_id: str
    stamp_ns: int
    position: tuple[float, float, float]
    orientation: tuple[float, float, float, float]


def _read_cdr_pose(data: bytes, schema_kind: str | None, what: str) -> _CdrPose:
    """A PoseStamped or an Odometry (``schema_kind``, or by its length when None), every byte accounted for."""
    r = _CdrReader(data, schema_kind or f"CDR {what}")
    sec, nanosec = r.unpack(_STAMP, 4)
    frame_id = r.string("frame_id")
    by_length = r.kind_by_length()
    if schema_kind is not None and by_length is not None and by_length != schema_kind:
        raise MessageError(f"{what} is labelled {schema_kind} but its content is a {by_length}")
    kind = schema_kind or by_length
    if kind is None:
        raise MessageError(
            f"truncated or corrupt CDR {what}: {len(data)} bytes are neither a {POSE_STAMPED} nor a {ODOMETRY}"
        )
    r.name = kind
    if kind == ODOMETRY:
        r.string("child_frame_id")
    values = r.unpack(_POSE, 8)
    if kind == ODOMETRY:
        r.take(_ODOMETRY_TAIL, 8)  # covariances and twist: not read
    r.end()
    if sec < 0 or nanosec >= 1_000_000_000:
        raise MessageError(f"corrupt {kind}: header.stamp {sec} s {nanosec} ns is not a time")
    return _CdrPose(kind, frame_id, sec * 1_000_000_000 + nanosec, values[:3], values[3:])


def encode_ros_path(msg: PathMessage) -> bytes:
    """nav_msgs/msg/Path (header.stamp = the capture time); an invalid path has no poses. It has no field
    for age_ns."""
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
    return w.payload()


def decode_ros_path(data: bytes) -> tuple[int, str, np.ndarray]:
    """nav_msgs/msg/Path CDR (as :func:`encode_ros_path` writes it, or any ROS 2 node) -> (header.stamp in ns,
    header.frame_id, (N, 3) positions), every byte accounted for; a MessageError saying why otherwise. At
    most :data:`MAX_ROS_PATH_POSES` poses."""
    try:
        return _decode_ros_path(_payload(data, "Path", MAX_INPUT_BYTES * 64))
    except _PARSE_ERRORS as err:
        raise MessageError(f"malformed nav_msgs/msg/Path ({type(err).__name__})") from None


#: The most poses :func:`decode_ros_path` reads (serve sends 25).
MAX_ROS_PATH_POSES = 1024


def _decode_ros_path(raw: bytes) -> tuple[int, str, np.ndarray]:
    r = _CdrReader(raw, "nav_msgs/msg/Path")
    sec, nanosec = r.unpack(_STAMP, 4)
    frame_id = r.string("frame_id")
    (n,) = r.unpack(_U32, 4)
    if n > MAX_ROS_PATH_POSES:
        raise MessageError(f"a nav_msgs/msg/Path of {n} poses (at most {MAX_ROS_PATH_POSES} are read)")
    points = np.zeros((n, 3))
    for i in range(n):
        r.unpack(_STAMP, 4)
        r.string("pose frame_id")
        points[i] = r.unpack(_POSE, 8)[:3]
    r.end()
    if sec < 0 or nanosec >= 1_000_000_000:
        raise MessageError(f"corrupt nav_msgs/msg/Path: header.stamp {sec} s {nanosec} ns is not a time")
    return sec * 1_000_000_000 + nanosec, frame_id, points


#: diagnostic_msgs/msg/DiagnosticStatus levels.
DIAGNOSTIC_OK, DIAGNOSTIC_WARN, DIAGNOSTIC_ERROR, DIAGNOSTIC_STALE = 0, 1, 2, 3


def encode_ros_diagnostics(
    stamp_ns: int, name: str, level: int, message: str, hardware_id: str, values: dict[str, str]
) -> bytes:
    """diagnostic_msgs/msg/DiagnosticArray CDR with one DiagnosticStatus (what ``ros2 topic echo
    /diagnostics`` and rqt_robot_monitor read)."""
    w = _CdrWriter()
    w.header(stamp_ns, "")
    w.put("I", 1)
    w.put("B", level)
    for text in (name, message, hardware_id):
        w.string(text)
    w.put("I", len(values))
    for key, value in values.items():
        w.string(str(key))
        w.string(str(value))
    return w.payload()


def decode_ros_pose_stamped(data: bytes) -> tuple[float, float, float, str]:
    """geometry_msgs/msg/PoseStamped CDR -> (x, y, yaw, frame_id), checked as a world pose (finite, within
    MAX_WORLD_M, a unit and nearly level quaternion), or a MessageError saying why."""
    try:
        pose = _read_cdr_pose(_payload(data, "PoseStamped", MAX_INPUT_BYTES), POSE_STAMPED, "PoseStamped")
        x, y, yaw = _pose_xy_yaw(pose, MAX_WORLD_M, "for a world pose", "PoseStamped")
    except _PARSE_ERRORS as err:
        raise MessageError(f"malformed {POSE_STAMPED} ({type(err).__name__})") from None
    return x, y, yaw, pose.frame_id


def _pose_xy_yaw(pose: _CdrPose, limit: float, where: str, what: str) -> tuple[float, float, float]:
    x, y, _ = (_within(v, limit, what, name, where) for v, name in zip(pose.position, "xyz"))
    return x, y, _yaw(*pose.orientation, what)


# --------------------------------------------------------------------------- goals


@dataclass(frozen=True)
class GoalMessage:
    x: float
    y: float
    theta: float  # radians, in (-pi, pi]
    frame: str = "pb"  # 'pb' (projected body frame) or 'world'


def parse_goal(data: bytes, encoding: str) -> GoalMessage:
    """A goal sample (JSON, or CDR geometry_msgs/msg/PoseStamped) -> GoalMessage, or a MessageError saying
    why; never any other exception, whatever ``data`` and ``encoding`` hold."""
    try:
        return _parse_goal(data, encoding)
    except _PARSE_ERRORS as err:
        raise MessageError(f"goal could not be read ({type(err).__name__})") from None


def _goal_limit(frame: str) -> tuple[float, str]:
    return (MAX_WORLD_M, "for a world goal") if frame == "world" else (MAX_BODY_M, "for a pb goal")


def _parse_goal(data: bytes, encoding: str) -> GoalMessage:
    raw = _payload(data, "goal", MAX_INPUT_BYTES)
    form, schema_kind = _classify(encoding, raw)
    if form == "cdr":
        if schema_kind == ODOMETRY:
            raise MessageError(f"a {ODOMETRY} is not a goal: send a {POSE_STAMPED}")
        pose = _read_cdr_pose(raw, schema_kind, "goal")
        if pose.kind != POSE_STAMPED:
            raise MessageError(f"a {pose.kind} is not a goal: send a {POSE_STAMPED}")
        name = pose.frame_id[1:] if pose.frame_id.startswith("/") else pose.frame_id
        if not name:
            raise MessageError(
                "goal frame_id is empty: say map, odom or world for a world goal, or the robot's "
                "frame (e.g. base_link) for a pb goal"
            )
        if name not in WORLD_FRAME_IDS + BODY_FRAME_IDS:
            raise MessageError(
                f"goal frame_id {_show(name)} is not one serve knows: {', '.join(WORLD_FRAME_IDS)} "
                f"(a world goal) or {', '.join(BODY_FRAME_IDS)} (the robot's frame)"
            )
        frame = "world" if name in WORLD_FRAME_IDS else "pb"
        x, y, theta = _pose_xy_yaw(pose, *_goal_limit(frame), "goal")
        return GoalMessage(x, y, _heading(theta, "goal"), frame)
    d = _json_object(_load_json(raw, "goal", _MAX_JSON_CONTAINERS), "goal", ("x", "y"), ("theta", "frame"))
    frame = d.get("frame", "pb")
    if not isinstance(frame, str) or frame not in ("pb", "world"):
        raise MessageError(f"goal frame must be 'pb' or 'world', got {_show(frame)}")
    limit, where = _goal_limit(frame)
    x, y = (_within(_json_number(d, k, "goal"), limit, "goal", k, where) for k in ("x", "y"))
    theta = _heading(_json_number(d, "theta", "goal"), "goal") if "theta" in d else 0.0
    return GoalMessage(x, y, theta, frame)


# --------------------------------------------------------------------------- odometry


@dataclass(frozen=True)
class PoseMessage:
    """The robot's pose in the world frame (metres, radians in (-pi, pi]) and when it held (ns since the
    Unix epoch, or None when the message did not say)."""

    x: float
    y: float
    theta: float
    stamp_ns: int | None = None


def parse_odometry(data: bytes, encoding: str) -> PoseMessage:
    """An odometry sample (JSON, CDR geometry_msgs/msg/PoseStamped or CDR nav_msgs/msg/Odometry) ->
    PoseMessage, or a MessageError saying why; never any other exception, whatever ``data`` and
    ``encoding`` hold."""
    try:
        return _parse_odometry(data, encoding)
    except _PARSE_ERRORS as err:
        raise MessageError(f"odometry could not be read ({type(err).__name__})") from None


def _parse_odometry(data: bytes, encoding: str) -> PoseMessage:
    raw = _payload(data, "odometry", MAX_INPUT_BYTES)
    form, schema_kind = _classify(encoding, raw)
    where = "for a world pose"
    if form == "cdr":
        pose = _read_cdr_pose(raw, schema_kind, "odometry")  # header.frame_id is not read: odometry is world
        x, y, theta = _pose_xy_yaw(pose, MAX_WORLD_M, where, "odometry")
        return PoseMessage(x, y, _heading(theta, "odometry"), _stamp(pose.stamp_ns, "odometry"))
    d = _json_object(_load_json(raw, "odometry", _MAX_JSON_CONTAINERS), "odometry", ("x", "y", "theta"), ("stamp_ns",))
    x, y = (_within(_json_number(d, k, "odometry"), MAX_WORLD_M, "odometry", k, where) for k in ("x", "y"))
    theta = _heading(_json_number(d, "theta", "odometry"), "odometry")
    stamp = d.get("stamp_ns")
    return PoseMessage(x, y, theta, None if stamp is None else _stamp(stamp, "odometry"))


# --------------------------------------------------------------------------- the codec table


@dataclass(frozen=True)
class Codec:
    """One path encoding: serve's ``--encoding NAME``, the zenoh encoding ``MIME;SCHEMA`` it publishes under,
    and how to write and read it. ``form``: how its content looks (``json``, ``cdr``, ``binary`` or ``text``);
    a goal or odometry sample labelled with a ``json`` or ``cdr`` codec's MIME type must be that. ``decode`` may
    be None (a format without the s2p2 fields, such as nav_msgs/Path: echo then reports only its size)."""

    name: str
    mime: str
    schema: str
    form: str
    encode: Callable[[PathMessage], bytes]
    decode: Callable[[bytes], PathMessage] | None = None

    def __post_init__(self) -> None:
        if self.form not in ("json", "cdr", "binary", "text"):
            raise ValueError(f"a codec's form is json, cdr, binary or text, got {self.form!r}")
        if "/" not in self.mime or ";" in self.mime or ";" in self.schema:
            raise ValueError(f"a codec's MIME type is type/subtype without ';', got {self.mime!r}")

    @property
    def encoding(self) -> str:
        """The zenoh encoding string, ``MIME;SCHEMA``."""
        return f"{self.mime};{self.schema}"


#: Path encodings by name; another package adds its own with ``CODECS.register(Codec(...))`` or under the
#: ``s2p2_edge.codecs`` entry-point group (s2p2_edge.registry).
CODECS: Registry[Codec] = Registry("codec", Codec, lambda c: c.name, "s2p2_edge.codecs")
for _codec in (
    Codec("s2p2-json", "application/json", SCHEMA, "json", encode_json, decode_json),
    Codec("s2p2-binary", "application/octet-stream", SCHEMA, "binary", encode_binary, decode_binary),
    Codec("ros2", "application/cdr", "nav_msgs/msg/Path", "cdr", encode_ros_path),
):
    CODECS.register(_codec)


def get_codec(name: str) -> Codec:
    """The codec registered as ``name``, or a MessageError listing those there are."""
    codec = CODECS.get(name)
    if codec is None:
        raise MessageError(f"unknown encoding {_show(name)}; use one of {', '.join(CODECS.names())}")
    return codec


def codec_for(encoding: object) -> Codec | None:
    """The codec a sample's zenoh encoding names (its MIME type and schema, exactly), or None."""
    if not isinstance(encoding, str) or len(encoding) > _MAX_ENCODING_CHARS:
        return None
    mime, schema = _split_encoding(encoding)
    return next((c for c in CODECS.entries() if c.mime == mime and c.schema == schema), None)


def _label_form(mime: str) -> str | None:
    """What a goal or odometry sample's MIME type says its content is (``json`` or ``cdr``), from the codec
    table; None when it says nothing (``zenoh/bytes``, ``application/octet-stream``, ``text/plain``...)."""
    forms = {c.form for c in CODECS.entries() if c.mime == mime} & {"json", "cdr"}
    return forms.pop() if len(forms) == 1 else None
