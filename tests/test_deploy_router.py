"""`swarm router` as a real process on loopback: it routes, links to other routers, and
stops cleanly. Clients here are bare zenoh sessions, so the router is tested on its own."""

from __future__ import annotations

import json
import os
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
        (["--listen", "bogus"], "error: router: --listen:"),
        (["--zenoh-config", "/nonexistent/z.json5"], "zenoh config file not found"),
    ],
)
def test_bad_router_arguments_are_one_error_line_and_exit_1(args, message):
    result = subprocess.run([SWARM, "router", *args], capture_output=True, text=True, timeout=20)
    assert result.returncode == 1
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], result.stderr
    assert "Traceback" not in result.stderr
