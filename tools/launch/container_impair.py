"""Kernel impairments on running containers' links, applied from the host (docs/containers.md).

    plan = apply_commands(impairment, pid=4242, iptables="iptables-legacy")   # pure
    with ContainerImpairment(impairment, {"p-bridge-1": 4242, ...}) as impaired:
        ...                                           # until the run ends; then all removed

The project image runs as uid 10001 and has neither `nft`, `iptables`, `tc` nor
netfilterqueue, so nothing is done inside the containers: the host enters each one's network
namespace (`nsenter -t PID -n`, PID the container's first process) and makes there the
same rules as a namespace host of `swarm up --hosts-netns` (tools/launch/impair_kernel.py):
loss on what arrives on eth0 (nftables), delay and jitter on what leaves it (NFQUEUE and one
host-side delay line per container, tools/launch/delay_line.py), rate by tbf. So each
packet between two impaired containers is impaired once each way, as between namespace
hosts.

The namespaces are the containers', not ours: they outlive us, so every rule is deleted
one by one on the way out. The NFQUEUE rule carries `--queue-bypass`, so that if we die
without cleaning up (kill -9), packets pass unimpaired instead of stalling on a queue
nobody reads; `docker compose down` removes the rest with the namespaces.
"""

from __future__ import annotations

import os
import select
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from swarm.tools.errors import UserError
from swarm.tools.launch import impair_kernel
from swarm.tools.launch.delay_line import stop_delay_lines
from swarm.tools.launch.impair_spec import Impairment
from swarm.tools.processes import spawn

DEVICE = "eth0"  # a compose service's one network interface
QUEUE = 1  # queue numbers are per network namespace
DELAY_LINE_READY = 10.0  # s for a delay line to bind its queue


def nsenter(pid: int) -> list[str]:
    return ["nsenter", "-t", str(pid), "-n"]


def apply_commands(impairment: Impairment, pid: int, iptables: str) -> list[tuple[list, str]]:
    """(argv, stdin) in order, for one container, after its delay line runs (if any)."""
    commands = []
    if impairment.rate_bit:
        commands.append(
            (nsenter(pid) + ["tc", *impair_kernel.tbf_args(impairment.rate_bit, DEVICE)], None)
        )
    if impairment.needs_delay_line:
        rule = impair_kernel.nfqueue_rule(DEVICE, QUEUE) + ["--queue-bypass"]
        commands.append((nsenter(pid) + [iptables, *rule], None))
    if impairment.loss:
        commands.append(
            (nsenter(pid) + ["nft", "-f", "-"], impair_kernel.loss_ruleset(impairment, DEVICE))
        )
    return commands


def remove_commands(impairment: Impairment, pid: int, iptables: str) -> list[list[str]]:
    """What undoes apply_commands, in reverse; the delay line is stopped after these."""
    commands = []
    if impairment.loss:
        commands.append(nsenter(pid) + ["nft", "delete", "table", "inet", impair_kernel.TABLE])
    if impairment.needs_delay_line:
        rule = impair_kernel.nfqueue_rule(DEVICE, QUEUE, add=False) + ["--queue-bypass"]
        commands.append(nsenter(pid) + [iptables, *rule])
    if impairment.rate_bit:
        commands.append(nsenter(pid) + ["tc", "qdisc", "del", "dev", DEVICE, "root"])
    return commands


def delay_line_argv(impairment: Impairment, pid: int, label: str, stats: Path) -> list[str]:
    return nsenter(pid) + [
        sys.executable, "-m", "swarm.tools.launch.delay_line", "--queue", str(QUEUE),
        "--delay-ms", repr(impairment.delay_ms), "--jitter-ms", repr(impairment.jitter_ms),
        "--reorder", repr(impairment.reorder), "--label", label, "--stats", str(stats),
    ]  # fmt: skip


def missing(impairment: Impairment) -> list[str]:
    """What this machine lacks, one line each ([] when it can be done)."""
    if os.geteuid() != 0:
        return ["needs root (it enters the containers' network namespaces); run it as root"]
    problems = []
    for tool in ("nsenter", "docker"):
        if shutil.which(tool) is None:
            problems.append(f"needs `{tool}`")
    problems += [
        line
        for line in impair_kernel.missing_capabilities(impairment)
        if not line.startswith("needs `ip`")
    ]
    return problems


def docker_lines(args: list[str]) -> list[str]:
    result = subprocess.run(["docker", *args], capture_output=True, text=True, timeout=30)
    if result.returncode != 0:
        lines = (result.stderr or result.stdout).strip().splitlines()
        raise UserError(f"docker {args[0]}: {lines[-1] if lines else result.returncode}")
    return [line for line in result.stdout.splitlines() if line.strip()]


def project_containers(project: str) -> list[str]:
    """The running containers of a compose project, by name."""
    return sorted(
        docker_lines(
            ["ps", "--filter", f"label=com.docker.compose.project={project}", "--format",
             "{{.Names}}"]
        )
    )  # fmt: skip


def container_pid(name: str) -> int:
    """A running container's first process, whose network namespace is the container's."""
    result = subprocess.run(
        ["docker", "inspect", "--format", "{{.State.Pid}}", name],
        capture_output=True, text=True, timeout=30,
    )  # fmt: skip
    if result.returncode != 0:
        raise UserError(f"{name}: no such container")
    pid = int(result.stdout.strip() or 0)
    if pid <= 0:
        raise UserError(f"{name}: not running")
    return pid


def running(name: str) -> bool:
    result = subprocess.run(
        ["docker", "inspect", "--format", "{{.State.Running}}", name],
        capture_output=True, text=True, timeout=30,
    )  # fmt: skip
    return result.returncode == 0 and result.stdout.strip() == "true"


def _run(args: list[str], stdin: str | None = None) -> None:
    result = subprocess.run(args, capture_output=True, text=True, input=stdin, timeout=20)
    if result.returncode != 0:
        raise UserError(f"`{' '.join(args)}` failed: {result.stderr.strip() or result.returncode}")


class ContainerImpairment:
    """Applies the impairment to each container on entry; removes all of it on exit."""

    def __init__(self, impairment: Impairment, pids: dict[str, int]):
        self.impairment = impairment
        self.pids = pids
        self.iptables = impair_kernel.iptables_command() or "iptables"
        self.applied: list[str] = []  # containers whose rules (some of them) were made
        self.delay_lines: dict[str, subprocess.Popen] = {}
        self.stats: dict[str, dict | None] = {}
        self.drops: dict[str, int | None] = {}  # container -> packets nftables dropped
        self.stats_dir = Path(tempfile.mkdtemp(prefix="swarm-cimpair-"))

    def __enter__(self) -> ContainerImpairment:
        try:
            for name, pid in self.pids.items():
                if self.impairment.needs_delay_line:
                    self._start_delay_line(name, pid)
                self.applied.append(name)
                for argv, stdin in apply_commands(self.impairment, pid, self.iptables):
                    _run(argv, stdin)
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _start_delay_line(self, name: str, pid: int) -> None:
        argv = delay_line_argv(self.impairment, pid, name, self.stats_dir / f"{name}.json")
        process = spawn(
            argv, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
            text=True,
        )  # fmt: skip
        self.delay_lines[name] = process
        ready = select.select([process.stdout], [], [], DELAY_LINE_READY)[0]
        line = process.stdout.readline() if ready else ""
        if "delay line ready" not in line:
            error = process.stderr.read().strip().splitlines() if process.poll() else []
            raise UserError(
                f"{name}: the delay line did not start: "
                f"{error[-1] if error else 'no answer within %g s' % DELAY_LINE_READY}"
            )

    def close(self) -> None:
        """Rules first (a packet then no longer waits on the queue), then the delay lines
        (held packets go at once). A container that has exited took its rules with it, so
        failures here are ignored. Safe to call twice."""
        for name in self.applied:
            if self.impairment.loss:
                self.drops[name] = self._dropped(self.pids[name])
            for argv in remove_commands(self.impairment, self.pids[name], self.iptables):
                subprocess.run(argv, capture_output=True, timeout=20)
        self.applied = []
        files = {name: self.stats_dir / f"{name}.json" for name in self.delay_lines}
        self.stats.update(stop_delay_lines(self.delay_lines, files))
        self.delay_lines = {}
        shutil.rmtree(self.stats_dir, ignore_errors=True)

    def _dropped(self, pid: int) -> int | None:
        listing = subprocess.run(
            nsenter(pid) + ["nft", "list", "table", "inet", impair_kernel.TABLE],
            capture_output=True, text=True, timeout=20,
        )  # fmt: skip
        return impair_kernel.loss_packets_dropped(listing.stdout)

    def stats_lines(self) -> list[str]:
        lines = []
        if self.drops:
            lines.append(
                "loss: nftables dropped "
                + ", ".join(
                    f"{count} arriving at {name}"
                    if count is not None
                    else f"? at {name} (exited: its namespace went with it)"
                    for name, count in self.drops.items()
                )
            )
        for name, line in self.stats.items():
            if line is None:
                lines.append(f"{name}: the delay line left no statistics")
                continue
            held = line.get("held_ms") or {}
            lines.append(
                f"{name}: delay line held {line['accepted']}/{line['received']} packets, "
                f"p50 {held.get('p50', 0):.1f} ms, max {held.get('max', 0):.1f} ms"
            )
        return lines
