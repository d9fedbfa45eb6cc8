"""`swarm router` as a real process on loopback: it routes, links to other routers, and
stops cleanly. Clients here are bare zenoh sessions, so the router is tested on its own."""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import socket
import subprocess
import time
from pathlib import Path

import pytest
import zenoh

import harness

pytestmark = pytest.mark.network


def start_router(*args: str, env: dict | None = None) -> tuple[harness.Proc, str]:
    """A router on a free loopback port (port 0, resolved by the router itself)."""
    if (
        "--listen" not in args
        and "--zenoh-config" not in args
        and not (env or {}).get("ZENOH_CONFIG")
    ):
        args = ("--listen", "tcp/127.0.0.1:0", *args)
    router = harness.swarm(
        "router", *args, timeout=120, env=None if env is None else {**os.environ, **env}
    )
    line = router.wait_for_line(lambda text: "listening on" in text, timeout=20)
    router.wait_for_line(lambda text: text.strip() == "router ready", timeout=20)
    return router, line.split("listening on ")[1].strip()


def client(endpoint: str) -> zenoh.Session:
    config = zenoh.Config()
    config.insert_json5("mode", '"client"')
    config.insert_json5("connect/endpoints", json.dumps([endpoint]))
    config.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(config)


def delivered(publisher_endpoint: str, subscriber_endpoint: str, count: int = 30) -> list[str]:
    """Publish `count` samples through one router and return what arrives through the other."""
    received: list[str] = []
    subscriber_session, publisher_session = client(subscriber_endpoint), client(publisher_endpoint)
    try:
        subscriber = subscriber_session.declare_subscriber(
            "deploy/probe", lambda sample: received.append(sample.payload.to_string())
        )
        deadline = time.monotonic() + 10
        i = 0
        while len(received) < count and time.monotonic() < deadline:
            publisher_session.put("deploy/probe", str(i))
            i += 1
            time.sleep(0.02)
        subscriber.undeclare()
    finally:
        publisher_session.close()
        subscriber_session.close()
    return received


@pytest.mark.timeout(60)
def test_swarm_router_prints_the_port_it_bound_and_routes_between_two_clients():
    _, endpoint = start_router()
    host, port = endpoint.removeprefix("tcp/").rsplit(":", 1)
    assert host == "127.0.0.1" and int(port) > 0
    received = delivered(endpoint, endpoint)
    assert len(received) >= 30
    assert [int(x) for x in received] == sorted(int(x) for x in received)


@pytest.mark.slow
@pytest.mark.timeout(60)
def test_two_linked_routers_carry_traffic_between_sites():
    _, site_a = start_router()
    router_b, site_b = start_router("--connect", site_a)
    router_b.wait_for_line(lambda line: "session opened: router" in line, timeout=20)
    assert len(delivered(site_b, site_a)) >= 30
    assert len(delivered(site_a, site_b)) >= 30


@pytest.mark.timeout(60)
@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_the_router_closes_its_session_and_exits_zero_on_a_signal(signum):
    router, endpoint = start_router()
    session = client(endpoint)
    try:
        started = time.monotonic()
        router.signal_leader(signum)
        assert router.wait(10) == 0
        assert time.monotonic() - started < 5
    finally:
        session.close()
    assert router.stdout.splitlines()[-1] == "router stopped"


@pytest.mark.timeout(60)
def test_the_router_takes_its_endpoints_from_a_zenoh_config_file_given_by_flag_or_environment(
    tmp_path,
):
    file = tmp_path / "router.json5"
    file.write_text(
        '{ listen: { endpoints: ["tcp/127.0.0.1:0"] }, transport: { link: { tx: { lease: 3000 } } } }'
    )
    _, from_flag = start_router("--zenoh-config", str(file))
    _, from_env = start_router(env={"ZENOH_CONFIG": str(file)})
    for endpoint in (from_flag, from_env):
        assert endpoint.startswith("tcp/127.0.0.1:")
        assert len(delivered(endpoint, endpoint, count=5)) >= 5


def lowlatency_client(endpoint: str) -> zenoh.Session:
    config = zenoh.Config()
    config.insert_json5("mode", '"client"')
    config.insert_json5("connect/endpoints", json.dumps([endpoint]))
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("transport/unicast/lowlatency", "true")
    config.insert_json5("transport/unicast/qos/enabled", "false")
    return zenoh.open(config)


@pytest.mark.timeout(60)
def test_a_lowlatency_router_carries_samples_between_lowlatency_clients():
    _, endpoint = start_router("--lowlatency")
    subscriber_session, publisher_session = lowlatency_client(endpoint), lowlatency_client(endpoint)
    received: list[str] = []
    try:
        assert subscriber_session.info.routers_zid() and publisher_session.info.routers_zid()
        subscriber_session.declare_subscriber(
            "deploy/fast", lambda sample: received.append(sample.payload.to_string())
        )
        publisher = publisher_session.declare_publisher("deploy/fast")
        harness.wait_for(
            lambda: publisher.put("probe") or bool(received), timeout=10, interval=0.05
        )
    finally:
        subscriber_session.close()
        publisher_session.close()
    assert received and set(received) == {"probe"}


@pytest.mark.timeout(30)
def test_a_port_already_in_use_is_one_error_line_and_exit_1():
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        result = harness.run_swarm("router", "--listen", f"tcp/127.0.0.1:{port}", timeout=20)
    assert result.returncode == 1
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: router: cannot start"), lines
    assert result.stdout == ""


@pytest.mark.timeout(30)
@pytest.mark.parametrize(
    "args, message",
    [
        (["--listen", "tcp/not-an-endpoint"], "error: router: cannot start"),
        (["--listen", "bogus"], "error: router: listen: Endpoints must be of the form"),
        (["--zenoh-config", "/nonexistent/z.json5"], "zenoh config file not found"),
    ],
)
def test_bad_router_arguments_are_one_error_line_and_exit_1(args, message):
    result = harness.run_swarm("router", *args, timeout=20)
    assert result.returncode == 1
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], result.stderr
    assert "Traceback" not in result.stderr


# --- docs/deploy.md's bring-your-own-config examples, run as written ----------------------

DEPLOY_DOC = Path(__file__).resolve().parents[1] / "docs" / "deploy.md"


def doc_json5(name: str) -> str:
    """The ```json5 block of docs/deploy.md whose first line names `name`."""
    for block in re.findall(r"```json5\n(.*?)```", DEPLOY_DOC.read_text(), flags=re.S):
        if block.startswith(f"// {name}"):
            return block
    raise AssertionError(f"no json5 block for {name} in docs/deploy.md")


def make_certificates(directory: Path) -> Path:
    """A throw-away CA and a router certificate for localhost / 127.0.0.1 (openssl CLI)."""
    if shutil.which("openssl") is None:
        pytest.skip("openssl is not installed")
    certs = directory / "certs"
    certs.mkdir()
    (certs / "san.cnf").write_text("subjectAltName=DNS:localhost,IP:127.0.0.1\n")
    for args in (
        [
            "req",
            "-x509",
            "-newkey",
            "rsa:2048",
            "-nodes",
            "-keyout",
            "ca.key",
            "-out",
            "ca.pem",
            "-days",
            "2",
            "-subj",
            "/CN=swarm-test-ca",
        ],
        [
            "req",
            "-newkey",
            "rsa:2048",
            "-nodes",
            "-keyout",
            "router.key",
            "-out",
            "router.csr",
            "-subj",
            "/CN=localhost",
        ],
        [
            "x509",
            "-req",
            "-in",
            "router.csr",
            "-CA",
            "ca.pem",
            "-CAkey",
            "ca.key",
            "-CAcreateserial",
            "-out",
            "router.pem",
            "-days",
            "2",
            "-extfile",
            "san.cnf",
        ],
    ):
        subprocess.run(["openssl", *args], cwd=certs, check=True, capture_output=True, timeout=60)
    return certs


def client_from_file(path: Path, endpoint: str) -> zenoh.Session:
    config = zenoh.Config.from_file(str(path))
    config.insert_json5("mode", '"client"')
    config.insert_json5("connect/endpoints", json.dumps([endpoint]))
    config.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(config)


@pytest.mark.slow
@pytest.mark.timeout(90)
def test_the_documented_tls_router_and_client_files_work_and_a_client_without_the_ca_is_refused(
    tmp_path,
):
    certs = make_certificates(tmp_path)
    router_file, client_file = tmp_path / "router-tls.json5", tmp_path / "client-tls.json5"
    router_file.write_text(doc_json5("router-tls.json5").replace('"certs/', f'"{certs}/'))
    client_file.write_text(doc_json5("client-tls.json5").replace('"certs/', f'"{certs}/'))
    # The file's endpoint is overridden to a free loopback port, as `--listen` always does.
    _, endpoint = start_router("--zenoh-config", str(router_file), "--listen", "tls/127.0.0.1:0")
    assert endpoint.startswith("tls/127.0.0.1:")
    port = endpoint.rsplit(":", 1)[1]
    session = client_from_file(client_file, f"tls/localhost:{port}")
    try:
        assert session.info.routers_zid(), "no router behind the TLS link"
    finally:
        session.close()
    no_ca = tmp_path / "no-ca.json5"
    no_ca.write_text("{}")
    with pytest.raises(zenoh.ZError):
        client_from_file(no_ca, f"tls/localhost:{port}").close()


@pytest.mark.timeout(60)
def test_the_documented_acl_router_passes_the_swarm_keys_and_drops_the_rest(tmp_path):
    router_file = tmp_path / "router-acl.json5"
    router_file.write_text(doc_json5("router-acl.json5"))
    _, endpoint = start_router("--zenoh-config", str(router_file), "--listen", "tcp/127.0.0.1:0")
    received: list[str] = []
    subscriber, publisher = client(endpoint), client(endpoint)
    try:
        for key in ("swarm/**", "elsewhere/**"):
            subscriber.declare_subscriber(key, lambda sample: received.append(str(sample.key_expr)))
        deadline = time.monotonic() + 10
        while received.count("swarm/acl/probe") < 10 and time.monotonic() < deadline:
            publisher.put("swarm/acl/probe", "ok")
            publisher.put("elsewhere/probe", "blocked")
            time.sleep(0.02)
        time.sleep(0.3)
    finally:
        publisher.close()
        subscriber.close()
    assert received.count("swarm/acl/probe") >= 10
    assert "elsewhere/probe" not in received
