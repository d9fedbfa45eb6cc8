"""`swarm up --hosts-netns N`: the bridge and N groups of agents on hosts made of network
namespaces, joined by veth links to one switch, optionally impaired (docs/network.md).

    hosts = NetnsHosts(groups=2, impairment=parse("delay=30ms loss=10%"), transport="udp")
    hosts.build()                              # namespaces, links, delay lines, tbf
    argv = hosts.wrap(hosts.bridge, [...])     # `ip netns exec <ns> ...`
    hosts.start_loss()                         # at the plant's start
    hosts.close()                              # everything made here goes, however the run ended

Layout, as tests/netns.py builds its hosts: a hub namespace holds the switch `br0`; the
bridge's host (`<prefix>-b`, 10.78.0.1) and each agent host (`<prefix>-h1` ...,
10.78.0.2 ...) has one veth whose far end is plugged into `br0`. Each host impairs its own
way out (tools/launch/impair_kernel.py), so each direction between two hosts is impaired
once. Every rule, qdisc, veth and process lives in a namespace made here: deleting the
namespaces (after killing what runs in them, by pid) removes it all, and the machine's
own namespace is never touched.

Names carry a prefix unique to this run (`swu<pid>x<hex>`); namespaces of a run that was
killed -9 (its pid gone) are removed, with whatever still runs in them, by the next run.
"""

from __future__ import annotations

import json
import os
import re
import secrets
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

from swarm.tools.errors import UserError
from swarm.tools.launch import impair_kernel
from swarm.tools.launch.delay_line import stop_delay_lines
from swarm.tools.launch.impair_spec import Impairment
from swarm.tools.processes import spawn

SUBNET = "10.78.0"
BRIDGE_PORT = 7447
MESH_PORT = 7448  # each agent host's own zenoh listener, with direct peer carriage
LINKS_TABLE = "swarm_links"  # QUIC: the hosts each host hears (sessions())
NAME_PATTERN = re.compile(r"^swu(\d+)x[0-9a-f]+-")
TRANSPORTS = ("tcp", "udp", "quic")
DELAY_LINE_READY = 10.0  # s for a delay line to bind its queue
QUEUE = 1  # one queue per namespace: queue numbers are per namespace


def _run(args: list[str], stdin: str | None = None) -> subprocess.CompletedProcess:
    result = subprocess.run(args, capture_output=True, text=True, input=stdin, timeout=20)
    if result.returncode != 0:
        raise UserError(
            f"up: netns: `{' '.join(args)}` failed: {result.stderr.strip() or result.returncode}"
        )
    return result


def namespaces() -> list[str]:
    result = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True, timeout=20)
    return [line.split()[0] for line in result.stdout.splitlines() if line.strip()]


def pids_in(namespace: str) -> list[int]:
    result = subprocess.run(
        ["ip", "netns", "pids", namespace], capture_output=True, text=True, timeout=20
    )
    return [int(word) for word in result.stdout.split() if word.isdigit()]


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_namespace(namespace: str) -> None:
    """Kill what still runs inside it (by pid), then delete it, and so its links and rules."""
    for pid in pids_in(namespace):
        try:
            os.kill(pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
    subprocess.run(["ip", "netns", "del", namespace], capture_output=True, timeout=20)


def remove_orphans() -> list[str]:
    """Namespaces of earlier runs whose `swarm up` is gone (killed -9): removed."""
    removed = []
    for name in namespaces():
        match = NAME_PATTERN.match(name)
        if match and not _alive(int(match.group(1))):
            remove_namespace(name)
            removed.append(name)
    return removed


@dataclass(frozen=True)
class Host:
    name: str
    namespace: str
    address: str


@dataclass
class NetnsHosts:
    groups: int
    impairment: Optional[Impairment] = None
    transport: str = "tcp"
    backend: str = "ours"  # or "netem"
    seed: Optional[int] = None
    prefix: str = field(default_factory=lambda: f"swu{os.getpid()}x{secrets.token_hex(3)}")
    made: list[str] = field(default_factory=list)
    hosts: list[Host] = field(default_factory=list)  # the bridge's first, then h1 ...
    delay_lines: dict = field(default_factory=dict)  # namespace -> Popen
    stats: dict = field(default_factory=dict)  # what close() read back
    loss_on: bool = False

    @property
    def bridge(self) -> Host:
        return self.hosts[0]

    @property
    def agent_hosts(self) -> list[Host]:
        return self.hosts[1:]

    def check(self) -> None:
        """One UserError line for anything this machine cannot do; before anything starts."""
        if self.transport not in TRANSPORTS:
            raise UserError(f"--transport: {self.transport!r}: one of {', '.join(TRANSPORTS)}")
        problems = impair_kernel.missing_capabilities(self.impairment, self.backend)
        if problems:
            raise UserError(f"--hosts-netns: {'; '.join(problems)}")

    def listen_endpoint(self) -> str:
        return f"{self.transport}/{SUBNET}.1:{BRIDGE_PORT}"  # the bridge host, once built

    def wrap(self, host: Host, argv: list[str]) -> list[str]:
        return ["ip", "netns", "exec", host.namespace, *argv]

    # ---- direct peer carriage: the agent hosts as zenoh peers of each other ---------------

    def mesh_endpoint(self, host: Host) -> str:
        return f"{self.transport}/{host.address}:{MESH_PORT}"

    def mesh_files(self, quic_folder: Optional[str] = None) -> list[str]:
        """One zenoh JSON5 base per agent host (`--zenoh-config`) making its session a zenoh
        peer that listens on its own address; each host also connects to the hosts before
        it (`mesh_connect`), so a broadcast goes from host to host across one impaired
        link, not through the bridge (docs/network.md, peer exchange). Written into the
        run's stats folder, which close() removes. With QUIC (`quic_folder`: the run's CA,
        tools/launch/quic_certs.py) a host listens with TLS, so each gets a certificate
        for its own address and the CA that checks the bridge's and the other hosts'."""
        files = []
        for host in self.agent_hosts:
            path = self.stats_dir / f"{host.name}-mesh.json5"
            mesh = {"mode": "peer", "listen": {"endpoints": [self.mesh_endpoint(host)]}}
            if quic_folder is not None:
                from swarm.tools.launch.quic_certs import peer_tls

                tls = peer_tls(Path(quic_folder), host.name, host.address)
                mesh["transport"] = {"link": {"tls": tls}}
            path.write_text(json.dumps(mesh))
            files.append(str(path))
        return files

    def mesh_connect(self, index: int) -> list[str]:
        """The other agent hosts' listeners that agent host `index` (0-based) connects to:
        those before it, so each pair is one link (zenoh retries until the other listens)."""
        return [self.mesh_endpoint(host) for host in self.agent_hosts[:index]]

    def sessions(self) -> dict[str, list[str]]:
        """Each host's zenoh links as the kernel sees them now: the addresses of the other
        hosts it shares a TCP connection or a connected UDP socket with (`ss`), by host name.
        Seen from either end: a UDP listener's socket is not connected, so a UDP link shows
        only at the end that connected, and is counted for both. QUIC's sockets are never
        connected (one socket sends to every peer), so with QUIC the links are the hosts a
        host has had packets from, to or from a zenoh listener's port (`_watch_links`)."""
        if self.transport == "quic":
            return self._quic_links()
        out = {}
        for host in self.hosts:
            listing = subprocess.run(
                ["ip", "netns", "exec", host.namespace, "ss", "-Htun", "state", "established"],
                capture_output=True, text=True, timeout=20,
            )  # fmt: skip
            peers = set()
            for line in listing.stdout.splitlines():
                words = line.split()
                if len(words) >= 2:  # ... local:port peer:port (the last two columns)
                    address = words[-1].rsplit(":", 1)[0]
                    if address.startswith(SUBNET + ".") and address != host.address:
                        peers.add(address)
            out[host.name] = peers
        by_address = {host.address: host.name for host in self.hosts}
        for host in self.hosts:
            for address in list(out[host.name]):
                if address in by_address:
                    out[by_address[address]].add(host.address)
        return {
            name: sorted(peers, key=lambda a: int(a.rsplit(".", 1)[1]))
            for name, peers in out.items()
        }

    def _quic_links(self) -> dict[str, list[str]]:
        out = {}
        for host in self.hosts:
            listing = subprocess.run(
                ["ip", "netns", "exec", host.namespace, "nft", "-j", "list", "set", "inet",
                 LINKS_TABLE, "heard"],
                capture_output=True, text=True, timeout=20,
            )  # fmt: skip
            heard = set()
            if listing.returncode == 0:
                for item in json.loads(listing.stdout).get("nftables", []):
                    heard.update(a for a in item.get("set", {}).get("elem", []) if type(a) is str)
            out[host.name] = sorted(
                (a for a in heard if a.startswith(SUBNET + ".") and a != host.address),
                key=lambda a: int(a.rsplit(".", 1)[1]),
            )
        return out

    def _watch_links(self, host: Host) -> None:
        """QUIC: an nftables set of the hosts this one gets packets from, to or from a zenoh
        listener's port (so not scouting's multicast or its replies), read by sessions()."""
        ruleset = (
            f"table inet {LINKS_TABLE} {{\n"
            "  set heard { type ipv4_addr; flags dynamic; }\n"
            "  chain seen {\n"
            "    type filter hook input priority 0; policy accept;\n"
            f"    th sport {{ {BRIDGE_PORT}, {MESH_PORT} }} add @heard {{ ip saddr }}\n"
            f"    th dport {{ {BRIDGE_PORT}, {MESH_PORT} }} add @heard {{ ip saddr }}\n"
            "  }\n"
            "}\n"
        )
        _run(["ip", "netns", "exec", host.namespace, "nft", "-f", "-"], stdin=ruleset)

    # ---- building -------------------------------------------------------------------------

    def build(self) -> None:
        """Namespaces, switch, links, then the impairments that run from the start (delay,
        rate); on any failure what was made is removed and UserError says what failed."""
        remove_orphans()
        self.stats_dir = Path(tempfile.mkdtemp(prefix=f"{self.prefix}-"))
        try:
            hub = self._namespace("hub")
            _run(["ip", "-n", hub, "link", "add", "br0", "type", "bridge"])
            _run(["ip", "-n", hub, "link", "set", "br0", "up"])
            for index in range(self.groups + 1):
                name = "b" if index == 0 else f"h{index}"
                self.hosts.append(self._plug(hub, name, index + 1))
            if self.transport == "quic" and shutil.which("nft") is not None:
                for host in self.hosts:
                    self._watch_links(host)
            if self.impairment is not None and not self.impairment.empty:
                for host in self.hosts:
                    self._impair(host)
        except BaseException:
            self.close()
            raise

    def _namespace(self, name: str) -> str:
        namespace = f"{self.prefix}-{name}"
        _run(["ip", "netns", "add", namespace])
        self.made.append(namespace)
        _run(["ip", "-n", namespace, "link", "set", "lo", "up"])
        return namespace

    def _plug(self, hub: str, name: str, index: int) -> Host:
        namespace = self._namespace(name)
        port = f"p{index}"
        _run(["ip", "-n", hub, "link", "add", port, "type", "veth", "peer", "name", "eth0",
              "netns", namespace])  # fmt: skip
        _run(["ip", "-n", hub, "link", "set", port, "master", "br0"])
        _run(["ip", "-n", hub, "link", "set", port, "up"])
        address = f"{SUBNET}.{index}"
        _run(["ip", "-n", namespace, "addr", "add", f"{address}/24", "dev", "eth0"])
        _run(["ip", "-n", namespace, "link", "set", "eth0", "up"])
        return Host(name, namespace, address)

    def _impair(self, host: Host) -> None:
        impairment = self.impairment
        if self.backend == "netem":
            _run(["tc", "-n", host.namespace, *impair_kernel.netem_args(impairment, "eth0")])
            return
        if impairment.rate_bit:
            _run(["tc", "-n", host.namespace, *impair_kernel.tbf_args(impairment.rate_bit, "eth0")])
        if impairment.needs_delay_line:
            self._start_delay_line(host)
            iptables = impair_kernel.iptables_command()
            _run(["ip", "netns", "exec", host.namespace, iptables,
                  *impair_kernel.nfqueue_rule("eth0", QUEUE)])  # fmt: skip

    def _start_delay_line(self, host: Host) -> None:
        impairment = self.impairment
        seed = None if self.seed is None else self.seed * 1000 + len(self.delay_lines)
        argv = [
            sys.executable, "-m", "swarm.tools.launch.delay_line", "--queue", str(QUEUE),
            "--delay-ms", repr(impairment.delay_ms), "--jitter-ms", repr(impairment.jitter_ms),
            "--reorder", repr(impairment.reorder), "--label", host.namespace,
            "--stats", str(self.stats_dir / f"{host.name}.json"),
        ] + ([] if seed is None else ["--seed", str(seed)])  # fmt: skip
        process = spawn(
            self.wrap(host, argv),
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        self.delay_lines[host.namespace] = process
        import select

        ready = select.select([process.stdout], [], [], DELAY_LINE_READY)[0]
        line = process.stdout.readline() if ready else ""
        if "delay line ready" not in line:
            process.kill()
            error = process.stderr.read().strip().splitlines()
            raise UserError(
                f"up: netns: the delay line in {host.name} did not start: "
                f"{error[-1] if error else 'no answer within %g s' % DELAY_LINE_READY}"
            )

    def start_loss(self) -> None:
        """Loss from now on (the plant's start): zenoh's set-up messages (session, subscribers,
        liveliness), which UDP would not repeat, have gone through by then."""
        impairment = self.impairment
        if impairment is None or not impairment.loss or self.backend == "netem" or self.loss_on:
            return
        for host in self.hosts:
            _run(["ip", "netns", "exec", host.namespace, "nft", "-f", "-"],
                 stdin=impair_kernel.loss_ruleset(impairment, "eth0"))  # fmt: skip
        self.loss_on = True

    # ---- what happened, and cleaning up -----------------------------------------------------

    def describe(self) -> dict:
        """For the recording's `network` metadata and the verdict (asked, not yet measured)."""
        impairment = self.impairment or Impairment()
        return {
            "hosts": "netns",
            "host_groups": self.groups,
            "transport": self.transport,
            "impair": impairment.text(),
            "impairment": impairment.as_dict(),
            "backend": "none"
            if impairment.empty
            else ("netem" if self.backend == "netem" else "nftables+nfqueue+tbf"),
            "loss_from": "plant start",
        }

    def _read_counters(self) -> None:
        drops, seen, rcvbuf = {}, {}, {}
        for host in self.hosts:
            # UDP datagrams the host's kernel dropped for a full socket receive buffer (a
            # receiver too slow, e.g. on a busy machine): lost, but not by the impairment
            snmp = subprocess.run(
                ["ip", "netns", "exec", host.namespace, "cat", "/proc/net/snmp"],
                capture_output=True, text=True, timeout=20,
            )  # fmt: skip
            rcvbuf[host.name] = udp_counter(snmp.stdout, "RcvbufErrors")
            if not self.loss_on:
                continue
            listing = subprocess.run(
                ["ip", "netns", "exec", host.namespace, "nft", "list", "table", "inet",
                 impair_kernel.TABLE],
                capture_output=True, text=True, timeout=20,
            )  # fmt: skip
            drops[host.name] = impair_kernel.loss_packets_dropped(listing.stdout)
            seen[host.name] = impair_kernel.loss_packets_seen(listing.stdout)
        if drops:
            self.stats["loss_drops"] = drops
            self.stats["loss_seen"] = seen
        if rcvbuf:
            self.stats["udp_rcvbuf_errors"] = rcvbuf

    def close(self) -> None:
        """Stop the delay lines (held packets go at once), then kill whatever still runs in
        our namespaces, by pid, and delete them. Safe to call twice."""
        try:
            self._read_counters()
        except (OSError, subprocess.SubprocessError):
            pass
        stats_dir = getattr(self, "stats_dir", Path("/nonexistent"))
        files = {
            namespace: stats_dir / f"{namespace[len(self.prefix) + 1 :]}.json"
            for namespace in self.delay_lines
        }
        lines = {
            namespace[len(self.prefix) + 1 :]: stats
            for namespace, stats in stop_delay_lines(self.delay_lines, files).items()
        }
        if lines:
            self.stats["delay_lines"] = lines
        self.delay_lines = {}
        for namespace in reversed(self.made):
            remove_namespace(namespace)
        self.made = []
        if getattr(self, "stats_dir", None) is not None:
            shutil.rmtree(self.stats_dir, ignore_errors=True)
            self.stats_dir = None
        deadline = time.monotonic() + 5
        while True:
            left = [name for name in namespaces() if name.startswith(self.prefix)]
            if not left or time.monotonic() > deadline:
                break
            time.sleep(0.1)
        if left:
            raise UserError(f"up: netns: namespaces left behind: {', '.join(left)}")


def udp_counter(snmp: str, name: str) -> int | None:
    """One field of /proc/net/snmp's `Udp:` rows (a header row, then a row of values)."""
    rows = [line.split()[1:] for line in snmp.splitlines() if line.startswith("Udp:")]
    if len(rows) < 2 or name not in rows[0] or len(rows[1]) != len(rows[0]):
        return None
    return int(rows[1][rows[0].index(name)])


def stats_lines(hosts: NetnsHosts) -> list[str]:
    """What the kernel side did, one line per host, for the end of `swarm up`."""
    lines = []
    drops = hosts.stats.get("loss_drops") or {}
    for name, line in (hosts.stats.get("delay_lines") or {}).items():
        if line is None:
            lines.append(f"{name}: the delay line left no statistics")
            continue
        held = line.get("held_ms") or {}
        kernel = line.get("kernel") or {}
        lost = kernel.get("queue_dropped", 0) + kernel.get("user_dropped", 0)
        lines.append(
            f"{name}: delay line held {line['accepted']}/{line['received']} packets, "
            f"p50 {held.get('p50', 0):.1f} ms, max {held.get('max', 0):.1f} ms, "
            f"{lost} lost in the queue, cpu {line['cpu_s']:.2f} s"
        )
    if drops:
        lines.append(
            "loss: nftables dropped "
            + ", ".join(f"{count} arriving at {name}" for name, count in drops.items())
        )
    return lines
