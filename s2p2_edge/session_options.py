"""The options every command that opens a zenoh session offers (serve, echo): endpoints, mode, TLS, and the
ROS 2 profile, as tables (:mod:`s2p2_edge.options`), and the typed options they make."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Mapping

from .errors import UsageError
from .options import FLAG, LIST, Option
from .ros2 import ROUTER_ENDPOINT, Ros2Options
from .transport import DEFAULT_LEASE_MS, DEFAULT_PEER_LISTEN, NAME_RULE, ZenohOptions

ZENOH = "zenoh"
ROS2 = "ROS 2 (rmw_zenoh)"

#: The --help descriptions of the groups (serve's ROS 2 group; echo's says what echo does).
SESSION_GROUPS = {
    ZENOH: f"Secure by default: a peer listens on loopback only ({DEFAULT_PEER_LISTEN[0]}) unless --listen or "
    "--zenoh-config says otherwise, and listen or connect endpoints beyond loopback (0.0.0.0, [::], a host "
    "name, a LAN address) must be tls/ or quic/ (certificates in --zenoh-config, see "
    "deploy/zenoh/planner-tls.json5), else serve refuses to start without --insecure. The link lease is "
    f"{DEFAULT_LEASE_MS} ms: a hung planner's liveliness token goes within about a second.",
    ROS2: "Also speak ROS 2's own zenoh middleware, beside the s2p2 topics: publish nav_msgs/Path and "
    "diagnostic_msgs/DiagnosticArray, take geometry_msgs/PoseStamped goals (RViz's 2D Goal Pose) and "
    "nav_msgs/Odometry, with rmw_zenoh's keys, attachments and graph tokens; connects to the rmw_zenohd router "
    f"on {ROUTER_ENDPOINT} unless --connect says otherwise (docs/messages.md).",
}
ECHO_ROS2 = (
    "Also speak ROS 2's own zenoh middleware, beside the s2p2 topics: read nav_msgs/Path from a planner's "
    "ROS 2 path topic, as a ROS node would (attachment and graph checked); connects to the rmw_zenohd router "
    f"on {ROUTER_ENDPOINT} unless --connect says otherwise (docs/messages.md)."
)


ZENOH_OPTIONS = [
    Option(
        "robot",
        f"topics live under s2p2/ROBOT/; ROBOT is {NAME_RULE} only (default: %(default)s)",
        default="wheelchair",
        group=ZENOH,
    ),
    Option(
        "prefix",
        f"another topic prefix instead of s2p2/ROBOT: names of {NAME_RULE} joined by single '/', e.g. "
        "fleet/chair-7 (no wildcards)",
        group=ZENOH,
    ),
    Option(
        "mode",
        "default: the --zenoh-config file's mode, else peer (a file's mode is kept unless this says otherwise)",
        choices=("peer", "client"),
        group=ZENOH,
    ),
    Option(
        "connect",
        "endpoint to connect to, e.g. tcp/127.0.0.1:7447 or tls/192.168.10.2:7447",
        kind=LIST,
        default=(),
        group=ZENOH,
    ),
    Option(
        "listen",
        "endpoint to listen on, e.g. tcp/127.0.0.1:7447 or tls/192.168.10.1:7447 (default for a peer: "
        f"{DEFAULT_PEER_LISTEN[0]}, or the --zenoh-config file's)",
        kind=LIST,
        default=(),
        group=ZENOH,
    ),
    Option(
        "multicast-scouting",
        "find peers by multicast (off by default; needs --insecure: it connects to any peer found)",
        kind=FLAG,
        default=False,
        group=ZENOH,
    ),
    Option(
        "zenoh-config",
        "a zenoh JSON5 config file, passed through as is (its listen and connect endpoints are checked as well)",
        Path,
        group=ZENOH,
    ),
    Option(
        "insecure",
        "allow plain (non-TLS) endpoints beyond loopback and multicast scouting: any host that "
        "reaches them can set goals and publish paths",
        kind=FLAG,
        default=False,
        group=ZENOH,
    ),
]


def ros2_options(echo: bool = False) -> list[Option]:
    """The ROS 2 profile's options: serve's, or echo's few (it reads the path topic only)."""
    options = [
        Option("ros2", "turn the ROS 2 profile on", kind=FLAG, default=False, group=ROS2),
        Option("ros-domain-id", "0..232 (default: $ROS_DOMAIN_ID, else 0)", int, group=ROS2),
        Option("ros-path-topic", "default: %(default)s", default=Ros2Options.path_topic, group=ROS2),
    ]
    if echo:
        return options
    return options + [
        Option("ros-node", "the node's name in the graph (default: %(default)s)", default=Ros2Options.node, group=ROS2),
        Option("ros-goal-topic", "default: %(default)s (RViz's)", default=Ros2Options.goal_topic, group=ROS2),
        Option("ros-odom-topic", "default: %(default)s", default=Ros2Options.odom_topic, group=ROS2),
        Option("ros-status-topic", "default: %(default)s", default=Ros2Options.status_topic, group=ROS2),
    ]


def _domain_id(values: Mapping[str, Any]) -> int:
    if values.get("ros_domain_id") is not None:
        return int(values["ros_domain_id"])
    text = os.environ.get("ROS_DOMAIN_ID", "").strip()
    if not text:
        return 0
    if not text.isdigit():
        raise UsageError(f"ROS_DOMAIN_ID={text!r} is not a domain id (0..232); set it right or give --ros-domain-id")
    return int(text)


def ros2_from(values: Mapping[str, Any]) -> Ros2Options | None:
    """The ROS 2 profile the values ask for (None: off); a UsageError for a domain id or a name that is not
    valid."""
    if not values.get("ros2"):
        return None
    return Ros2Options(
        domain_id=_domain_id(values),
        node=values.get("ros_node", Ros2Options.node),
        path_topic=values.get("ros_path_topic", Ros2Options.path_topic),
        goal_topic=values.get("ros_goal_topic", Ros2Options.goal_topic),
        odom_topic=values.get("ros_odom_topic", Ros2Options.odom_topic),
        status_topic=values.get("ros_status_topic", Ros2Options.status_topic),
    )


def zenoh_from(values: Mapping[str, Any], check_secure: bool = True) -> ZenohOptions:
    """The zenoh options the values give; with ``check_secure``, a UsageError naming the endpoints that are not
    secure (without insecure), or for an unreadable zenoh config. With ros2 and nothing to connect to, the
    rmw_zenohd router on this host."""
    connect = list(values.get("connect") or [])
    if values.get("ros2") and not connect and values.get("zenoh_config") is None:
        connect = [ROUTER_ENDPOINT]
    options = ZenohOptions(
        mode=values.get("mode"),
        connect=connect,
        listen=list(values.get("listen") or []),
        multicast_scouting=bool(values.get("multicast_scouting")),
        config_file=values.get("zenoh_config"),
        insecure=bool(values.get("insecure")),
    )
    if check_secure:
        options.check_secure()
    return options
