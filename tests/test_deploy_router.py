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

pytestmark = pytest.mark.network

SWARM = shutil.which("swarm") or "swarm"


class Processes:
    """Started processes, each in its own process group, killed by pgid at teardown."""

    def __init__(self, tmp_path: Path):
        self.tmp_path = tmp_path
        self.started: list[subprocess.Popen] = []

    def spawn(self, name: str, args: list[str], env: dict | None = None) -> tuple[subprocess.Popen, Path]:
        log = self.tmp_path / f"{name}.log"
        with open(log, "wb") as out:
            process = subprocess.Popen(
                args, stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                start_new_session=True, env={**os.environ, **(env or {})},
            )
        self.started.append(process)
        return process, log

    def kill_all(self) -> None:
        for process in self.started:
            try:
                os.killpg(process.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            process.wait(10)


@pytest.fixture
def processes(tmp_path):
    started = Processes(tmp_path)
    yield started
    started.kill_all()


def wait_for(log: Path, text: str, process: subprocess.Popen, timeout: float = 20.0) -> str:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        content = log.read_text(errors="replace")
        for line in content.splitlines():
            if text in line:
                return line
        if process.poll() is not None:
            break
        time.sleep(0.05)
    raise AssertionError(f"no {text!r} in {log.name} (exit {process.poll()}):\n{log.read_text()[-2000:]}")


def start_router(processes: Processes, name: str, *args: str, env: dict | None = None) -> tuple[subprocess.Popen, Path, str]:
    """A router on a free loopback port (port 0, resolved by the router itself)."""
    if "--listen" not in args and "--zenoh-config" not in args and not (env or {}).get("ZENOH_CONFIG"):
        args = ("--listen", "tcp/127.0.0.1:0", *args)
    process, log = processes.spawn(name, [SWARM, "router", *args], env)
    line = wait_for(log, "listening on", process)
    wait_for(log, "router ready", process)
    return process, log, line.split("listening on ")[1].strip()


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
def test_swarm_router_prints_the_port_it_bound_and_routes_between_two_clients(processes):
    _, _, endpoint = start_router(processes, "router")
    host, port = endpoint.removeprefix("tcp/").rsplit(":", 1)
    assert host == "127.0.0.1" and int(port) > 0
    received = delivered(endpoint, endpoint)
    assert len(received) >= 30
    assert [int(x) for x in received] == sorted(int(x) for x in received)


@pytest.mark.timeout(60)
def test_two_linked_routers_carry_traffic_between_sites(processes):
    _, _, site_a = start_router(processes, "router-a")
    _, log_b, site_b = start_router(processes, "router-b", "--connect", site_a)
    wait_for(log_b, "session opened: router", processes.started[-1])
    assert len(delivered(site_b, site_a)) >= 30
    assert len(delivered(site_a, site_b)) >= 30


@pytest.mark.timeout(60)
@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_the_router_closes_its_session_and_exits_zero_on_a_signal(processes, signum):
    process, log, endpoint = start_router(processes, "router")
    session = client(endpoint)
    try:
        started = time.monotonic()
        process.send_signal(signum)
        assert process.wait(10) == 0
        assert time.monotonic() - started < 5
    finally:
        session.close()
    assert log.read_text().splitlines()[-1] == "router stopped"


@pytest.mark.timeout(60)
def test_the_router_takes_its_endpoints_from_a_zenoh_config_file_given_by_flag_or_environment(processes, tmp_path):
    file = tmp_path / "router.json5"
    file.write_text('{ listen: { endpoints: ["tcp/127.0.0.1:0"] }, transport: { link: { tx: { lease: 3000 } } } }')
    _, _, from_flag = start_router(processes, "by-flag", "--zenoh-config", str(file))
    _, _, from_env = start_router(processes, "by-env", env={"ZENOH_CONFIG": str(file)})
    for endpoint in (from_flag, from_env):
        assert endpoint.startswith("tcp/127.0.0.1:")
        assert len(delivered(endpoint, endpoint, count=5)) >= 5


@pytest.mark.timeout(30)
def test_a_port_already_in_use_is_one_error_line_and_exit_1(processes):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        process, log = processes.spawn("router", [SWARM, "router", "--listen", f"tcp/127.0.0.1:{port}"])
        assert process.wait(20) == 1
    lines = log.read_text().strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: router: cannot start"), lines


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
    result = subprocess.run([SWARM, "router", *args], capture_output=True, text=True, timeout=20)
    assert result.returncode == 1
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], result.stderr
    assert "Traceback" not in result.stderr


# --- the README's bring-your-own-config examples, run as written -------------------------

README = Path(__file__).resolve().parents[1] / "README.md"


def readme_json5(name: str) -> str:
    """The ```json5 block of the README's deploy section whose first line names `name`."""
    text = README.read_text()
    section = text[text.index("<!-- section: deploy -->"):]
    section = section[: section.index("\n## ")] if "\n## " in section else section
    for block in re.findall(r"```json5\n(.*?)```", section, flags=re.S):
        if block.startswith(f"// {name}"):
            return block
    raise AssertionError(f"no json5 block for {name} in the README's deploy section")


def make_certificates(directory: Path) -> Path:
    """A throw-away CA and a router certificate for localhost / 127.0.0.1 (openssl CLI)."""
    if shutil.which("openssl") is None:
        pytest.skip("openssl is not installed")
    certs = directory / "certs"
    certs.mkdir()
    (certs / "san.cnf").write_text("subjectAltName=DNS:localhost,IP:127.0.0.1\n")
    for args in (
        ["req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", "ca.key", "-out", "ca.pem",
         "-days", "2", "-subj", "/CN=swarm-test-ca"],
        ["req", "-newkey", "rsa:2048", "-nodes", "-keyout", "router.key", "-out", "router.csr",
         "-subj", "/CN=localhost"],
        ["x509", "-req", "-in", "router.csr", "-CA", "ca.pem", "-CAkey", "ca.key", "-CAcreateserial",
         "-out", "router.pem", "-days", "2", "-extfile", "san.cnf"],
    ):
        subprocess.run(["openssl", *args], cwd=certs, check=True, capture_output=True, timeout=60)
    return certs


def client_from_file(path: Path, endpoint: str) -> zenoh.Session:
    config = zenoh.Config.from_file(str(path))
    config.insert_json5("mode", '"client"')
    config.insert_json5("connect/endpoints", json.dumps([endpoint]))
    config.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(config)


@pytest.mark.timeout(90)
def test_the_readme_tls_router_and_client_files_work_and_a_client_without_the_ca_is_refused(processes, tmp_path):
    certs = make_certificates(tmp_path)
    router_file, client_file = tmp_path / "router-tls.json5", tmp_path / "client-tls.json5"
    router_file.write_text(readme_json5("router-tls.json5").replace('"certs/', f'"{certs}/'))
    client_file.write_text(readme_json5("client-tls.json5").replace('"certs/', f'"{certs}/'))
    # The file's endpoint is overridden to a free loopback port, as `--listen` always does.
    _, _, endpoint = start_router(processes, "router", "--zenoh-config", str(router_file),
                                  "--listen", "tls/127.0.0.1:0")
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
def test_the_readme_acl_router_passes_the_swarm_keys_and_drops_the_rest(processes, tmp_path):
    router_file = tmp_path / "router-acl.json5"
    router_file.write_text(readme_json5("router-acl.json5"))
    _, _, endpoint = start_router(processes, "router", "--zenoh-config", str(router_file),
                                  "--listen", "tcp/127.0.0.1:0")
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
