"""ROS 2 without a bridge: rmw_zenoh's key expressions, attachments and graph tokens, on serve's own session.

rmw_zenoh (ROS 2's zenoh middleware, ``rmw_zenoh_cpp``) carries every topic as a zenoh key; a stock ROS 2
node sees serve's path, and RViz's goals reach serve, when serve speaks that layout (checked against
rmw_zenoh's ``docs/design.md`` and ``rmw_zenoh_cpp/src/detail/{liveliness_utils,attachment_helpers,
rmw_publisher_data}.cpp``; Jazzy >= 0.2.4, Kilted, Rolling):

* **Data key**: ``<domain>/<topic without its leading and trailing '/'>/<pkg>::msg::dds_::<Type>_/RIHS01_<hex>``,
  e.g. ``0/s2p2/path/nav_msgs::msg::dds_::Path_/RIHS01_1957...``. The type hash is REP 2011's RIHS01,
  computed here from the message definitions (:func:`type_hash`; the test checks it against ``rosbags``).
* **Payload**: CDR with its 4-byte encapsulation header (``s2p2_edge.messages``); no zenoh encoding.
* **Attachment** (:class:`Attachment`), 33 bytes on every sample: int64 sequence number (from 1, per
  publisher), int64 source timestamp (ns since the epoch), the byte 0x10 (the GID's length) and the
  16-byte GID, all little-endian. rmw_zenoh subscribers drop samples without it.
* **Graph tokens** (liveliness), one per node and one per publisher or subscription:
  ``@ros2_lv/<domain>/<zid>/<nid>/<nid>/NN/<enclave>/<namespace>/<node>`` and
  ``@ros2_lv/<domain>/<zid>/<nid>/<id>/MP|MS/<enclave>/<namespace>/<node>/<topic>/<type>/<hash>/<qos>``,
  every '/' inside a field written '%' (the root namespace and the default enclave are ``%``). The QoS
  field lists only what differs from rmw_zenoh's defaults (:func:`qos_field`). A publisher's GID is the
  XXH3-128 hash of its token (what ``ros2 topic info -v`` shows), low 64 bits first.

rmw_zenoh's nodes are peers that connect to the ``rmw_zenohd`` router on ``tcp/localhost:7447``
(:data:`ROUTER_ENDPOINT`); serve connects to it too and never listens on that port.
"""

from __future__ import annotations

import hashlib
import json
import logging
import re
import struct
import threading
import time
from dataclasses import dataclass
from typing import cast

import numpy as np

from .errors import MissingDependencyError, UsageError

log = logging.getLogger(__name__)

#: Where rmw_zenoh's router listens on every ROS 2 host.
ROUTER_ENDPOINT = "tcp/localhost:7447"
#: The liveliness key space of rmw_zenoh's graph.
ADMIN_SPACE = "@ros2_lv"
#: ROS_DOMAIN_ID's range (DDS's limit, kept by rmw_zenoh).
MAX_DOMAIN_ID = 232

# ---------------------------------------------------------------------------------------------------
# Message definitions and REP 2011 type hashes

#: The messages serve speaks and every type they refer to: type -> [(field, field type)], in the .msg
#: order. A field type is a primitive (REP 2011's names below), another type, or either with ``[]`` (an
#: unbounded sequence) or ``[N]`` (an array of N).
MESSAGES: dict[str, list[tuple[str, str]]] = {
    "builtin_interfaces/msg/Time": [("sec", "int32"), ("nanosec", "uint32")],
    "std_msgs/msg/Header": [("stamp", "builtin_interfaces/msg/Time"), ("frame_id", "string")],
    "geometry_msgs/msg/Point": [("x", "double"), ("y", "double"), ("z", "double")],
    "geometry_msgs/msg/Quaternion": [("x", "double"), ("y", "double"), ("z", "double"), ("w", "double")],
    "geometry_msgs/msg/Vector3": [("x", "double"), ("y", "double"), ("z", "double")],
    "geometry_msgs/msg/Pose": [
        ("position", "geometry_msgs/msg/Point"),
        ("orientation", "geometry_msgs/msg/Quaternion"),
    ],
    "geometry_msgs/msg/PoseStamped": [("header", "std_msgs/msg/Header"), ("pose", "geometry_msgs/msg/Pose")],
    "geometry_msgs/msg/PoseWithCovariance": [("pose", "geometry_msgs/msg/Pose"), ("covariance", "double[36]")],
    "geometry_msgs/msg/Twist": [("linear", "geometry_msgs/msg/Vector3"), ("angular", "geometry_msgs/msg/Vector3")],
    "geometry_msgs/msg/TwistWithCovariance": [("twist", "geometry_msgs/msg/Twist"), ("covariance", "double[36]")],
    "nav_msgs/msg/Path": [("header", "std_msgs/msg/Header"), ("poses", "geometry_msgs/msg/PoseStamped[]")],
    "nav_msgs/msg/Odometry": [
        ("header", "std_msgs/msg/Header"),
        ("child_frame_id", "string"),
        ("pose", "geometry_msgs/msg/PoseWithCovariance"),
        ("twist", "geometry_msgs/msg/TwistWithCovariance"),
    ],
    "diagnostic_msgs/msg/KeyValue": [("key", "string"), ("value", "string")],
    "diagnostic_msgs/msg/DiagnosticStatus": [
        ("level", "byte"),
        ("name", "string"),
        ("message", "string"),
        ("hardware_id", "string"),
        ("values", "diagnostic_msgs/msg/KeyValue[]"),
    ],
    "diagnostic_msgs/msg/DiagnosticArray": [
        ("header", "std_msgs/msg/Header"),
        ("status", "diagnostic_msgs/msg/DiagnosticStatus[]"),
    ],
}

#: type_description_interfaces/msg/FieldType: the ids of the primitive types (1 is a nested type).
FIELD_TYPE_IDS = {
    "int8": 2,
    "uint8": 3,
    "int16": 4,
    "uint16": 5,
    "int32": 6,
    "uint32": 7,
    "int64": 8,
    "uint64": 9,
    "float": 10,
    "double": 11,
    "long double": 12,
    "char": 13,
    "wchar": 14,
    "boolean": 15,
    "byte": 16,
    "string": 17,
    "wstring": 18,
}
_NESTED, _ARRAY, _SEQUENCE = 1, 48, 144  # a nested type's id; what an array and an unbounded sequence add
_FIELD = re.compile(r"(?P<base>[^\[\]]+)(?:\[(?P<n>\d*)\])?")


def _field_type(spec: str) -> dict:
    m = cast("re.Match[str]", _FIELD.fullmatch(spec))  # every field type in MESSAGES matches
    base, n = m["base"], m["n"]
    type_id = FIELD_TYPE_IDS.get(base, _NESTED)
    if n is not None:
        type_id += _ARRAY if n else _SEQUENCE
    return {
        "type_id": type_id,
        "capacity": int(n) if n else 0,
        "string_capacity": 0,
        "nested_type_name": "" if base in FIELD_TYPE_IDS else base,
    }


def _description(name: str) -> dict:
    if name not in MESSAGES:
        raise KeyError(f"no definition of {name}")
    return {"type_name": name, "fields": [{"name": f, "type": _field_type(t)} for f, t in MESSAGES[name]]}


def _referenced(name: str, found: set[str]) -> set[str]:
    for _, spec in MESSAGES[name]:
        base = cast("re.Match[str]", _FIELD.fullmatch(spec))["base"]  # every field type in MESSAGES matches
        if base not in FIELD_TYPE_IDS and base not in found:
            found.add(base)
            _referenced(base, found)
    return found


def type_hash(name: str) -> str:
    """REP 2011's ``RIHS01_<sha256 hex>`` of a message type in :data:`MESSAGES`: the SHA-256 of the JSON of
    its type description and of every type it refers to (sorted by name), as rosidl writes it (Python's
    default separators; field names, type ids, capacities and nested type names; no defaults, no comments)."""
    description = {
        "type_description": _description(name),
        "referenced_type_descriptions": [_description(n) for n in sorted(_referenced(name, set()))],
    }
    return "RIHS01_" + hashlib.sha256(json.dumps(description).encode()).hexdigest()


def dds_type_name(name: str) -> str:
    """``nav_msgs/msg/Path`` -> ``nav_msgs::msg::dds_::Path_`` (how rmw_zenoh writes types in keys)."""
    package, kind, short = name.split("/")
    return f"{package}::{kind}::dds_::{short}_"


# ---------------------------------------------------------------------------------------------------
# Names, keys, QoS and tokens

_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]*")


def check_topic(topic: str, what: str = "topic") -> str:
    """An absolute ROS 2 name (``/goal_pose``, ``/s2p2/path``: tokens of letters, digits and '_' that do not
    start with a digit, joined by '/'), else a UsageError; a relative name gets its leading '/'."""
    if not isinstance(topic, str):
        raise UsageError(f"{what} must be a string, got {topic!r}")
    name = topic if topic.startswith("/") else "/" + topic
    if not all(_NAME.fullmatch(part) for part in name[1:].split("/")):
        raise UsageError(
            f"{what} {topic!r} is not a ROS 2 name: use names of letters, digits and '_' (not "
            "starting with a digit) joined by single '/', e.g. /s2p2/path"
        )
    return name


def check_domain_id(domain_id: int) -> int:
    if isinstance(domain_id, bool) or not isinstance(domain_id, int) or not 0 <= domain_id <= MAX_DOMAIN_ID:
        raise UsageError(f"ROS domain id must be 0..{MAX_DOMAIN_ID}, got {domain_id!r}")
    return domain_id


def topic_key(domain_id: int, topic: str, type_name: str) -> str:
    """The zenoh key of a topic's data: ``0/s2p2/path/nav_msgs::msg::dds_::Path_/RIHS01_...``."""
    return f"{domain_id}/{topic.strip('/')}/{dds_type_name(type_name)}/{type_hash(type_name)}"


def _mangle(field: str) -> str:
    return field.replace("/", "%")


@dataclass(frozen=True)
class QoS:
    """The QoS a token declares: RELIABLE or best effort, VOLATILE or transient local, KEEP_LAST ``depth``."""

    depth: int = 10
    reliable: bool = True
    transient_local: bool = False


#: rmw_zenoh's QoS defaults, which its token leaves out: reliable, volatile, keep last 42.
_DEFAULT_DEPTH = 42


def qos_field(qos: QoS) -> str:
    """rmw_zenoh's QoS field: ``<reliability>:<durability>:<history>,<depth>:<deadline s>,<ns>:<lifespan s>,
    <ns>:<liveliness>,<lease s>,<ns>``, empty where the default holds (reliable = 1 and best effort 2,
    volatile = 2 and transient local 1, keep last = 1, depth 42, infinite deadline, lifespan and lease,
    automatic liveliness): keep last 10, otherwise default, is ``::,10:,:,:,,``."""
    reliability = "" if qos.reliable else "2"
    durability = "1" if qos.transient_local else ""
    depth = "" if qos.depth == _DEFAULT_DEPTH else str(qos.depth)
    return f"{reliability}:{durability}:,{depth}:,:,:,,"


@dataclass(frozen=True)
class NodeName:
    domain_id: int
    zid: str  # the zenoh session id, as zenoh writes it (lowercase hex)
    node_id: int
    name: str  # e.g. s2p2_edge
    namespace: str = "/"
    enclave: str = "/"

    def _fields(self) -> str:
        return f"{_mangle(self.enclave)}/{_mangle(self.namespace)}/{self.name}"

    def token(self) -> str:
        return f"{ADMIN_SPACE}/{self.domain_id}/{self.zid}/{self.node_id}/{self.node_id}/NN/{self._fields()}"

    def entity_token(self, entity_id: int, kind: str, topic: str, type_name: str, qos: QoS) -> str:
        """The token of a publisher (``kind`` MP) or subscription (MS) of this node."""
        if kind not in ("MP", "MS"):
            raise ValueError(f"entity kind must be MP or MS, got {kind!r}")
        return (
            f"{ADMIN_SPACE}/{self.domain_id}/{self.zid}/{self.node_id}/{entity_id}/{kind}/{self._fields()}/"
            f"{_mangle(topic)}/{dds_type_name(type_name)}/{type_hash(type_name)}/{qos_field(qos)}"
        )


def gid(token: str) -> bytes:
    """A publisher's 16-byte GID, as rmw_zenoh derives it: XXH3-128 of its token, low 64 bits first, each
    half little-endian."""
    try:
        import xxhash
    except ImportError:
        raise MissingDependencyError(
            "ROS 2 (rmw_zenoh) needs the xxhash package for its publisher ids (a "
            "dependency of s2p2-edge); install it with: pip install xxhash"
        ) from None
    return xxhash.xxh3_128_intdigest(token.encode()).to_bytes(16, "little")


@dataclass(frozen=True)
class Attachment:
    """What rmw_zenoh attaches to every sample (33 bytes)."""

    sequence: int
    source_timestamp_ns: int
    gid: bytes

    SIZE = 33
    _HEAD = struct.Struct("<qqB")

    def to_bytes(self) -> bytes:
        if len(self.gid) != 16:
            raise ValueError("a GID has 16 bytes")
        return self._HEAD.pack(self.sequence, self.source_timestamp_ns, 16) + bytes(self.gid)

    @classmethod
    def from_bytes(cls, data: bytes | None) -> "Attachment":
        """The attachment of a received sample, or a ValueError saying why it is not one."""
        if data is None:
            raise ValueError("no attachment (rmw_zenoh drops such samples)")
        data = bytes(data)
        if len(data) < cls.SIZE:
            raise ValueError(f"an attachment of {len(data)} bytes, not {cls.SIZE} (an rmw_zenoh before 0.2.4?)")
        sequence, stamp, length = cls._HEAD.unpack_from(data)
        if length != 16:
            raise ValueError(f"the attachment's GID has {length} bytes, not 16")
        return cls(sequence, stamp, data[17:33])


# ---------------------------------------------------------------------------------------------------
# A node on a zenoh session


@dataclass(frozen=True)
class Ros2Options:
    """serve's ROS 2 profile: the domain, the node's name and the topics (absolute ROS names)."""

    domain_id: int = 0
    node: str = "s2p2_edge"
    namespace: str = "/"
    path_topic: str = "/s2p2/path"
    goal_topic: str = "/goal_pose"
    odom_topic: str = "/odom"
    status_topic: str = "/diagnostics"

    def __post_init__(self) -> None:
        check_domain_id(self.domain_id)
        if not _NAME.fullmatch(self.node):
            raise UsageError(
                f"ROS node name {self.node!r} is not valid: letters, digits and '_', not starting with a digit"
            )
        if self.namespace != "/":
            check_topic(self.namespace, "ROS namespace")
        topics = [
            check_topic(getattr(self, f), f.replace("_", " "))
            for f in ("path_topic", "goal_topic", "odom_topic", "status_topic")
        ]
        if len(set(topics)) != len(topics):
            raise UsageError(f"the ROS topics must differ, got {', '.join(topics)}")
        for f, t in zip(("path_topic", "goal_topic", "odom_topic", "status_topic"), topics):
            object.__setattr__(self, f, t)


def _undeclare_all(things) -> None:
    """Undeclare each zenoh entity (token, publisher, subscriber, ...), whatever the others do."""
    for thing in things:
        try:
            thing.undeclare()
        except Exception:  # noqa: BLE001 - a session already closed has undeclared everything
            log.debug("undeclare failed", exc_info=True)


class Ros2Publisher:
    """One topic published the rmw_zenoh way: its token, its GID and a sequence number from 1. ``put`` may be
    called from any thread."""

    def __init__(self, session, key: str, token: str, *, express: bool = False, drop: bool = True) -> None:
        import zenoh

        self.key, self.token_key, self.gid = key, token, gid(token)
        self._sequence = 0
        self._lock = threading.Lock()
        congestion = zenoh.CongestionControl.DROP if drop else zenoh.CongestionControl.BLOCK
        self.publisher = session.declare_publisher(
            key,
            congestion_control=congestion,
            express=express,
            priority=zenoh.Priority.INTERACTIVE_HIGH if express else zenoh.Priority.DATA,
        )
        self.token = session.liveliness().declare_token(token)

    def put(self, payload: bytes) -> int:
        """Publish one CDR message; returns its sequence number."""
        with self._lock:
            self._sequence += 1
            attachment = Attachment(self._sequence, time.time_ns(), self.gid).to_bytes()
            self.publisher.put(payload, attachment=attachment)
            return self._sequence

    def undeclare(self) -> None:
        _undeclare_all((self.token, self.publisher))


class Ros2Node:
    """A ROS 2 node as rmw_zenoh's graph sees it, on an open zenoh session: its NN token, and publishers and
    subscriptions with their keys and tokens. Ids count from 0 for the node, then one per entity."""

    def __init__(self, session, options: Ros2Options) -> None:
        self.session, self.options = session, options
        self._next_id = 0
        self.name = NodeName(
            options.domain_id, str(session.info.zid()), self._take_id(), options.node, options.namespace
        )
        self.entities: list = []
        self.entities.append(session.liveliness().declare_token(self.name.token()))

    def _take_id(self) -> int:
        self._next_id += 1
        return self._next_id - 1

    def publisher(self, topic: str, type_name: str, qos: QoS = QoS(), **kw) -> Ros2Publisher:
        token = self.name.entity_token(self._take_id(), "MP", topic, type_name, qos)
        pub = Ros2Publisher(self.session, topic_key(self.options.domain_id, topic, type_name), token, **kw)
        self.entities.append(pub)
        return pub

    def subscriber(self, topic: str, type_name: str, callback, qos: QoS = QoS()):
        """A subscription on the topic's exact key (hash included: a publisher of another definition is not
        heard), with its MS token. ``callback`` gets each zenoh sample."""
        sub = self.session.declare_subscriber(topic_key(self.options.domain_id, topic, type_name), callback)
        token = self.session.liveliness().declare_token(
            self.name.entity_token(self._take_id(), "MS", topic, type_name, qos)
        )
        self.entities += [sub, token]
        return sub

    def undeclare(self) -> None:
        _undeclare_all(reversed(self.entities))
        self.entities = []


class RosPathCheck:
    """What a careful rmw_zenoh subscriber of a path topic checks on each sample: a put on exactly the topic's
    key (no wildcard), the attachment (rmw_zenoh drops samples without it), the publisher in the graph (the
    attachment's GID is that of a live publisher token of the topic), sequence numbers without gaps per
    publisher, and the payload a nav_msgs/Path with finite points. Feed it the graph's liveliness samples
    (``on_token``) and the path samples (``on_sample``); thread-safe."""

    #: Publishers whose last sequence number is remembered (a flood of made-up GIDs cannot grow it further).
    MAX_PUBLISHERS = 64

    def __init__(self, options: Ros2Options) -> None:
        self.options = options
        self.key = topic_key(options.domain_id, options.path_topic, "nav_msgs/msg/Path")
        self._publishers: dict[bytes, str] = {}  # GID -> token, for the live publishers of the topic
        self._last: dict[bytes, int] = {}
        self._lock = threading.Lock()
        self._topic = "/" + _mangle(options.path_topic) + "/" + dds_type_name("nav_msgs/msg/Path") + "/"

    def on_token(self, sample) -> None:
        token = str(sample.key_expr)
        if "/MP/" not in token or self._topic not in token or "*" in token:
            return
        with self._lock:
            if str(sample.kind).endswith("DELETE"):
                self._publishers = {g: t for g, t in self._publishers.items() if t != token}
            else:
                self._publishers[gid(token)] = token

    def on_sample(self, sample) -> tuple[str, tuple | None, bool]:
        """(a note, (header.stamp ns, (N, 3) points), trusted) for a path, trusted when every check passed;
        (why, None, False) for a sample a ROS node would drop or that is not a path."""
        from .messages import MessageError, decode_ros_path
        from .transport import sample_bytes

        try:
            payload = sample_bytes(sample, self.key)
            raw = sample.attachment.to_bytes() if sample.attachment is not None else None
            attachment = Attachment.from_bytes(raw)
        except (ValueError, MessageError) as err:
            return f"dropped: {err}", None, False
        try:
            stamp_ns, _, points = decode_ros_path(payload)
        except MessageError as err:
            return f"malformed ({err})", None, False
        if not np.isfinite(points).all():
            return "malformed (points that are not finite)", None, False
        with self._lock:
            known = attachment.gid in self._publishers
            previous = self._last.get(attachment.gid)
            if known or len(self._last) < self.MAX_PUBLISHERS:
                self._last[attachment.gid] = attachment.sequence
        notes = []
        if not known:
            notes.append("publisher not in the graph")
        if previous is not None and attachment.sequence != previous + 1:
            notes.append(f"sequence {previous} -> {attachment.sequence}")
        note = " ".join([str(attachment.sequence), *(f"[{n}]" for n in notes)])
        return note, (stamp_ns, points), not notes
