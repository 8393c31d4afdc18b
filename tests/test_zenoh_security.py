"""The zenoh configurations in deploy/zenoh/, run for real: a router in this process, clients beside it.

Certificates come from deploy/zenoh/make-certs.sh (openssl) in a temporary folder. The deploy files are
loaded as they are (zenoh validates every key) and only the certificate paths, the endpoint (a free port
on 127.0.0.1) and, for clients that must fail, the connect timeout are replaced.

Traffic runs for a window of seconds from publishers declared once, as serve and a controller do, and
every test counts what arrived: one early message proves nothing, since a zenoh 1.x client sends a
publication to the router only once the router has told it of a matching subscriber, and until that
answer comes it sends everything (so a first message can cross an access control that stops all later
ones). Each count that must be high is taken over the messages sent after a short settling time and,
separately, over the last half second of the window; each count that must be zero runs in the same
window as traffic that must arrive, so it cannot pass on a set-up that carries nothing.
"""

from __future__ import annotations

import contextlib
import json
import math
import shutil
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import pytest

zenoh = pytest.importorskip("zenoh")

REPO = Path(__file__).resolve().parents[1]
ZENOH_DIR = REPO / "deploy" / "zenoh"
MAKE_CERTS = ZENOH_DIR / "make-certs.sh"
WAIT_S = 3.0
SETTLE_S = 0.5  # declarations reach the router and come back to the publishers in well under this
LATE_S = 0.5  # the end of a window, where a set-up that lets only early messages through shows
DRAIN_S = 0.4  # after a window, for the last messages to arrive
MIN_FRACTION = 0.8  # of the messages sent after SETTLE_S (and of the late ones) that must arrive


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(predicate, timeout: float = WAIT_S, poll: float = 0.05) -> bool:
    """Poll ``predicate`` until it is true or ``timeout`` seconds have passed."""
    end = time.monotonic() + timeout
    while True:
        if predicate():
            return True
        if time.monotonic() >= end:
            return False
        time.sleep(poll)


@pytest.fixture(scope="module")
def certs(tmp_path_factory) -> Path:
    if shutil.which("openssl") is None:
        pytest.skip("openssl is not installed")
    out = tmp_path_factory.mktemp("certs")
    subprocess.run(["bash", str(MAKE_CERTS), str(out)], check=True, capture_output=True, timeout=60)
    return out


@pytest.fixture(scope="module")
def foreign_certs(tmp_path_factory) -> Path:
    """A second, unrelated CA with the same common names: what an attacker could make."""
    if shutil.which("openssl") is None:
        pytest.skip("openssl is not installed")
    out = tmp_path_factory.mktemp("foreign")
    subprocess.run(["bash", str(MAKE_CERTS), str(out)], check=True, capture_output=True, timeout=60)
    return out


def tls_config(
    name: str,
    certs: Path,
    endpoint: str,
    identity: str | None = None,
    *,
    ca: Path | None = None,
    fail_fast: bool = False,
    mtls: bool | None = None,
):
    """deploy/zenoh/NAME.json5 with the test's certificates and endpoint."""
    config = zenoh.Config.from_file(str(ZENOH_DIR / f"{name}.json5"))
    tls = {"root_ca_certificate": str(ca or certs / "ca.pem")}
    if name.startswith("router"):
        tls.update(listen_private_key=str(certs / "router.key"), listen_certificate=str(certs / "router.pem"))
        config.insert_json5("listen/endpoints", json.dumps([endpoint]))
    else:
        config.insert_json5("connect/endpoints", json.dumps([endpoint]))
        if identity is None:
            tls.update(connect_private_key=None, connect_certificate=None)
        else:
            tls.update(
                connect_private_key=str(certs / f"{identity}.key"), connect_certificate=str(certs / f"{identity}.pem")
            )
    if mtls is not None:
        tls["enable_mtls"] = mtls
    for key, value in tls.items():
        config.insert_json5(f"transport/link/tls/{key}", json.dumps(value))
    if fail_fast:
        config.insert_json5("connect/timeout_ms", "0")
    return config


@pytest.fixture(scope="module")
def router(certs):
    """The TLS router with access control (router-tls.json5) on a free port; yields the clients' endpoint."""
    port = free_port()
    session = zenoh.open(tls_config("router-tls", certs, f"tls/127.0.0.1:{port}"))
    try:
        # "localhost" is a subject alternative name of the router's certificate (make-certs.sh), as the
        # planner's config connects to it; verify_name_on_connect stays on.
        yield f"tls/localhost:{port}"
    finally:
        session.close()


@pytest.fixture
def sessions():
    opened = []

    def open_(config):
        session = zenoh.open(config)
        opened.append(session)
        return session

    yield open_
    for session in reversed(opened):
        with contextlib.suppress(zenoh.ZError):
            session.close()


# --------------------------------------------------------------------------- traffic for a window


class Inbox:
    """Every sample one subscriber received on one key, as (sender, seq) from ``sender:seq`` payloads.
    ``owner``: the sender name of the subscriber's own session, whose puts zenoh delivers locally."""

    def __init__(self, session, key: str, owner: str | None = None) -> None:
        self.key, self.owner = key, owner
        self.got: list[tuple[str, int]] = []
        self.subscriber = session.declare_subscriber(key, self._on_sample)

    def _on_sample(self, sample) -> None:
        sender, _, seq = sample.payload.to_bytes().decode(errors="replace").partition(":")
        self.got.append((sender, int(seq) if seq.isdigit() else -1))

    def seqs(self, sender: str) -> set[int]:
        return {seq for who, seq in list(self.got) if who == sender}

    def __len__(self) -> int:
        return len(self.got)


@dataclass
class Stream:
    """One publisher, declared once, putting ``sender:seq`` at ``hz`` during a window."""

    sender: str
    publisher: object
    hz: float
    sent: list[tuple[int, float]] = field(default_factory=list)  # seq, seconds into the window

    @classmethod
    def on(cls, session, key: str, sender: str, hz: float) -> "Stream":
        return cls(sender, session.declare_publisher(key), hz)


def run_window(streams: list[Stream], seconds: float) -> None:
    """Publish every stream at its rate for ``seconds``, then give the last messages DRAIN_S to arrive."""
    start = time.monotonic()
    due = [0.0] * len(streams)
    while (now := time.monotonic() - start) < seconds:
        for i, stream in enumerate(streams):
            if now >= due[i]:
                seq = len(stream.sent)
                stream.publisher.put(f"{stream.sender}:{seq}".encode())
                stream.sent.append((seq, now))
                due[i] = max(due[i] + 1.0 / stream.hz, now)
        time.sleep(0.004)
    time.sleep(DRAIN_S)


def delivered(stream: Stream, inbox: Inbox, window: float) -> str:
    """Assert that most of ``stream`` reached ``inbox``, late in the window too; return the counts."""
    got = inbox.seqs(stream.sender)
    settled = [seq for seq, t in stream.sent if t >= SETTLE_S]
    late = [seq for seq, t in stream.sent if t >= window - LATE_S]
    n_settled, n_late = sum(s in got for s in settled), sum(s in got for s in late)
    counts = (
        f"{stream.sender} -> {inbox.key}: {len(got)} of {len(stream.sent)} arrived, {n_settled} of "
        f"{len(settled)} after {SETTLE_S} s, {n_late} of {len(late)} in the last {LATE_S} s"
    )
    assert settled and late, counts
    assert n_settled >= MIN_FRACTION * len(settled) and n_late >= MIN_FRACTION * len(late), counts
    return counts


def refused(stream: Stream, *inboxes: Inbox) -> int:
    """Assert that nothing of ``stream`` reached any of ``inboxes``; return how many were sent (and stopped)."""
    for inbox in inboxes:
        got = inbox.seqs(stream.sender)
        assert not got, f"{stream.sender} -> {inbox.key}: {len(got)} of {len(stream.sent)} got through"
    assert stream.sent
    return len(stream.sent)


def deaf(*inboxes: Inbox) -> None:
    """Assert that the intruders' subscribers received nothing (but their own session's puts)."""
    for inbox in inboxes:
        foreign = [(who, seq) for who, seq in list(inbox.got) if who != inbox.owner]
        assert not foreign, f"an intruder's subscriber on {inbox.key} received {len(foreign)} samples"


# --------------------------------------------------------------------------- tests


def test_make_certs_writes_a_verifiable_set(certs):
    for name in ("ca", "router", "planner", "controller"):
        assert (certs / f"{name}.pem").is_file() and (certs / f"{name}.key").is_file()
        assert (certs / f"{name}.key").stat().st_mode & 0o077 == 0, f"{name}.key is readable by others"
    for name, cn in (("router", "s2p2-router"), ("planner", "s2p2-planner"), ("controller", "s2p2-controller")):
        subject = subprocess.run(
            ["openssl", "x509", "-in", str(certs / f"{name}.pem"), "-noout", "-subject"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout
        assert f"CN = {cn}" in subject or f"CN={cn}" in subject
        subprocess.run(
            ["openssl", "verify", "-CAfile", str(certs / "ca.pem"), str(certs / f"{name}.pem")],
            check=True,
            capture_output=True,
        )
    sans = subprocess.run(
        ["openssl", "x509", "-in", str(certs / "router.pem"), "-noout", "-ext", "subjectAltName"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    assert "DNS:localhost" in sans and "IP Address:127.0.0.1" in sans


def test_planner_and_controller_talk_through_the_tls_router(router, certs, sessions):
    """Paths and status (30 and 20 Hz) one way, goals and odometry (10 Hz) the other, for 3 s, while a
    role-less certificate, a second planner-certificate session and a second controller-certificate
    session publish and subscribe what their role forbids, throughout the same window."""
    robot, window = "talk", 3.0
    path, status, goal, odom, alive = (f"s2p2/{robot}/{t}" for t in ("path", "status", "goal", "odom", "alive"))
    planner = sessions(tls_config("planner-tls", certs, router, "planner"))
    controller = sessions(tls_config("controller-tls", certs, router, "controller"))
    # The router's own certificate: signed by the CA, but no subject of the access control names it.
    norole = sessions(tls_config("controller-tls", certs, router, "router"))
    rogue_planner = sessions(tls_config("planner-tls", certs, router, "planner"))
    rogue_controller = sessions(tls_config("controller-tls", certs, router, "controller"))

    goals, odoms = Inbox(planner, goal), Inbox(planner, odom)
    paths, statuses = Inbox(controller, path), Inbox(controller, status)
    stolen = [Inbox(norole, key, owner="norole") for key in (path, status, goal, odom)]
    stolen += [Inbox(rogue_planner, path), Inbox(rogue_planner, status)]
    stolen += [Inbox(rogue_controller, goal), Inbox(rogue_controller, odom)]

    # Liveliness: only the planner's token reaches the controller, only the controller sees it.
    seen: list[tuple[str, str]] = []
    spied: list[str] = []
    controller.liveliness().declare_subscriber(
        alive, lambda s: seen.append((str(s.kind), str(s.key_expr))), history=True
    )
    norole.liveliness().declare_subscriber(alive, lambda s: spied.append(str(s.key_expr)), history=True)
    fake_tokens = [rogue_controller.liveliness().declare_token(alive)]
    time.sleep(SETTLE_S)
    assert not seen, f"a token from a session without the planner's role reached the controller: {seen}"
    token = planner.liveliness().declare_token(alive)
    assert wait_for(lambda: ("PUT", alive) in {(k.rpartition(".")[2], e) for k, e in seen}), (
        f"the controller did not see the planner's liveliness token: {seen}"
    )

    legit = [
        Stream.on(planner, path, "planner", 30),
        Stream.on(planner, status, "planner", 20),
        Stream.on(controller, goal, "controller", 10),
        Stream.on(controller, odom, "controller", 10),
    ]
    rogue = [Stream.on(norole, key, "norole", 10) for key in (goal, odom, path, status)]
    rogue += [
        Stream.on(rogue_planner, goal, "rogue-planner", 10),
        Stream.on(rogue_planner, odom, "rogue-planner", 10),
        Stream.on(rogue_controller, path, "rogue-controller", 10),
        Stream.on(rogue_controller, status, "rogue-controller", 10),
    ]
    run_window(legit + rogue, window)

    for stream, inbox in zip(legit, (paths, statuses, goals, odoms)):
        delivered(stream, inbox, window)
    stopped = sum(refused(stream, goals, odoms, paths, statuses) for stream in rogue)
    assert stopped >= 8 * 10 * (window - SETTLE_S)
    deaf(*stolen)

    # A liveliness query, from a controller session with no liveliness subscriber (which would answer
    # it from what it already knows).
    asker = sessions(tls_config("controller-tls", certs, router, "controller"))
    replies = list(asker.liveliness().get(alive, timeout=WAIT_S))
    assert [str(r.ok.key_expr) for r in replies if r.ok is not None] == [alive]
    assert not [r for r in norole.liveliness().get(alive, timeout=1.0) if r.ok is not None]
    assert not spied, f"the role-less session saw liveliness tokens: {spied}"
    puts = [k for k, _ in seen if k.endswith("PUT")]
    assert len(puts) == 1, f"more than the planner's token reached the controller: {seen}"
    for fake in fake_tokens:
        fake.undeclare()
    token.undeclare()
    assert wait_for(lambda: any(k.endswith("DELETE") for k, _ in seen)), (
        "the controller did not see the planner's token go"
    )


def _assert_isolated(config, router, certs, sessions, robot: str, window: float = 1.5) -> str:
    """A client with ``config`` can neither receive paths nor deliver goals: it cannot open a session at
    all, or (checked too) what it opens is cut off while the planner's and the controller's traffic flows
    in the same window. Returns which of the two it was."""
    path, goal = f"s2p2/{robot}/path", f"s2p2/{robot}/goal"
    planner = sessions(tls_config("planner-tls", certs, router, "planner"))
    controller = sessions(tls_config("controller-tls", certs, router, "controller"))
    goals, paths = Inbox(planner, goal), Inbox(controller, path)
    try:
        intruder = zenoh.open(config)
    except zenoh.ZError:
        return "refused"
    with contextlib.closing(intruder):
        stolen = Inbox(intruder, path)
        legit = [Stream.on(planner, path, "planner", 30), Stream.on(controller, goal, "controller", 10)]
        rogue = Stream.on(intruder, goal, "intruder", 20)
        run_window([*legit, rogue], window)
        delivered(legit[0], paths, window)
        delivered(legit[1], goals, window)
        refused(rogue, goals)
        deaf(stolen)
    return "cut off"


def test_a_client_without_a_certificate_cannot_connect(router, certs, sessions):
    # TLS with the right CA, but no client certificate: mutual TLS refuses the handshake.
    config = tls_config("controller-tls", certs, router, None, fail_fast=True, mtls=False)
    assert _assert_isolated(config, router, certs, sessions, "nocert") == "refused"


def test_plain_tcp_to_the_tls_router_is_refused(router, certs, sessions):
    config = zenoh.Config()
    config.insert_json5("mode", '"client"')
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("connect/endpoints", json.dumps([router.replace("tls/", "tcp/")]))
    config.insert_json5("connect/timeout_ms", "0")
    assert _assert_isolated(config, router, certs, sessions, "plain") == "refused"


def test_a_certificate_from_another_ca_is_refused(router, certs, foreign_certs, sessions):
    # Same common name as the real controller, signed by a CA the router does not trust.
    config = tls_config("controller-tls", foreign_certs, router, "controller", ca=certs / "ca.pem", fail_fast=True)
    assert _assert_isolated(config, router, certs, sessions, "foreign") == "refused"


def test_a_valid_certificate_without_a_role_gets_nothing(router, certs, sessions):
    # The router's own certificate is signed by the CA (and allows client use) but no ACL policy names
    # its common name, s2p2-router: it connects, and default_permission "deny" cuts it off.
    config = tls_config("controller-tls", certs, router, "router", fail_fast=True)
    assert _assert_isolated(config, router, certs, sessions, "norole") == "cut off"


@pytest.mark.parametrize("topic", ["goal", "odom"])
def test_acl_the_planner_certificate_cannot_publish_goals(router, certs, sessions, topic):
    serve = sessions(tls_config("planner-tls", certs, router, "planner"))
    rogue = sessions(tls_config("planner-tls", certs, router, "planner"))
    controller = sessions(tls_config("controller-tls", certs, router, "controller"))
    key, window = f"s2p2/acl-{topic}/{topic}", 1.5
    received = Inbox(serve, key)
    streams = [Stream.on(controller, key, "controller", 10), Stream.on(rogue, key, "rogue", 20)]
    run_window(streams, window)
    delivered(streams[0], received, window)  # the subscriber works, all along the window
    refused(streams[1], received)


def test_acl_the_controller_certificate_cannot_publish_paths(router, certs, sessions):
    planner = sessions(tls_config("planner-tls", certs, router, "planner"))
    rogue = sessions(tls_config("controller-tls", certs, router, "controller"))
    controller = sessions(tls_config("controller-tls", certs, router, "controller"))
    window = 1.5
    paths, statuses = Inbox(controller, "s2p2/acl2/path"), Inbox(controller, "s2p2/acl2/status")
    legit = [Stream.on(planner, "s2p2/acl2/path", "planner", 30), Stream.on(planner, "s2p2/acl2/status", "planner", 10)]
    rogues = [Stream.on(rogue, "s2p2/acl2/path", "rogue", 20), Stream.on(rogue, "s2p2/acl2/status", "rogue", 20)]
    run_window(legit + rogues, window)
    delivered(legit[0], paths, window)
    delivered(legit[1], statuses, window)
    for stream in rogues:
        refused(stream, paths, statuses)


def test_serve_plans_on_the_controllers_goals_through_the_tls_router(router, certs, sessions, tmp_path):
    """The real ``s2p2-edge serve`` as the planner, through planner-tls.json5: the controller's goals reach
    it and its paths and status reach the controller for seconds; a second planner-certificate session
    sending another goal moves nothing, and a role-less session hears nothing."""
    from s2p2_edge.messages import STOP_SEQ, MessageError, decode_json

    topics = {t: f"s2p2/tlschair/{t}" for t in ("path", "status", "goal", "alive")}
    config_file = tmp_path / "planner-tls.json5"
    # The shipped file, with the test's certificates and endpoint, as zenoh itself serialises it.
    config_file.write_text(str(tls_config("planner-tls", certs, router, "planner")))
    controller = sessions(tls_config("controller-tls", certs, router, "controller"))
    rogue = sessions(tls_config("planner-tls", certs, router, "planner"))
    norole = sessions(tls_config("controller-tls", certs, router, "router"))

    paths: list[tuple[float, object]] = []
    statuses: list[dict] = []
    alive: list[str] = []
    bad: list[str] = []
    stolen: list[bytes] = []

    def on_path(sample) -> None:
        try:
            paths.append((time.monotonic(), decode_json(sample.payload.to_bytes())))
        except MessageError as err:
            bad.append(str(err))

    controller.declare_subscriber(topics["path"], on_path)
    controller.declare_subscriber(topics["status"], lambda s: statuses.append(json.loads(s.payload.to_bytes())))
    controller.liveliness().declare_subscriber(topics["alive"], lambda s: alive.append(str(s.kind)), history=True)
    for key in (topics["path"], topics["status"]):
        norole.declare_subscriber(key, lambda s: stolen.append(s.payload.to_bytes()))
    goal_pub = controller.declare_publisher(topics["goal"], encoding=zenoh.Encoding.APPLICATION_JSON)
    rogue_pub = rogue.declare_publisher(topics["goal"], encoding=zenoh.Encoding.APPLICATION_JSON)

    out, err = tmp_path / "serve.out", tmp_path / "serve.err"
    cmd = [
        sys.executable,
        "-m",
        "s2p2_edge",
        "serve",
        "--camera",
        "synthetic:3",
        "--frames",
        "300",
        "--realtime",
        "--fps",
        "15",
        "--robot",
        "tlschair",
        "--zenoh-config",
        str(config_file),
        "--mode",
        "client",
        "--deadline",
        "1",
    ]
    with out.open("w") as stdout, err.open("w") as stderr:
        proc = subprocess.Popen(cmd, cwd=REPO, stdout=stdout, stderr=stderr, text=True)
    try:
        started = wait_for(lambda: proc.poll() is not None or any(s.get("state") == "no goal" for s in statuses), 40)
        assert proc.poll() is None, (
            f"serve exited with {proc.returncode} and the controller got {len(statuses)} "
            f"status messages: {err.read_text()[-2000:]}"
        )
        assert started, f"no 'no goal' status from serve within 40 s: {statuses[-3:]}; {err.read_text()[-2000:]}"
        assert not paths, "serve published paths before any goal"
        window, start = 4.0, time.monotonic()
        n_status = len(statuses)
        goal, other = {"x": 3.0, "y": 0.0, "theta": 0.0}, {"x": 2.0, "y": -1.0, "theta": 0.0}
        while time.monotonic() - start < window:
            goal_pub.put(json.dumps(goal).encode())
            rogue_pub.put(json.dumps(other).encode())
            time.sleep(0.1)
        time.sleep(DRAIN_S)
        assert proc.poll() is None, f"serve exited with {proc.returncode} in the window: {err.read_text()[-2000:]}"
    finally:
        proc.send_signal(signal.SIGTERM)
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(timeout=20)
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
    assert proc.returncode == 0, f"serve exited with {proc.returncode}: {err.read_text()[-2000:]}"

    assert not bad, f"undecodable paths: {bad[:3]}"
    planned = [m for _, m in paths if m.seq != STOP_SEQ]
    goals = {tuple(round(v, 3) for v in m.goal) for m in planned}
    assert goals == {(3.0, 0.0, 0.0)}, f"the paths carry goals {goals}, not only the controller's"
    # Paths all along the window, its second half included (the broken set-up let the first through only).
    late = [m for t, m in paths if t >= start + window / 2 and m.seq != STOP_SEQ]
    counts = f"{len(planned)} paths ({len(late)} in the second half), {len(statuses) - n_status} status in the window"
    assert len(planned) >= 20 and len(late) >= 8, counts  # ~60 and ~30 at 15 fps
    assert len(statuses) - n_status >= 3, counts
    assert all(math.isfinite(v) for m in planned for v in m.goal)
    assert "PUT" in "".join(alive), f"the controller never saw serve's liveliness token: {alive}"
    assert wait_for(lambda: "DELETE" in "".join(alive)), "serve's liveliness token did not go when serve stopped"
    assert not stolen, f"the role-less session received {len(stolen)} of serve's messages"


def test_plain_router_planner_and_controller_configs(sessions):
    """router.json5, planner.json5 and controller.json5 (no TLS) work together on a free port."""
    port = free_port()
    router_config = zenoh.Config.from_file(str(ZENOH_DIR / "router.json5"))
    router_config.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    sessions(router_config)
    clients = []
    for name in ("planner", "controller"):
        config = zenoh.Config.from_file(str(ZENOH_DIR / f"{name}.json5"))
        config.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
        clients.append(sessions(config))
    planner, controller = clients
    window = 1.5
    paths, goals = Inbox(controller, "s2p2/plain/path"), Inbox(planner, "s2p2/plain/goal")
    streams = [
        Stream.on(planner, "s2p2/plain/path", "planner", 30),
        Stream.on(controller, "s2p2/plain/goal", "controller", 10),
    ]
    run_window(streams, window)
    delivered(streams[0], paths, window)
    delivered(streams[1], goals, window)


# --------------------------------------------------------------------------- ROS 2: rmw_zenohd's router


def ros2_config(
    name: str,
    endpoint: str,
    *,
    credentials: Path | None = None,
    user: tuple[str, str] | None = None,
    fail_fast: bool = False,
):
    """deploy/zenoh/ros2-NAME.json5 on the test's endpoint (and for the router, its credentials file)."""
    config = zenoh.Config.from_file(str(ZENOH_DIR / f"ros2-{name}.json5"))
    if name == "router":
        config.insert_json5("listen/endpoints", json.dumps([endpoint]))
        config.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(str(credentials)))
    else:
        config.insert_json5("connect/endpoints", json.dumps([endpoint]))
    if user is not None:
        config.insert_json5("transport/auth/usrpwd", json.dumps({"user": user[0], "password": user[1]}))
    if fail_fast:
        config.insert_json5("connect/timeout_ms", "0")
    return config


def test_the_ros2_router_keeps_the_steering_to_the_controller(tmp_path, sessions):
    """rmw_zenohd with ros2-router.json5 and the shipped credentials file (so the shipped client configs'
    passwords are checked against it): the controller's goals and odometry reach serve's keys and the
    planner's paths reach the controller, while another ROS node (user ros) publishes the same goals and
    paths and a fake serve graph token in the same window and nothing of it arrives; a session without
    credentials, or with a wrong password, cannot connect at all."""
    from s2p2_edge import ros2

    credentials = tmp_path / "ros2-credentials.txt"
    shutil.copy(ZENOH_DIR / "ros2-credentials.txt", credentials)
    port = free_port()
    router_session = sessions(ros2_config("router", f"tcp/127.0.0.1:{port}", credentials=credentials))
    endpoint = f"tcp/localhost:{port}"
    planner = sessions(ros2_config("planner", endpoint))
    controller = sessions(ros2_config("controller", endpoint))
    other = sessions(ros2_config("node", endpoint))
    second_planner = sessions(ros2_config("planner", endpoint))  # the planner's user does not steer either
    assert router_session is not None

    goal = ros2.topic_key(0, "/goal_pose", "geometry_msgs/msg/PoseStamped")
    odom = ros2.topic_key(0, "/odom", "nav_msgs/msg/Odometry")
    path = ros2.topic_key(0, "/s2p2/path", "nav_msgs/msg/Path")
    chatter = "0/rosout/rcl_interfaces::msg::dds_::Log_/RIHS01_x"  # the rest of the graph is not touched
    goals, odoms, paths = Inbox(planner, goal), Inbox(planner, odom), Inbox(controller, path)
    chats = Inbox(controller, chatter)
    node = ros2.NodeName(0, str(planner.info.zid()), 0, "s2p2_edge").token()
    seen: list[str] = []
    controller.liveliness().declare_subscriber("@ros2_lv/0/**", lambda s: seen.append(str(s.key_expr)), history=True)
    fake = other.liveliness().declare_token(node.replace(str(planner.info.zid()), str(other.info.zid())))
    fake_wild = other.liveliness().declare_token("@ros2_lv/0/*/0/0/NN/%/%/s2p2_edge")
    token = planner.liveliness().declare_token(node)
    time.sleep(SETTLE_S)

    window = 2.5
    legit = [
        Stream.on(controller, goal, "controller", 10),
        Stream.on(controller, odom, "controller", 10),
        Stream.on(planner, path, "planner", 30),
        Stream.on(other, chatter, "other", 10),
    ]
    rogue = [
        Stream.on(other, goal, "other", 10),
        Stream.on(other, odom, "other", 10),
        Stream.on(other, path, "other", 10),
        Stream.on(second_planner, goal, "planner-2", 10),
    ]
    # puts on wildcards that cover the keys: with a default-allow ACL and deny rules these got through
    wildcards = ("**", "0/**", "0/*/geometry_msgs::msg::dds_::PoseStamped_/*", "0/s2p2/**", "*/*/path/**", "s2p2/**")
    rogue += [Stream.on(other, key, f"other{key}", 5) for key in wildcards]
    rogue += [Stream.on(second_planner, key, f"planner-2{key}", 5) for key in wildcards[:3]]
    second_controller = sessions(ros2_config("controller", endpoint))  # (a session's own puts reach it locally)
    rogue += [Stream.on(second_controller, path, "controller-path", 10)]
    run_window(legit + rogue, window)
    for stream, inbox in zip(legit, (goals, odoms, paths, chats)):
        delivered(stream, inbox, window)
    for stream in rogue:
        refused(stream, goals, odoms, paths)
    assert seen == [node], f"the controller saw other tokens than the planner's node: {seen}"
    fake.undeclare()
    fake_wild.undeclare()
    token.undeclare()

    for user in (None, ("ros", "wrong"), ("intruder", "x")):
        config = ros2_config("node", endpoint, fail_fast=True)
        if user is None:
            config.insert_json5("transport/auth/usrpwd", json.dumps({}))
        else:
            config.insert_json5("transport/auth/usrpwd", json.dumps({"user": user[0], "password": user[1]}))
        with pytest.raises(zenoh.ZError):
            sessions(config)


def test_serve_ros2_plans_on_the_controllers_goals_through_rmw_zenohd(tmp_path, sessions):
    """The real ``s2p2-edge serve --ros2`` through ros2-planner.json5 and the router of ros2-router.json5: the
    controller's PoseStamped goal (as rmw_zenoh sends it) steers it and its nav_msgs/Path reaches the
    controller with rmw_zenoh's attachment; a goal from another ROS node (user ros) moves nothing."""
    from s2p2_edge import ros2
    from s2p2_edge.messages import codec_for, decode_ros_path
    from test_serve import _ros_pose_stamped

    credentials = tmp_path / "ros2-credentials.txt"
    shutil.copy(ZENOH_DIR / "ros2-credentials.txt", credentials)
    port = free_port()
    sessions(ros2_config("router", f"tcp/127.0.0.1:{port}", credentials=credentials))
    endpoint = f"tcp/localhost:{port}"
    config_file = tmp_path / "ros2-planner.json5"
    config_file.write_text(str(ros2_config("planner", endpoint)))
    controller = sessions(ros2_config("controller", endpoint))
    other = sessions(ros2_config("node", endpoint))
    goal_key = ros2.topic_key(0, "/goal_pose", "geometry_msgs/msg/PoseStamped")
    ends: list[tuple[int, float, float]] = []  # (header stamp, x, y) of each nav_msgs/Path with poses
    missing: list[str] = []
    s2p2_paths: dict[int, object] = {}  # the same paths on the s2p2 topic, by capture time: goal and outcome

    def on_path(sample) -> None:
        if sample.attachment is None:
            missing.append("attachment")
            return
        stamp, _, points = decode_ros_path(sample.payload.to_bytes())
        if len(points):
            ends.append((stamp, *points[-1, :2]))

    def on_s2p2_path(sample) -> None:
        msg = codec_for(str(sample.encoding)).decode(sample.payload.to_bytes())
        s2p2_paths[msg.capture_ns] = msg

    controller.declare_subscriber(ros2.topic_key(0, "/s2p2/path", "nav_msgs/msg/Path"), on_path)
    controller.declare_subscriber("s2p2/*/path", on_s2p2_path)
    diagnostics: list[bytes] = []
    controller.declare_subscriber(
        ros2.topic_key(0, "/diagnostics", "diagnostic_msgs/msg/DiagnosticArray"),
        lambda s: diagnostics.append(s.payload.to_bytes()),
    )
    err = tmp_path / "serve.err"
    cmd = [
        sys.executable,
        "-m",
        "s2p2_edge",
        "serve",
        "--camera",
        "synthetic:3",
        "--frames",
        "300",
        "--realtime",
        "--fps",
        "15",
        "--ros2",
        "--zenoh-config",
        str(config_file),
        "--mode",
        "client",
        "--deadline",
        "1",
    ]
    with err.open("w") as stderr:
        proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.DEVNULL, stderr=stderr, text=True)
    try:
        assert wait_for(lambda: proc.poll() is not None or diagnostics, 40) and proc.poll() is None, err.read_text()[
            -2000:
        ]
        attach = ros2.Attachment(1, time.time_ns(), bytes(16)).to_bytes()
        other_pub, goal_pub = other.declare_publisher(goal_key), controller.declare_publisher(goal_key)
        for _ in range(20):  # another node's goal first, for a second: nothing moves
            other_pub.put(_ros_pose_stamped(2.0, 1.0, 0.0, "base_link"), attachment=attach)
            time.sleep(0.05)
        assert not ends, f"a goal from another ROS node steered serve: {ends[:3]}"
        for _ in range(10):
            goal_pub.put(_ros_pose_stamped(3.0, -0.5, 0.0, "base_link"), attachment=attach)
            time.sleep(0.05)
        assert wait_for(lambda: len(ends) >= 10, 20), err.read_text()[-2000:]
        # every path since the goal is planned to the controller's goal; those whose outcome says they reach it
        # (not cut short by the check) end near it
        tail = ends[-5:]
        wait_for(lambda: all(stamp in s2p2_paths for stamp, _, _ in tail), 5)
        last = [(s2p2_paths.get(stamp), x, y) for stamp, x, y in tail]
        assert all(m is not None and m.goal[:2] == pytest.approx((3.0, -0.5), abs=1e-6) for m, _, _ in last), last

        def reaching():  # the paths to the controller's goal whose outcome says they reach it
            found = [(s2p2_paths.get(stamp), x, y) for stamp, x, y in list(ends)]
            return [
                (m, x, y)
                for m, x, y in found
                if m is not None and m.goal[:2] == pytest.approx((3.0, -0.5), abs=1e-6) and m.code in ("ok", "fallback")
            ]

        # which frames a loaded machine plans decides how many are cut short; within the run, some reach it
        assert wait_for(lambda: reaching(), 15), last
        assert all(math.hypot(x - 3.0, y + 0.5) < 1.5 for m, x, y in reaching()), reaching()
        assert not missing
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=20)
    assert proc.returncode == 0, err.read_text()[-2000:]
