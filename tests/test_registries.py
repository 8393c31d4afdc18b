"""The extension points as another package would use them: a camera backend and a path codec registered
from outside the core files (in code, and from an installed package's entry points), then used by serve,
its command line and a controller."""

import json
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from s2p2_edge.errors import UsageError
from s2p2_edge.messages import CODECS, Codec, MessageError, PathMessage, codec_for, get_codec
from s2p2_edge.sources import (
    END_OF_STREAM,
    Backend,
    FrameSource,
    SourceInfo,
    SourceOptions,
    camera_help,
    make_source,
    parse_camera,
    register_backend,
    unregister_backend,
)
from s2p2_edge.registry import Registry

zenoh = pytest.importorskip("zenoh")

from zenoh_peer import REPO, Controller, free_port  # noqa: E402


class RepeatCamera(FrameSource):
    """A fake camera backend: the same few synthetic frames again and again, as fast as they are read
    (``live``: as a camera delivers them whether serve keeps up or not)."""

    kind = "repeat"

    def __init__(self, frames: int, live: bool) -> None:
        super().__init__()
        self.frames, self.live, self.paces_itself = frames, live, live
        self.reads = 0
        self._inner = make_source("synthetic:3", SourceOptions(width=96, height=64))
        self._cache = []

    def _open_impl(self) -> None:
        with self._inner as inner:
            self._cache = [inner.read() for _ in range(3)]
        self._info = SourceInfo(
            kind=self.kind,
            description="repeat camera",
            width=96,
            height=64,
            intrinsics=self._cache[0].intrinsics,
            depth_scale=0.001,
        )

    def _read_impl(self):
        if self.reads >= self.frames:
            return END_OF_STREAM
        frame = self._cache[self.reads % len(self._cache)]
        self.reads += 1
        frame.seq, frame.timestamp_ns = self.reads, time.time_ns()
        return frame

    def _close_impl(self) -> None:
        pass

    def _info_impl(self) -> SourceInfo:
        return self._info


def _frames_argument(text: str):
    return None if text.isdigit() else f"the number of frames is a positive integer, got '{text}'"


@pytest.fixture
def repeat_backends():
    """``repeat-live:N`` and ``repeat-file:N``: the same fake camera, live or not."""
    made = [
        register_backend(
            Backend(
                f"repeat_{mode}",
                lambda arg, opts, live=(mode == "live"): RepeatCamera(int(arg or 40), live),
                usage=f"repeat_{mode}[:N]",
                argument_name="N",
                check_argument=_frames_argument,
            )
        )
        for mode in ("live", "file")
    ]
    yield made
    for backend in made:
        unregister_backend(backend.scheme)


def test_a_registered_camera_backend_is_parsed_listed_and_built(repeat_backends):
    assert "repeat_live[:N]" in camera_help() and "synthetic" in camera_help()
    assert parse_camera("repeat_live:12").argument == "12"
    with pytest.raises(UsageError, match="positive integer"):
        parse_camera("repeat_live:many")
    with pytest.raises(ValueError, match="already registered"):
        register_backend(repeat_backends[0])
    with make_source("repeat_file:5") as src:
        assert [f.seq for f in src] == [1, 2, 3, 4, 5] and not src.live
    with make_source("repeat_live:1") as src:
        assert src.live and src.paces_itself and not src.host_clock


def _serve(source, port, encoding="s2p2-json"):
    from s2p2_edge.geometry import Pose2D
    from s2p2_edge.serve import ServeConfig, Server
    from s2p2_edge.transport import ZenohOptions

    server = Server(
        ServeConfig(
            model="astar",
            robot="testchair",
            goal=Pose2D(2.5, 0.0, 0.0),
            deadline_s=2.0,
            encoding=encoding,
            zenoh=ZenohOptions(connect=[f"tcp/127.0.0.1:{port}"]),
        ),
        source,
    )
    with source:
        assert server.run() == 0
    return server


def test_serve_treats_a_new_backend_by_what_it_declares_not_by_its_name(repeat_backends):
    """A live camera's stale frames are dropped (the newest wins); a recording's frames each wait their turn.
    The fake backend says which it is; serve has no list of names to miss it from."""
    port = free_port()
    c = Controller(port)
    try:
        live = _serve(make_source("repeat_live:150"), port)
        assert live.state.dropped > 0 and live.publisher.counters().count + live.state.dropped >= 150
        n = len(c.paths)
        recorded = _serve(make_source("repeat_file:25"), port)
        assert recorded.state.dropped == 0
        assert c.wait_for(lambda: len(c.paths) - n >= 25, 20)
        assert any(m.valid for _, m in c.paths[n:]) and not c.malformed
    finally:
        c.close()


def test_the_command_line_takes_a_registered_backend(repeat_backends, capsys):
    from s2p2_edge.cli import main

    assert main(["info", "--camera", "repeat_file:3"]) == 0
    assert "repeat camera" in capsys.readouterr().out
    assert main(["info", "--camera", "nosuchcam"]) == 2
    err = capsys.readouterr().err
    assert "unknown camera" in err and "repeat_live[:N]" in err and "Traceback" not in err


def _csv_encode(msg: PathMessage) -> bytes:
    head = f"{msg.seq},{msg.capture_ns},{msg.publish_ns},{msg.age_ns},{int(msg.valid)},{msg.reason}"
    rows = [",".join(f"{v:.4f}" for v in p) for p in (np.asarray(msg.points).reshape(-1, 3) if msg.valid else [])]
    return "\n".join([head, *rows]).encode()


def _csv_decode(data: bytes) -> PathMessage:
    try:
        head, *rows = data.decode().split("\n")
        seq, capture, publish, age, valid, reason = head.split(",", 5)
        points = np.array([[float(v) for v in r.split(",")] for r in rows]).reshape(-1, 3)
        return PathMessage(
            seq=int(seq),
            capture_ns=int(capture),
            publish_ns=int(publish),
            age_ns=int(age),
            goal=(0.0, 0.0, 0.0),
            valid=valid == "1",
            reason=reason,
            model="",
            points=points,
        )
    except ValueError as err:
        raise MessageError(f"bad csv path: {err}") from None


@pytest.fixture
def csv_codec():
    codec = CODECS.register(Codec("test-csv", "text/csv", "s2p2/Path/1", "text", _csv_encode, _csv_decode))
    yield codec
    CODECS.unregister(codec.name)


def test_a_registered_codec_is_what_serve_publishes_and_what_a_controller_reads(repeat_backends, csv_codec):
    assert get_codec("test-csv") is csv_codec and codec_for("text/csv;s2p2/Path/1") is csv_codec
    with pytest.raises(MessageError, match="unknown encoding.*test-csv"):
        get_codec("test-xml")
    port = free_port()
    c = Controller(port)  # decodes by the codec table, so it reads the new codec without knowing it
    try:
        _serve(make_source("repeat_file:6"), port, encoding="test-csv")
        assert c.wait_for(lambda: len(c.paths) >= 6, 20)
        assert {enc for enc, _ in c.paths} == {"text/csv;s2p2/Path/1"} and not c.malformed
        valid = [m for _, m in c.paths if m.valid]
        assert valid and all(m.points.shape == (25, 3) and np.isfinite(m.points).all() for m in valid)
    finally:
        c.close()


def test_a_text_codec_says_nothing_about_a_goal_json_and_cdr_labels_still_must_match():
    from s2p2_edge.messages import parse_goal

    assert parse_goal(b'{"x": 2, "y": 0}', "text/csv").x == 2.0  # a MIME type no json/cdr codec names
    with pytest.raises(MessageError, match="labelled application/cdr"):
        parse_goal(b'{"x": 2, "y": 0}', "application/cdr")


def test_registries_refuse_what_is_not_theirs():
    reg = Registry("widget", int, str)
    with pytest.raises(TypeError, match="must be a int"):
        reg.register("seven")
    with pytest.raises(ValueError, match="form"):
        Codec("x", "text/x", "s", "yaml", _csv_encode)
    with pytest.raises(ValueError, match="lower-case identifier"):
        Backend("My Cam", lambda a, o: None, usage="?")


PLUGIN = """
import time
from s2p2_edge.sources import Backend, END_OF_STREAM, FrameSource, SourceInfo, make_source, SourceOptions
from s2p2_edge.messages import Codec, encode_json, decode_json

class Plugged(FrameSource):
    kind = "plugged"
    def __init__(self):
        super().__init__()
        self.inner = make_source("synthetic:5", SourceOptions(width=64, height=48))
    def _open_impl(self):
        self.inner.open()
    def _read_impl(self):
        return self.inner.read()
    def _close_impl(self):
        self.inner.close()
    def _info_impl(self):
        info = self.inner.info()
        info.kind, info.description = "plugged", "a camera from an installed plugin"
        return info

camera = Backend("plugged", lambda arg, opts: Plugged(), usage="plugged", argument="none")

def codec():
    return Codec("plugged-json", "application/json", "plugged/Path/1", "json", encode_json, decode_json)

def broken():
    raise RuntimeError("this plugin is broken")
"""


def test_an_installed_package_adds_a_camera_and_a_codec_through_entry_points(tmp_path):
    """As `pip install` would leave it: a module and its dist-info with entry points, on the path of a fresh
    process; a broken plugin beside it is skipped with a warning and the built-in cameras still work."""
    (tmp_path / "s2p2_plugged.py").write_text(textwrap.dedent(PLUGIN))
    info = tmp_path / "s2p2_plugged-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: s2p2-plugged\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(
        "[s2p2_edge.sources]\nplugged = s2p2_plugged:camera\n"
        "broken = s2p2_plugged:broken\n\n"
        "[s2p2_edge.codecs]\nplugged-json = s2p2_plugged:codec\n"
    )
    env = {"PYTHONPATH": f"{tmp_path}:{REPO}", "PATH": "/usr/bin:/bin"}
    run = subprocess.run(
        [sys.executable, "-m", "s2p2_edge", "info", "--camera", "plugged", "--json"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
        env=env,
    )
    assert run.returncode == 0, run.stderr
    assert json.loads(run.stdout)["description"] == "a camera from an installed plugin"
    assert "broken" in run.stderr and "this plugin is broken" in run.stderr and "Traceback" not in run.stderr
    usage = subprocess.run(
        [sys.executable, "-m", "s2p2_edge", "serve", "--help"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
        env=env,
    )
    assert usage.returncode == 0 and "plugged-json" in usage.stdout and "plugged" in usage.stdout
