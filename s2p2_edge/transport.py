"""Zenoh sessions and the topic layout of one robot's planner.

Topics under ``s2p2/<robot>/`` (``--prefix`` changes it): ``path`` (published, express, priority
INTERACTIVE_HIGH, congestion control DROP so a stalled subscriber never stalls the planner), ``status``
(published about once a second, JSON), ``goal`` (subscribed) and the liveliness token ``alive``, which
disappears when serve dies, or within the link lease (:attr:`ZenohOptions.lease_ms`, 1 s) when it hangs.

Secure by default (:meth:`ZenohOptions.check_secure`): a peer listens on loopback only
(:data:`DEFAULT_PEER_LISTEN`) unless told otherwise, and a session whose effective listen or connect
endpoints (from the options and from the zenoh config file) reach beyond loopback without TLS, or that
uses multicast scouting, is refused unless ``insecure`` is set: anyone who reaches such an endpoint
can set goals and publish forged paths. Secure means: a ``tls/`` or ``quic/`` endpoint (anywhere), a
local socket (``unixsock-stream/``, ``unixpipe/``), or an address on loopback (127.0.0.0/8, ::1,
``localhost``). ``0.0.0.0``, ``[::]``, a host name and a LAN address are beyond loopback.

Robot names and prefixes (:func:`check_robot_name`, :func:`check_prefix`): a robot name is one or more
of ``A-Z a-z 0-9 _ -``; a prefix is one or more such names joined by single ``/`` (no leading,
trailing or double ``/``). Zenoh's wildcards (``*``, ``**``, ``$*``), ``?``, ``#`` and spaces are
refused: ``--robot '*'`` would make this planner publish to, and take goals from, every robot.
"""

from __future__ import annotations

import ipaddress
import json
import re
from dataclasses import dataclass, field
from pathlib import Path

from .errors import UsageError

#: Where a peer listens when neither the options nor the zenoh config file say: loopback, a free port.
#: (zenoh's own default for a peer is tcp/[::]:0, every interface.)
DEFAULT_PEER_LISTEN = ("tcp/127.0.0.1:0",)
#: Link lease in milliseconds (zenoh's transport/link/tx/lease, 10 s by default): a peer that hears
#: nothing from serve for this long drops the link, and with it serve's liveliness token.
DEFAULT_LEASE_MS = 1000
#: Endpoint protocols that encrypt the link and authenticate the other side (certificates in the zenoh
#: config file, see deploy/zenoh/*-tls.json5).
SECURE_PROTOCOLS = ("tls", "quic")
#: Endpoint protocols that never leave this computer.
LOCAL_PROTOCOLS = ("unixsock-stream", "unixpipe")

_NAME = re.compile(r"[A-Za-z0-9_-]+")
NAME_RULE = "letters, digits, '_' and '-'"


def check_robot_name(robot: str) -> str:
    """``robot`` if it is a valid robot name (one or more of A-Z a-z 0-9 _ -), else a UsageError."""
    if not isinstance(robot, str) or not _NAME.fullmatch(robot):
        raise UsageError(
            f"robot name {robot!r} is not valid: use only {NAME_RULE} (no wildcards, spaces, "
            "'/', '?' or '#'), e.g. wheelchair or chair-7"
        )
    return robot


def check_prefix(prefix: str) -> str:
    """``prefix`` if it is a valid topic prefix (names of A-Z a-z 0-9 _ - joined by single '/'), else a
    UsageError."""
    if not isinstance(prefix, str) or not all(_NAME.fullmatch(part) for part in prefix.split("/")):
        raise UsageError(
            f"topic prefix {prefix!r} is not valid: use names of {NAME_RULE} joined by single "
            "'/' (not empty, no leading, trailing or double '/', no wildcards, spaces, '?' or "
            "'#'), e.g. fleet/chair-7"
        )
    return prefix


# ---- endpoint security ---------------------------------------------------------------------------


def _host(endpoint: str) -> str:
    """The host part of ``proto/host:port[?metadata][#config]`` ('' when there is none)."""
    address = endpoint.split("/", 1)[1] if "/" in endpoint else ""
    address = address.split("?", 1)[0].split("#", 1)[0]
    if address.startswith("["):
        return address[1 : address.find("]")] if "]" in address else address[1:]
    return address.rsplit(":", 1)[0] if ":" in address else address


def is_loopback_host(host: str) -> bool:
    """127.0.0.0/8, ::1 (also IPv4-mapped) and ``localhost``; anything else (0.0.0.0, ::, names) is not."""
    if host.lower() in ("localhost", "localhost."):
        return True
    try:
        address = ipaddress.ip_address(host.split("%", 1)[0])
    except ValueError:
        return False
    mapped = getattr(address, "ipv4_mapped", None)
    return address.is_loopback or (mapped is not None and mapped.is_loopback)


def is_secure_endpoint(endpoint: str) -> bool:
    """A TLS/QUIC endpoint, a local socket, or an endpoint on a loopback address."""
    protocol = endpoint.split("/", 1)[0].lower() if "/" in endpoint else ""
    if protocol in SECURE_PROTOCOLS or protocol in LOCAL_PROTOCOLS:
        return True
    return bool(protocol) and is_loopback_host(_host(endpoint))


def _config_json(config, key: str):
    try:
        return json.loads(config.get_json(key))
    except Exception:  # noqa: BLE001 - zenoh raises its own error type for a key it does not know
        return None


def _endpoints(value, mode: str) -> list[str]:
    """A config's ``listen/endpoints`` or ``connect/endpoints``: a list, or one list per mode."""
    if isinstance(value, dict):
        value = value.get(mode, [])
    return [str(e) for e in value] if isinstance(value, list) else []


@dataclass
class ZenohOptions:
    mode: str | None = "peer"  # peer or client; None: the config file's (a peer without one)
    connect: list[str] = field(default_factory=list)  # e.g. tls/192.168.1.10:7447
    #: Empty: the config file's listen endpoints, else for a peer DEFAULT_PEER_LISTEN (loopback).
    listen: list[str] = field(default_factory=list)
    multicast_scouting: bool = False
    config_file: Path | None = None  # a zenoh JSON5 config, passed through as is (TLS, access control, routers)
    #: Allow plain endpoints beyond loopback and multicast scouting (see check_secure).
    insecure: bool = False
    #: transport/link/tx/lease in ms, applied over the config file; None keeps the file's (or zenoh's 10 s).
    lease_ms: int | None = DEFAULT_LEASE_MS

    def _build(self):
        import zenoh

        if self.config_file is not None:
            try:
                config = zenoh.Config.from_file(str(self.config_file))
            except Exception as err:  # noqa: BLE001 - zenoh raises its own error type for unreadable configs
                raise UsageError(f"cannot read zenoh config {self.config_file}: {err}") from None
        else:
            config = zenoh.Config()
        if self.lease_ms is not None and not (isinstance(self.lease_ms, int) and self.lease_ms > 0):
            raise UsageError(f"the zenoh lease must be a positive number of milliseconds, got {self.lease_ms!r}")
        mode = self.mode
        if mode is None:  # the file's (zenoh's own default, a peer, when it says nothing)
            mode = (_config_json(config, "mode") if self.config_file is not None else None) or "peer"
        if mode not in ("peer", "client"):
            where = "" if self.mode is not None else f" (from {self.config_file})"
            raise UsageError(f"zenoh mode must be peer or client, got {mode!r}{where}")
        config.insert_json5("mode", json.dumps(mode))
        config.insert_json5("scouting/multicast/enabled", json.dumps(self.multicast_scouting))
        if self.connect:
            config.insert_json5("connect/endpoints", json.dumps(self.connect))
        if self.listen:
            config.insert_json5("listen/endpoints", json.dumps(self.listen))
        elif mode == "peer" and (
            _config_json(config, "listen/endpoints") == _config_json(zenoh.Config(), "listen/endpoints")
        ):
            # Neither we nor the file chose: zenoh would listen on tcp/[::]:0, every interface.
            config.insert_json5("listen/endpoints", json.dumps(list(DEFAULT_PEER_LISTEN)))
        if self.lease_ms is not None:
            config.insert_json5("transport/link/tx/lease", json.dumps(self.lease_ms))
        if mode == "peer" and not self.insecure:
            # Gossip would have a peer connect to every peer its neighbours know, plain TCP on the LAN
            # included: only the endpoints named here (and checked by check_secure) are connected.
            config.insert_json5("scouting/gossip/enabled", "false")
        return config

    def endpoints(self) -> dict[str, list[str]]:
        """The effective ``{"listen": [...], "connect": [...]}`` after the config file and the options."""
        config = self._build()
        mode = _config_json(config, "mode")
        return {key: _endpoints(_config_json(config, f"{key}/endpoints"), mode) for key in ("listen", "connect")}

    def insecure_endpoints(self) -> list[str]:
        """What reaches beyond loopback without TLS, e.g. ``["listen tcp/0.0.0.0:7447", "multicast scouting"]``
        (empty: secure). Ignores ``insecure``; a UsageError for an unreadable config file."""
        found = [
            f"{key} {e}" for key, endpoints in self.endpoints().items() for e in endpoints if not is_secure_endpoint(e)
        ]
        if self.multicast_scouting:
            found.append("multicast scouting")
        return found

    def check_secure(self) -> None:
        """A UsageError naming the endpoints that reach beyond loopback without TLS, unless ``insecure``."""
        if self.insecure:
            return
        found = self.insecure_endpoints()
        if found:
            where = f" (with {self.config_file})" if self.config_file is not None else ""
            raise UsageError(
                f"zenoh {', '.join(found)}{where}: beyond loopback without TLS, any host that reaches "
                "it can set goals and publish paths; use tls/ or quic/ endpoints "
                "(deploy/zenoh/planner-tls.json5) or loopback, or give --insecure to allow it"
            )

    def to_config(self):
        """The zenoh.Config to open; a UsageError for an unreadable config file or, unless ``insecure``,
        endpoints that are not secure (:meth:`check_secure`)."""
        self.check_secure()
        return self._build()


@dataclass(frozen=True)
class Topics:
    prefix: str

    @classmethod
    def for_robot(cls, robot: str, prefix: str | None = None) -> "Topics":
        """The topics under ``prefix``, else ``s2p2/<robot>``; a UsageError for an invalid robot name or
        prefix (see the module docstring)."""
        check_robot_name(robot)
        if prefix is not None:
            return cls(check_prefix(prefix))
        return cls(f"s2p2/{robot}")

    @property
    def path(self) -> str:
        return f"{self.prefix}/path"

    @property
    def status(self) -> str:
        return f"{self.prefix}/status"

    @property
    def goal(self) -> str:
        return f"{self.prefix}/goal"

    @property
    def odom(self) -> str:
        """Subscribed: the robot's pose in the world frame (for world goals and routes)."""
        return f"{self.prefix}/odom"

    @property
    def alive(self) -> str:
        return f"{self.prefix}/alive"


def sample_bytes(sample, key: str) -> bytes:
    """The payload of a sample a subscriber on ``key`` received, or a MessageError when it was not a put on
    exactly ``key``. A subscriber also receives puts on key expressions that merely intersect its key: a put
    on ``**`` or ``s2p2/*/goal`` from anyone reaches every goal subscriber, and a router's access control,
    which matches a rule only when the rule's key expression includes the put's, lets such puts through.
    A goal or a path must name its topic exactly."""
    from .messages import MessageError

    where = str(sample.key_expr)
    if where != key:
        raise MessageError(f"a sample on {where[:120]!r}, not on {key!r} (wildcard puts are refused)")
    if not str(sample.kind).endswith("PUT"):
        raise MessageError(f"a {str(sample.kind).rpartition('.')[2]} sample, not a PUT")
    return sample.payload.to_bytes()


def open_session(options: ZenohOptions):
    config = options.to_config()  # a UsageError for a bad config file or endpoints that are not secure
    import zenoh

    try:
        return zenoh.open(config)
    except Exception as err:  # noqa: BLE001 - zenoh reports endpoint and config problems with its own error type
        raise UsageError(f"cannot open the zenoh session: {err}") from None
