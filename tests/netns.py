"""Real hosts for tests: Linux network namespaces on one virtual switch.

    with Lan("paper") as lan:               # or the `lan` fixture in conftest-style use
        router = lan.add_host("router")     # namespace <prefix>-router, 10.77.0.1 on eth0
        proc = lan.spawn(router, ["swarm", "router", "--listen", "tcp/0.0.0.0:7447"])
        lan.unplug(router); lan.plug(router)  # the cable at the switch, for partitions

Layout: one hub namespace holding a bridge device `br0`; every host namespace gets a
veth pair whose far end is plugged into `br0`. Every address lives inside namespaces
made here (the host's own namespace, routes and addresses are never touched).

Names carry a prefix unique to this run (`swn<pid>x<random>`), so parallel runs never
collide. `close()` kills every process started here (by process group) and deletes every
namespace, which also deletes their links; it runs from a finalizer even when a test
fails. Namespaces left by a run that was killed -9 are removed by the next run (their
owner pid is in the name and no longer alive).
"""

from __future__ import annotations

import os
import re
import secrets
import shutil
import signal
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path

SUBNET = "10.77.0"
NAME_PATTERN = re.compile(r"^swn(\d+)x[0-9a-f]+-")


class NetnsUnavailable(Exception):
    """This machine does not let us build namespaces; the message says why."""


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    result = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=20)
    if check and result.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)}: {result.stderr.strip() or result.returncode}")
    return result


def namespaces() -> list[str]:
    result = _ip("netns", "list", check=False)
    return [line.split()[0] for line in result.stdout.splitlines() if line.strip()]


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_orphans() -> list[str]:
    """Delete namespaces of earlier runs whose process is gone (a run killed -9)."""
    removed = []
    for name in namespaces():
        match = NAME_PATTERN.match(name)
        if match and not _pid_alive(int(match.group(1))):
            _ip("netns", "del", name, check=False)
            removed.append(name)
    return removed


def unavailable_reason() -> str | None:
    """None when namespaces, veth pairs and bridges can be made here; else why not."""
    if shutil.which("ip") is None:
        return "iproute2 (`ip`) is not installed"
    if os.geteuid() != 0:
        return "network namespaces need root"
    probe = f"swn{os.getpid()}x{secrets.token_hex(3)}-probe"
    made = _ip("netns", "add", probe, check=False)
    if made.returncode != 0:
        return f"`ip netns add` is not allowed here: {made.stderr.strip()}"
    try:
        for args in (
            ("-n", probe, "link", "add", "br0", "type", "bridge"),
            ("-n", probe, "link", "add", "va", "type", "veth", "peer", "name", "vb"),
        ):
            result = _ip(*args, check=False)
            if result.returncode != 0:
                return f"`ip {' '.join(args[2:5])}` failed: {result.stderr.strip()}"
    finally:
        _ip("netns", "del", probe, check=False)
    return None


@dataclass(frozen=True)
class Host:
    name: str
    namespace: str
    address: str
    port: str  # the hub-side veth, i.e. where the host is plugged into the switch

    def endpoint(self, port: int) -> str:
        return f"tcp/{self.address}:{port}"


class Lan:
    """Hosts on one switch, all inside namespaces made (and removed) here."""

    def __init__(self, label: str = "lan"):
        self.prefix = f"swn{os.getpid()}x{secrets.token_hex(3)}"
        self.label = label
        self.hosts: dict[str, Host] = {}
        self.processes: list[subprocess.Popen] = []
        self.made: list[str] = []
        self.hub = self._add_namespace("hub")
        _ip("-n", self.hub, "link", "add", "br0", "type", "bridge")
        _ip("-n", self.hub, "link", "set", "br0", "up")

    def __enter__(self) -> Lan:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _add_namespace(self, name: str) -> str:
        namespace = f"{self.prefix}-{name}"
        _ip("netns", "add", namespace)
        self.made.append(namespace)
        _ip("-n", namespace, "link", "set", "lo", "up")
        return namespace

    def add_host(self, name: str) -> Host:
        if name in self.hosts:
            raise ValueError(f"host {name} exists")
        index = len(self.hosts) + 1
        if index > 250:
            raise ValueError("at most 250 hosts on one switch")
        namespace = self._add_namespace(name)
        port = f"p{index}"
        _ip(
            "-n",
            self.hub,
            "link",
            "add",
            port,
            "type",
            "veth",
            "peer",
            "name",
            "eth0",
            "netns",
            namespace,
        )
        _ip("-n", self.hub, "link", "set", port, "master", "br0")
        _ip("-n", self.hub, "link", "set", port, "up")
        address = f"{SUBNET}.{index}"
        _ip("-n", namespace, "addr", "add", f"{address}/24", "dev", "eth0")
        _ip("-n", namespace, "link", "set", "eth0", "up")
        host = Host(name, namespace, address, port)
        self.hosts[name] = host
        return host

    def unplug(self, host: Host) -> None:
        """Pull the host's cable at the switch: its traffic stops both ways."""
        _ip("-n", self.hub, "link", "set", host.port, "down")

    def plug(self, host: Host) -> None:
        _ip("-n", self.hub, "link", "set", host.port, "up")

    def spawn(
        self, host: Host, args: list[str], log: Path, env: dict | None = None
    ) -> subprocess.Popen:
        """Run a command inside the host, in its own process group, output to `log`."""
        out = open(log, "wb")
        try:
            process = subprocess.Popen(
                ["ip", "netns", "exec", host.namespace, *args],
                stdout=out,
                stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL,
                start_new_session=True,
                env={**os.environ, **(env or {})},
            )
        finally:
            out.close()
        self.processes.append(process)
        return process

    def stop(self, process: subprocess.Popen, timeout: float = 5.0) -> int | None:
        """SIGTERM its process group, then SIGKILL after `timeout`; returns the exit code."""
        if process.poll() is None:
            _signal_group(process, signal.SIGTERM)
            try:
                process.wait(timeout)
            except subprocess.TimeoutExpired:
                _signal_group(process, signal.SIGKILL)
                process.wait(5)
        _signal_group(process, signal.SIGKILL)  # anything the leader left behind
        return process.returncode

    def close(self) -> None:
        """Kill every process started here, then delete every namespace (and so every link)."""
        for process in self.processes:
            if process.poll() is None:
                _signal_group(process, signal.SIGTERM)
        deadline = time.monotonic() + 3.0
        for process in self.processes:
            try:
                process.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
            _signal_group(process, signal.SIGKILL)
            process.wait(5)
        self.processes.clear()
        for namespace in reversed(self.made):
            _ip("netns", "del", namespace, check=False)
        self.made.clear()
        leftovers = [name for name in namespaces() if name.startswith(self.prefix)]
        if leftovers:
            raise RuntimeError(f"namespaces left behind: {leftovers}")


def _signal_group(process: subprocess.Popen, signum: int) -> None:
    try:
        os.killpg(process.pid, signum)
    except (ProcessLookupError, PermissionError):
        pass


def wait_for_line(
    path: Path, pattern: str, timeout: float, process: subprocess.Popen | None = None
) -> re.Match:
    """Wait until a line of the log at `path` matches `pattern`; fail with the log if not."""
    regex = re.compile(pattern)
    deadline = time.monotonic() + timeout
    while True:
        text = path.read_text(errors="replace") if path.exists() else ""
        for line in text.splitlines():
            match = regex.search(line)
            if match:
                return match
        if process is not None and process.poll() is not None:
            raise AssertionError(
                f"process exited ({process.returncode}) before /{pattern}/:\n{text[-3000:]}"
            )
        if time.monotonic() > deadline:
            raise AssertionError(
                f"no line matching /{pattern}/ within {timeout} s in {path}:\n{text[-3000:]}"
            )
        time.sleep(0.1)


class Deployment:
    """A compose file's services, each on its own host of a Lan, running the very commands
    the containers run. Only names change: a service name in an endpoint becomes that
    host's address, the mounted formation file is the local one, /data is a local folder."""

    def __init__(
        self,
        lan: Lan,
        compose: dict,
        config_path: Path,
        data_dir: Path,
        swarm: str,
        profiles: tuple[str, ...] = (),
    ):
        self.lan = lan
        self.config_path = Path(config_path)
        self.data_dir = Path(data_dir)
        self.swarm = swarm
        self.services = {
            name: spec
            for name, spec in compose["services"].items()
            if set(spec.get("profiles", [])) <= set(profiles)
        }
        self.hosts = {name: lan.add_host(name) for name in self.services}
        self.processes: dict[str, subprocess.Popen] = {}
        self.logs: dict[str, Path] = {}

    def argv(self, name: str) -> list[str]:
        from swarm.tools.cli.cmd_deploy import CONFIG_TARGET, RECORDINGS_DIR

        argv = []
        for arg in self.services[name]["command"]:
            if arg == CONFIG_TARGET:
                arg = str(self.config_path)
            elif arg.startswith(RECORDINGS_DIR + "/"):
                arg = str(self.data_dir / arg[len(RECORDINGS_DIR) + 1 :])
            else:
                match = re.fullmatch(r"tcp/([a-z0-9-]+):(\d+)", arg)
                if match and match.group(1) in self.hosts:
                    arg = f"tcp/{self.hosts[match.group(1)].address}:{match.group(2)}"
            argv.append(arg)
        return [self.swarm if argv[0] == "swarm" else argv[0], *argv[1:]]

    def start(self, name: str, log_suffix: str = "") -> subprocess.Popen:
        log = self.data_dir / f"{name}{log_suffix}.log"
        process = self.lan.spawn(self.hosts[name], self.argv(name), log)
        self.processes[name], self.logs[name] = process, log
        return process

    def names(self, role: str) -> list[str]:
        return [
            name
            for name, spec in self.services.items()
            if spec.get("labels", {}).get("swarm.role") == role
        ]
