"""Zenoh sessions and the topic layout of one robot's planner.

Topics under ``s2p2/<robot>/`` (``--prefix`` changes it): ``path`` (published, express, priority
INTERACTIVE_HIGH, congestion control DROP so a stalled subscriber never stalls the planner), ``status``
(published about once a second, JSON), ``goal`` (subscribed) and the liveliness token ``alive``, which
disappears when serve dies.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from .errors import UsageError


@dataclass
class ZenohOptions:
    mode: str = "peer"  # peer or client
    connect: list[str] = field(default_factory=list)  # e.g. tcp/192.168.1.10:7447
    listen: list[str] = field(default_factory=list)
    multicast_scouting: bool = False
    config_file: Path | None = None  # a zenoh JSON5 config, passed through as is (TLS, access control, routers)

    def to_config(self):
        import zenoh

        if self.config_file is not None:
            try:
                config = zenoh.Config.from_file(str(self.config_file))
            except Exception as err:  # zenoh raises its own error type for unreadable configs
                raise UsageError(f"cannot read zenoh config {self.config_file}: {err}") from None
        else:
            config = zenoh.Config()
        if self.mode not in ("peer", "client"):
            raise UsageError(f"zenoh mode must be peer or client, got '{self.mode}'")
        config.insert_json5("mode", json.dumps(self.mode))
        config.insert_json5("scouting/multicast/enabled", json.dumps(self.multicast_scouting))
        if self.connect:
            config.insert_json5("connect/endpoints", json.dumps(self.connect))
        if self.listen:
            config.insert_json5("listen/endpoints", json.dumps(self.listen))
        return config


@dataclass(frozen=True)
class Topics:
    prefix: str

    @classmethod
    def for_robot(cls, robot: str, prefix: str | None = None) -> "Topics":
        base = prefix if prefix is not None else f"s2p2/{robot}"
        return cls(base.rstrip("/"))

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


def open_session(options: ZenohOptions):
    import zenoh

    try:
        return zenoh.open(options.to_config())
    except Exception as err:  # zenoh reports endpoint and config problems with its own error type
        raise UsageError(f"cannot open the zenoh session: {err}") from None
