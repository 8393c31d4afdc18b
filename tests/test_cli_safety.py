"""Issue 12, "Valid must mean safe": serve is secure by default and refuses what it cannot serve safely.

Loopback only, free ports, every wait bounded. serve runs in its own process where the claim is about
the process (what it listens on, its liveliness lease, Ctrl-C, tracebacks); argument checks run
``s2p2_edge.cli.main`` in this process with the Server replaced (nothing is planned or published).
"""

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from s2p2_edge import cli
from s2p2_edge.errors import UsageError
from s2p2_edge.geometry import Pose2D
from s2p2_edge.messages import MessageError
from s2p2_edge.safety import SAFETY_COSTMAP
from s2p2_edge.transport import Topics, ZenohOptions

REPO = Path(__file__).resolve().parents[1]


def run_cli(*args, timeout=60):
    return subprocess.run(
        [sys.executable, "-m", "s2p2_edge", *map(str, args)], capture_output=True, text=True, timeout=timeout, cwd=REPO
    )


def assert_one_line_error(result, *fragments, code=2):
    assert result.returncode == code, (result.returncode, result.stderr[-2000:])
    assert "Traceback" not in result.stderr, result.stderr[-2000:]
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, result.stderr[-2000:]
    for fragment in fragments:
        assert fragment in lines[0], lines[0]


class FakeServer:
    """Stands in for serve.Server: records the ServeConfig the command line built."""

    configs: list = []

    def __init__(self, config, source):
        FakeServer.configs.append(config)

    def run(self):
        return 0

    def failure_message(self):
        return None


@pytest.fixture
def main(monkeypatch, capsys):
    """``main("serve", ...)`` -> (exit code, stderr) in this process, with serve's Server replaced."""
    from s2p2_edge.cli import serve as serve_cli

    monkeypatch.setattr(serve_cli, "Server", FakeServer)
    monkeypatch.setattr(serve_cli, "install_signal_handlers", lambda server: None)
    FakeServer.configs = []

    def call(*argv):
        capsys.readouterr()
        try:
            code = cli.main([str(a) for a in argv])
        except SystemExit as exit_:  # argparse's own errors (the type= checks)
            code = exit_.code
        return code, capsys.readouterr().err

    return call


def assert_usage(result, *fragments):
    code, err = result
    lines = [line for line in err.splitlines() if line.strip()]
    assert code == 2 and len(lines) == 1, (code, err)
    for fragment in fragments:
        assert fragment in lines[0], lines[0]


SERVE = ("serve", "--camera", "synthetic:1", "--frames", "1", "--model", "astar")


# ---- 1. secure by default ----------------------------------------------------------------------


@pytest.mark.parametrize(
    "endpoint, secure",
    [
        ("tcp/127.0.0.1:7447", True),
        ("tcp/127.8.9.10:1", True),
        ("tcp/[::1]:7447", True),
        ("tcp/localhost:7447", True),
        ("tls/0.0.0.0:7447", True),
        ("quic/[::]:7447", True),
        ("tls/192.168.10.1:7447", True),
        ("tcp/127.0.0.1:7447#iface=lo", True),
        ("tcp/0.0.0.0:7447", False),
        ("tcp/[::]:0", False),
        ("tcp/192.168.10.1:7447", False),
        ("tcp/wheelchair.local:7447", False),
        ("udp/10.0.0.2:7447", False),
        ("ws/[fd00::2]:80", False),
        ("tcp/localhost.evil.example:7447", False),
        ("nonsense", False),
    ],
)
def test_endpoint_security(endpoint, secure):
    from s2p2_edge.transport import is_secure_endpoint

    assert is_secure_endpoint(endpoint) is secure


def test_default_and_file_endpoints_are_checked(tmp_path):
    assert ZenohOptions().endpoints() == {"listen": ["tcp/127.0.0.1:0"], "connect": []}  # zenoh's own: [::]:0
    assert ZenohOptions().insecure_endpoints() == []
    config = tmp_path / "wide.json5"
    config.write_text('{ listen: { endpoints: ["tcp/[::]:7447"] }, connect: { endpoints: ["tcp/10.1.2.3:7447"] } }')
    options = ZenohOptions(config_file=config)
    assert options.insecure_endpoints() == ["listen tcp/[::]:7447", "connect tcp/10.1.2.3:7447"]
    with pytest.raises(UsageError, match=r"tcp/\[::\]:7447.*--insecure"):
        options.to_config()
    ZenohOptions(config_file=config, insecure=True).to_config()  # allowed when asked for
    per_mode = tmp_path / "per-mode.json5"
    per_mode.write_text('{ listen: { endpoints: { peer: ["tcp/0.0.0.0:0"], client: [] } } }')
    assert ZenohOptions(config_file=per_mode).insecure_endpoints() == ["listen tcp/0.0.0.0:0"]
    assert ZenohOptions(mode="client", config_file=per_mode).insecure_endpoints() == []
    tls = REPO / "deploy" / "zenoh" / "planner-tls.json5"
    assert ZenohOptions(mode="client", config_file=tls).insecure_endpoints() == []
    assert ZenohOptions(multicast_scouting=True).insecure_endpoints() == ["multicast scouting"]
    assert json.loads(ZenohOptions().to_config().get_json("transport/link/tx/lease")) == 1000


def test_plain_endpoints_beyond_loopback_need_insecure(main, tmp_path):
    assert_usage(main(*SERVE, "--listen", "tcp/0.0.0.0:7447"), "tcp/0.0.0.0:7447", "--insecure", "TLS")
    assert_usage(main(*SERVE, "--connect", "tcp/192.168.10.2:7447"), "tcp/192.168.10.2:7447", "--insecure")
    assert_usage(main(*SERVE, "--multicast-scouting"), "multicast scouting", "--insecure")
    wide = tmp_path / "wide.json5"
    wide.write_text('{ listen: { endpoints: ["tcp/[::]:7447"] } }')
    assert_usage(main(*SERVE, "--zenoh-config", wide), "tcp/[::]:7447", str(wide))
    assert_usage(main("echo", "--seconds", "0.1", "--listen", "tcp/0.0.0.0:0"), "tcp/0.0.0.0:0", "--insecure")
    toml = tmp_path / "serve.toml"
    toml.write_text('listen = ["tcp/0.0.0.0:7447"]\n')
    assert_usage(main(*SERVE, "--config", toml), "tcp/0.0.0.0:7447", "--insecure")
    assert FakeServer.configs == []
    assert main(*SERVE, "--listen", "tcp/0.0.0.0:7447", "--insecure") == (0, "")
    config = FakeServer.configs[-1]
    assert config.insecure is True and config.zenoh.insecure is True
    assert (
        main(*SERVE, "--listen", "tls/0.0.0.0:7447", "--zenoh-config", REPO / "deploy" / "zenoh" / "planner-tls.json5")[
            0
        ]
        == 0
    )
    assert main(*SERVE)[0] == 0 and FakeServer.configs[-1].insecure is False


def test_deployed_serve_toml_is_secure():
    from s2p2_edge import doctor

    check = doctor.check_zenoh_tls(REPO / "deploy" / "config" / "serve.toml")
    assert check.status == "OK", check.line()
    text = (REPO / "deploy" / "config" / "serve.toml").read_text()
    assert "0.0.0.0" not in [line for line in text.splitlines() if line.startswith("listen")][0]
    assert "planner-tls.json5" in text


def test_doctor_reports_serve_endpoints(tmp_path):
    from s2p2_edge import doctor

    plain = tmp_path / "plain.toml"
    plain.write_text('listen = ["tcp/0.0.0.0:7447"]\n')
    check = doctor.check_zenoh_tls(plain)
    assert check.status == "FAIL" and check.failed and "tcp/0.0.0.0:7447" in check.message and "tls/" in check.fix
    allowed = tmp_path / "allowed.toml"
    allowed.write_text('listen = ["tcp/0.0.0.0:7447"]\ninsecure = true\n')
    check = doctor.check_zenoh_tls(allowed)
    assert check.status == "WARN" and not check.failed and "insecure" in check.message
    with pytest.raises(UsageError):
        doctor.check_zenoh_tls(tmp_path / "missing.toml")
    assert "zenoh-tls" in doctor.CHECKS


def _listening_sockets(pid: int) -> list[str]:
    """The local addresses ('127.0.0.1:40123', '[::]:40123') of the TCP sockets process ``pid`` listens on."""
    inodes = set()
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            target = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    found = []
    for table, v6 in (("tcp", False), ("tcp6", True)):
        with open(f"/proc/{pid}/net/{table}") as fh:
            for row in fh.readlines()[1:]:
                fields = row.split()
                if fields[3] != "0A" or fields[9] not in inodes:  # 0A: LISTEN
                    continue
                hex_ip, hex_port = fields[1].split(":")
                raw = bytes.fromhex(hex_ip)
                if v6:  # four little-endian 32-bit words
                    import ipaddress

                    words = b"".join(raw[i : i + 4][::-1] for i in range(0, 16, 4))
                    found.append(f"[{ipaddress.IPv6Address(words)}]:{int(hex_port, 16)}")
                else:
                    found.append(f"{'.'.join(str(b) for b in raw[::-1])}:{int(hex_port, 16)}")
    return found


@pytest.mark.skipif(not Path("/proc/self/net/tcp").exists(), reason="needs Linux /proc")
def test_serve_listens_on_loopback_only_by_default(controller):
    from zenoh_peer import serve

    proc = serve(controller.port, "--camera", "synthetic:3", "--realtime", "--fps", 5, "--model", "astar")
    try:
        assert controller.wait_for(lambda: "SampleKind.PUT" in controller.alive, 60), proc.stderr
        sockets = _listening_sockets(proc.pid)
    finally:
        proc.kill()
        proc.wait(timeout=10)
    assert sockets, "serve listens nowhere (zenoh's default peer listener is expected, on loopback)"
    assert all(s.startswith(("127.", "[::1]")) for s in sockets), sockets


def test_a_frozen_serve_loses_its_liveliness_token_within_seconds(controller):
    """The issue: "The liveliness token survives a 10 s freeze". serve's link lease is 1 s now."""
    from zenoh_peer import serve

    proc = serve(controller.port, "--camera", "synthetic:3", "--realtime", "--fps", 5, "--model", "astar")
    try:
        assert controller.wait_for(lambda: "SampleKind.PUT" in controller.alive, 60)
        time.sleep(0.5)
        proc.send_signal(signal.SIGSTOP)
        t0 = time.monotonic()
        gone = controller.wait_for(lambda: "SampleKind.DELETE" in controller.alive, 6.0)
        elapsed = time.monotonic() - t0
    finally:
        proc.send_signal(signal.SIGCONT)
        proc.kill()
        proc.wait(timeout=10)
    assert gone and elapsed < 3.0, f"token still there {elapsed:.1f} s after serve froze"


# ---- 2. robot names and prefixes -----------------------------------------------------------------


@pytest.mark.parametrize("robot", ["*", "**", "$*", "a*", "a b", "a?b", "a#b", "", "a/b", "/a", "a/", " ", "é"])
def test_bad_robot_names(robot):
    with pytest.raises(UsageError, match="robot name"):
        Topics.for_robot(robot)


@pytest.mark.parametrize(
    "prefix", ["", "/", "//", "a//b", "/a", "a/", "a/*", "**", "a/$*", "a b/c", "a?", "a#b", "s2p2/ x"]
)
def test_bad_prefixes(prefix):
    with pytest.raises(UsageError, match="topic prefix"):
        Topics.for_robot("wheelchair", prefix)


def test_good_names_and_prefixes():
    assert Topics.for_robot("chair-7_B").path == "s2p2/chair-7_B/path"
    assert Topics.for_robot("wheelchair", "fleet/chair-7").alive == "fleet/chair-7/alive"


def test_bad_robot_and_prefix_on_the_command_line(main):
    assert_one_line_error(run_cli("serve", "--robot", "a b?#", "--camera", "synthetic"), "robot name")
    assert_one_line_error(run_cli("serve", "--prefix", "", "--camera", "synthetic"), "topic prefix")
    assert_usage(main(*SERVE, "--prefix", "/"), "topic prefix")
    assert_usage(main(*SERVE, "--robot", "*"), "robot name")
    assert_usage(main("echo", "--seconds", "0.1", "--robot", "**"), "robot name")
    assert FakeServer.configs == []


# ---- 3. values -----------------------------------------------------------------------------------


@pytest.mark.parametrize("flag", ["--deadline", "--odom-timeout", "--range", "--reach", "--max-world-goal"])
@pytest.mark.parametrize("value", ["nan", "inf", "-inf", "-1", "0", "x"])
def test_durations_and_distances_are_finite_and_positive(main, flag, value):
    assert_usage(main(*SERVE, f"{flag}={value}"), flag, "positive")
    assert FakeServer.configs == []


def test_config_file_numbers_are_checked_too(main, tmp_path):
    toml = tmp_path / "serve.toml"
    toml.write_text("deadline = nan\n")  # TOML has nan and inf
    assert_usage(main(*SERVE, "--config", toml), "deadline")
    toml.write_text("odom_timeout = inf\n")
    assert_usage(main(*SERVE, "--config", toml), "odom_timeout")


@pytest.mark.parametrize(
    "goal, fragment",
    [
        ("", "x,y,theta"),
        ("100,0,0", "x 0..10 m, y -5..5 m"),
        ("-1,0,0", "planning window"),
        ("5,6,0", "planning window"),
        ("0.1,0.1,0", "closer than 0.3 m"),
        ("0,0,0", "closer than"),
        ("nan,0,0", "finite"),
        ("3,inf,0", "finite"),
        ("3,0,nan", "finite"),
    ],
)
def test_bad_local_goals_are_refused(main, goal, fragment):
    assert_usage(main(*SERVE, f"--goal={goal}"), "--goal", fragment)
    assert FakeServer.configs == []


@pytest.mark.parametrize("goal", ["", "inf,0,0", "1,nan,0", "1,2,3,4", "1"])
def test_bad_world_goals_are_refused(main, goal):
    assert_usage(main(*SERVE, f"--goal-world={goal}"), "--goal-world")


def test_a_goal_without_a_heading_faces_ahead(main):
    """x,y as bench takes it: theta 0 (one goal parser for every command)."""
    assert main(*SERVE, "--goal", "4,1")[0] == 0 and FakeServer.configs[-1].goal == Pose2D(4.0, 1.0, 0.0)
    assert main(*SERVE, "--goal-world", "12,3")[0] == 0 and FakeServer.configs[-1].world_goal == Pose2D(12.0, 3.0, 0.0)


def test_good_values_reach_the_server_config(main):
    assert main(*SERVE, "--goal", "10,-5,0.5", "--deadline", "0.2", "--max-world-goal", "50") == (0, "")
    config = FakeServer.configs[-1]
    assert config.goal == Pose2D(10.0, -5.0, 0.5) and config.deadline_s == 0.2 and config.max_world_goal_m == 50.0
    assert main(*SERVE, "--goal-world", "1000,0,0")[0] == 0  # the distance to the robot is checked at run time
    assert FakeServer.configs[-1].max_world_goal_m == 200.0


def test_check_local_goal_for_the_goal_topic():
    from s2p2_edge.goals import GoalError, check_local_goal

    grid = SAFETY_COSTMAP.grid
    check_local_goal(Pose2D(3.0, 0.5, 0.2), grid)
    for goal in (Pose2D(100.0, 0.0), Pose2D(5.0, -5.5), Pose2D(0.2, 0.0), Pose2D(math.nan, 0.0)):
        with pytest.raises(GoalError) as err:
            check_local_goal(goal, grid)
        assert isinstance(err.value, MessageError) and isinstance(err.value, ValueError)
    with pytest.raises(GoalError, match=r"x 0\.\.10 m, y -5\.\.5 m"):
        check_local_goal(Pose2D(100.0, 0.0), grid)


# ---- 4. no tracebacks, exit codes ------------------------------------------------------------------


def test_unreadable_config_files_are_one_line(tmp_path):
    noise = tmp_path / "noise.toml"
    noise.write_bytes(bytes(range(256)) * 4)
    assert_one_line_error(run_cli("serve", "--config", noise), "noise.toml", "UTF-8")
    utf16 = tmp_path / "utf16.toml"
    utf16.write_text('camera = "synthetic"\n', encoding="utf-16")
    assert_one_line_error(run_cli("serve", "--config", utf16), "utf16.toml", "UTF-8")


def test_profile_out_into_a_missing_directory(main, tmp_path):
    assert_one_line_error(
        run_cli("serve", "--camera", "synthetic", "--goal", "3,0,0", "--profile-out", tmp_path / "missing" / "p.jsonl"),
        "--profile-out",
        "does not exist",
    )
    assert_usage(main(*SERVE, "--profile-out", tmp_path), "--profile-out", "directory")
    assert_usage(main(*SERVE, "--ort-profile", tmp_path / "missing" / "ort"), "--ort-profile", "does not exist")
    assert main(*SERVE, "--ort-profile", tmp_path / "ort")[0] == 0


@pytest.fixture
def sigint_default():
    """Children get SIGINT's default action even when pytest runs as a background job (SIGINT ignored)."""
    before = signal.getsignal(signal.SIGINT)
    if before is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, before)


# 0.1 and 0.3 s: Python is importing the command line (before main()'s handling before this change);
# 1.0 s: importing or loading the model, before the Server's own handlers. "running" waits for the
# liveliness token: the Server's handlers are in place, so exit 130 there needs Server.run to return 130
# on SIGINT (s2p2_edge/serve/server.py); the "interrupted" line is printed by main() for that return code.
@pytest.mark.parametrize("delay", [0.1, 0.3, 1.0, "running"])
def test_sigint_at_any_moment_is_one_line_and_130(delay, sigint_default, controller):
    from zenoh_peer import serve

    for _ in range(3):
        proc = serve(controller.port, "--camera", "synthetic:3", "--realtime", "--fps", 5)
        try:
            if delay == "running":
                assert controller.wait_for(lambda: "SampleKind.PUT" in controller.alive, 60)
            else:
                time.sleep(delay)
            proc.send_signal(signal.SIGINT)
            _, err = proc.communicate(timeout=30)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.communicate()
        # on a loaded machine 0.1 s can land inside the interpreter's own start (its site module), before any
        # of the program runs: Python reports that itself, and no program can; try that moment again
        if "init_import_site" not in err:
            break
    assert "Traceback" not in err, err[-3000:]
    lines = [line for line in err.splitlines() if line.strip() and "Warning" not in line]
    assert proc.returncode == 130, (proc.returncode, err[-3000:])
    assert lines[-1:] == ["s2p2-edge serve: interrupted"], err[-3000:]


# A Ctrl-C that lands while Python runs a weakref callback (importlib's module-lock cleanup, as CI once hit
# at 0.1 s) cannot propagate: Python prints it as "Exception ignored ... Traceback" and goes on. The command
# line drops that print and still ends with one line and 130, because the interrupt is remembered.
_INTERRUPT_IN_A_CALLBACK = """
import argparse, sys, types, weakref
from s2p2_edge import cli

def run(args):
    class Thing: pass
    thing = Thing()
    ref = weakref.ref(thing, lambda _: cli._on_sigint(2, None))  # the signal arrives inside the callback
    del thing
    cli.raise_if_interrupted()
    return 0

command = types.SimpleNamespace(add_parser=lambda sub: sub.add_parser("serve"), run=run)
cli.COMMANDS = (command,)
sys.exit(cli.main(["serve"]))
"""


def _as_from_a_terminal():
    """A child with Ctrl-C's default disposition, as a shell gives a program it starts (a test runner's
    worker may ignore SIGINT, and a child would inherit that)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def test_an_interrupt_inside_a_weakref_callback_is_one_line_and_130():
    proc = subprocess.run(
        [sys.executable, "-c", _INTERRUPT_IN_A_CALLBACK],
        capture_output=True,
        text=True,
        timeout=60,
        preexec_fn=_as_from_a_terminal,
    )
    assert "Traceback" not in proc.stderr and "Exception ignored" not in proc.stderr, proc.stderr
    assert proc.returncode == 130, (proc.returncode, proc.stderr)
    assert proc.stderr.splitlines() == ["s2p2-edge serve: interrupted"]
