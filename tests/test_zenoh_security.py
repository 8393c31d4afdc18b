"""The zenoh configurations in deploy/zenoh/, run for real: a router in this process, clients beside it.

Certificates come from deploy/zenoh/make-certs.sh (openssl) in a temporary folder. The deploy files are
loaded as they are (zenoh validates every key) and only the certificate paths, the endpoint (a free port
on 127.0.0.1) and, for clients that must fail, the connect timeout are replaced. Each message is sent by
one session and awaited by another, so it crosses the router and its access control; waits are bounded.
"""

from __future__ import annotations

import contextlib
import json
import shutil
import socket
import subprocess
import time
from pathlib import Path

import pytest

zenoh = pytest.importorskip("zenoh")

REPO = Path(__file__).resolve().parents[1]
ZENOH_DIR = REPO / "deploy" / "zenoh"
MAKE_CERTS = ZENOH_DIR / "make-certs.sh"
WAIT_S = 3.0


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(predicate, timeout: float = WAIT_S, poll: float = 0.05, action=None) -> bool:
    """Poll ``predicate`` (running ``action`` before each poll, e.g. a publication) until true or timeout."""
    end = time.monotonic() + timeout
    while True:
        if action is not None:
            action()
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


def tls_config(name: str, certs: Path, endpoint: str, identity: str | None = None, *, ca: Path | None = None,
               fail_fast: bool = False, mtls: bool | None = None):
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
            tls.update(connect_private_key=str(certs / f"{identity}.key"),
                       connect_certificate=str(certs / f"{identity}.pem"))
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
        with contextlib.suppress(Exception):
            session.close()


def collect(session, key: str) -> list:
    received: list = []
    session.declare_subscriber(key, lambda sample: received.append(sample.payload.to_bytes()))
    return received


def test_make_certs_writes_a_verifiable_set(certs):
    for name in ("ca", "router", "planner", "controller"):
        assert (certs / f"{name}.pem").is_file() and (certs / f"{name}.key").is_file()
        assert (certs / f"{name}.key").stat().st_mode & 0o077 == 0, f"{name}.key is readable by others"
    for name, cn in (("router", "s2p2-router"), ("planner", "s2p2-planner"), ("controller", "s2p2-controller")):
        subject = subprocess.run(["openssl", "x509", "-in", str(certs / f"{name}.pem"), "-noout", "-subject"],
                                 capture_output=True, text=True, check=True).stdout
        assert f"CN = {cn}" in subject or f"CN={cn}" in subject
        subprocess.run(["openssl", "verify", "-CAfile", str(certs / "ca.pem"), str(certs / f"{name}.pem")],
                       check=True, capture_output=True)
    sans = subprocess.run(["openssl", "x509", "-in", str(certs / "router.pem"), "-noout", "-ext", "subjectAltName"],
                          capture_output=True, text=True, check=True).stdout
    assert "DNS:localhost" in sans and "IP Address:127.0.0.1" in sans


def test_planner_and_controller_talk_through_the_tls_router(router, certs, sessions):
    planner = sessions(tls_config("planner-tls", certs, router, "planner"))
    controller = sessions(tls_config("controller-tls", certs, router, "controller"))
    goals = collect(planner, "s2p2/talk/goal")
    paths = collect(controller, "s2p2/talk/path")
    status = collect(controller, "s2p2/talk/status")
    alive: list = []
    controller.liveliness().declare_subscriber("s2p2/talk/alive", lambda sample: alive.append(str(sample.key_expr)))
    token = planner.liveliness().declare_token("s2p2/talk/alive")
    path_pub = planner.declare_publisher("s2p2/talk/path")

    assert wait_for(lambda: paths, action=lambda: path_pub.put(b'{"seq": 1}')), "the controller got no path"
    assert paths[0] == b'{"seq": 1}'
    assert wait_for(lambda: status, action=lambda: planner.put("s2p2/talk/status", b"{}")), "no status"
    assert wait_for(lambda: goals, action=lambda: controller.put("s2p2/talk/goal", b"4,0,0")), "no goal"
    assert goals[0] == b"4,0,0"
    assert wait_for(lambda: alive), "the controller did not see the planner's liveliness token"
    replies = list(controller.liveliness().get("s2p2/talk/alive", timeout=WAIT_S))
    assert [str(r.ok.key_expr) for r in replies if r.ok is not None] == ["s2p2/talk/alive"]
    token.undeclare()


def _assert_isolated(config, router, certs, sessions, robot: str) -> str:
    """A client with ``config`` can neither receive paths nor deliver goals: it cannot open a session at
    all, or (checked too) what it opens is cut off. Returns which of the two it was."""
    planner = sessions(tls_config("planner-tls", certs, router, "planner"))
    goals = collect(planner, f"s2p2/{robot}/goal")
    path_pub = planner.declare_publisher(f"s2p2/{robot}/path")
    try:
        intruder = zenoh.open(config)
    except zenoh.ZError:
        return "refused"
    with contextlib.closing(intruder):
        paths = collect(intruder, f"s2p2/{robot}/path")
        time.sleep(0.3)
        assert not wait_for(lambda: paths or goals, timeout=1.5, poll=0.1,
                            action=lambda: (path_pub.put(b"secret"), intruder.put(f"s2p2/{robot}/goal", b"9,9,0")))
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
    key = f"s2p2/acl-{topic}/{topic}"
    received = collect(serve, key)
    time.sleep(0.3)
    for _ in range(10):
        rogue.put(key, b"rogue")
    # The subscriber works: the controller's message arrives, after the rogue ones were sent.
    assert wait_for(lambda: b"ctl" in received, action=lambda: controller.put(key, b"ctl"))
    time.sleep(0.3)
    assert b"rogue" not in received


def test_acl_the_controller_certificate_cannot_publish_paths(router, certs, sessions):
    planner = sessions(tls_config("planner-tls", certs, router, "planner"))
    rogue = sessions(tls_config("controller-tls", certs, router, "controller"))
    controller = sessions(tls_config("controller-tls", certs, router, "controller"))
    paths = collect(controller, "s2p2/acl2/path")
    time.sleep(0.3)
    for _ in range(10):
        rogue.put("s2p2/acl2/path", b"rogue")
        rogue.put("s2p2/acl2/status", b"rogue")
    assert wait_for(lambda: b"real" in paths, action=lambda: planner.put("s2p2/acl2/path", b"real"))
    time.sleep(0.3)
    assert b"rogue" not in paths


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
    paths = collect(controller, "s2p2/plain/path")
    goals = collect(planner, "s2p2/plain/goal")
    assert wait_for(lambda: paths, action=lambda: planner.put("s2p2/plain/path", b"p"))
    assert wait_for(lambda: goals, action=lambda: controller.put("s2p2/plain/goal", b"g"))
