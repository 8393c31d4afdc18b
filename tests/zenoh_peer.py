"""A controller-side zenoh peer for the serve tests: listens on a loopback port, records what serve publishes."""

import json
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import zenoh

from s2p2_edge.messages import MessageError, codec_for

REPO = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_until(predicate, timeout=60.0) -> bool:
    """Poll ``predicate`` every 50 ms until it holds (True) or ``timeout`` seconds pass (False)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.05)
    return False


class Controller:
    """A zenoh peer listening on a loopback port, recording what the planner publishes."""

    def __init__(self, port: int, robot: str = "testchair") -> None:
        config = zenoh.Config()
        config.insert_json5("mode", '"peer"')
        config.insert_json5("scouting/multicast/enabled", "false")
        config.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
        self.session = zenoh.open(config)
        self.prefix = f"s2p2/{robot}"
        self.paths, self.status, self.alive, self.cdr, self.malformed = [], [], [], [], []
        self.lock = threading.Lock()
        self.subs = [
            self.session.declare_subscriber(f"{self.prefix}/path", self._on_path),
            self.session.declare_subscriber(
                f"{self.prefix}/status", lambda s: self.status.append(json.loads(s.payload.to_bytes()))
            ),
            self.session.liveliness().declare_subscriber(
                f"{self.prefix}/alive", lambda s: self.alive.append(str(s.kind))
            ),
        ]

    def _on_path(self, sample):
        data, enc = sample.payload.to_bytes(), str(sample.encoding)
        codec = codec_for(enc)  # the codec table, as a controller in Python would read it
        if codec is not None and codec.decode is None:  # nav_msgs/Path CDR: kept as bytes
            self.cdr.append((enc, data))
            return
        try:
            if codec is None:
                raise MessageError(f"unknown encoding {enc}")
            msg = codec.decode(data)
        except MessageError as err:  # recorded, so a test can assert there were none
            with self.lock:
                self.malformed.append((enc, str(err)))
            return
        with self.lock:
            self.paths.append((enc, msg))

    def send_goal(self, payload: bytes, encoding=None):
        self.session.put(f"{self.prefix}/goal", payload, encoding=encoding or zenoh.Encoding.APPLICATION_JSON)

    def send_odom(self, x: float, y: float, theta: float):
        self.session.put(
            f"{self.prefix}/odom",
            json.dumps({"x": x, "y": y, "theta": theta}).encode(),
            encoding=zenoh.Encoding.APPLICATION_JSON,
        )

    def notes(self) -> str:
        return " | ".join(s["note"] for s in list(self.status))

    def wait_for(self, predicate, timeout=60.0):
        return wait_until(predicate, timeout)

    def close(self):
        for s in self.subs:
            s.undeclare()
        self.session.close()


def serve(port, *extra):
    cmd = [
        sys.executable,
        "-m",
        "s2p2_edge",
        "serve",
        "--robot",
        "testchair",
        "--connect",
        f"tcp/127.0.0.1:{port}",
        *map(str, extra),
    ]
    return subprocess.Popen(
        cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=dict(os.environ)
    )
