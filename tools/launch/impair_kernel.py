"""Kernel impairments on one namespace's way out, and the checks that they can be made here.

    problems = missing_capabilities(impairment, backend="ours")   # one line each; [] when fine
    plan = egress_commands(impairment, "eth0", queue=1)           # what `apply` runs, pure
    loss = loss_ruleset(impairment, "eth0")                       # nftables, added at the start

Each host of `swarm up --hosts-netns` impairs what leaves it on eth0, so every packet
between two hosts is impaired exactly once and both directions alike (docs/network.md):

- loss: nftables, `numgen random mod 10000 < p*10000 drop` (table `inet swarm_impair`),
  on the way in (each host loses what reaches it, which is the same count of impaired
  directions), with a counter, so the drops the kernel made can be read back;
- delay, jitter, reorder: iptables' NFQUEUE target (nftables' own `queue` is not built into
  every kernel) hands each packet to our delay line (tools/launch/delay_line.py);
- rate: a `tbf` qdisc on eth0.
- backend `netem`: one `netem` qdisc does delay, jitter, loss, reorder and rate instead,
  where the kernel has it (`sch_netem`).

Everything lives inside the namespace, so deleting the namespace removes it all; the
host's own namespace is never touched.
"""

from __future__ import annotations

import importlib.util
import os
import shutil
import subprocess

from swarm.tools.launch.impair_spec import Impairment

TABLE = "swarm_impair"


def iptables_command() -> str | None:
    """The iptables with the NFQUEUE target: the legacy one where both exist."""
    for name in ("iptables-legacy", "iptables"):
        if shutil.which(name):
            return name
    return None


def netem_available() -> bool:
    """Whether this kernel has the netem qdisc: tried on a dummy device in a throwaway namespace."""
    name = f"swprobe{os.getpid()}"
    if subprocess.run(["ip", "netns", "add", name], capture_output=True).returncode != 0:
        return False
    try:
        result = subprocess.run(
            ["tc", "-n", name, "qdisc", "add", "dev", "lo", "root", "netem", "delay", "1ms"],
            capture_output=True,
        )
        return result.returncode == 0
    finally:
        subprocess.run(["ip", "netns", "del", name], capture_output=True)


def missing_capabilities(impairment: Impairment | None, backend: str = "ours") -> list[str]:
    """What this machine lacks for namespace hosts with this impairment, one line each."""
    problems = []
    if os.geteuid() != 0:
        problems.append("needs root (network namespaces and netfilter rules); run it as root")
        return problems
    if shutil.which("ip") is None:
        problems.append("needs `ip` (iproute2)")
    if impairment is None or impairment.empty:
        return problems
    if backend == "netem":
        if shutil.which("tc") is None:
            problems.append("needs `tc` (iproute2)")
        elif not problems and not netem_available():
            problems.append(
                "backend=netem: this kernel has no netem qdisc (CONFIG_NET_SCH_NETEM); "
                "leave the backend out to use nftables and the delay line"
            )
        return problems
    if impairment.loss and shutil.which("nft") is None:
        problems.append("loss needs `nft` (nftables)")
    if impairment.needs_delay_line:
        if iptables_command() is None:
            problems.append("delay needs `iptables-legacy` or `iptables` (the NFQUEUE target)")
        if importlib.util.find_spec("netfilterqueue") is None:
            problems.append(
                "delay needs the Python package netfilterqueue (pip install netfilterqueue; "
                "it builds against libnetfilter-queue-dev)"
            )
    if impairment.rate_bit and shutil.which("tc") is None:
        problems.append("rate needs `tc` (iproute2)")
    return problems


def loss_ruleset(impairment: Impairment, device: str) -> str:
    """The nftables ruleset dropping `loss` of what arrives on `device` (for `nft -f -`).

    On the way in, not out: a packet dropped on the output hook fails the sender's
    `sendto` with EPERM, so the sender would know; a real link loses packets silently.
    The first rule only counts what arrives, so that the drops can be set against what the
    rule saw (`loss_packets_seen`), whatever the machine's load did to the traffic."""
    threshold = int(round(impairment.loss * 10000))
    return (
        f"table inet {TABLE} {{\n"
        f"  chain lose {{\n"
        f"    type filter hook prerouting priority -10; policy accept;\n"
        f'    iifname "{device}" counter\n'
        f'    iifname "{device}" numgen random mod 10000 < {threshold} counter drop\n'
        f"  }}\n"
        f"}}\n"
    )


def tbf_args(rate_bit: int, device: str) -> list[str]:
    """tc arguments for a token bucket at `rate_bit`: a burst of 10 ms of traffic (at least
    two full frames) and a queue of up to 200 ms before tbf drops."""
    burst = max(2 * 1514, rate_bit // 8 // 100)
    limit = max(4 * 1514, rate_bit // 8 // 5)
    return [
        "qdisc", "add", "dev", device, "root", "tbf",
        "rate", f"{rate_bit}bit", "burst", str(burst), "limit", str(limit),
    ]  # fmt: skip


def netem_args(impairment: Impairment, device: str) -> list[str]:
    """tc arguments for one netem qdisc doing all of it (where the kernel has netem)."""
    args = ["qdisc", "add", "dev", device, "root", "netem"]
    if impairment.delay_ms or impairment.jitter_ms:
        args += ["delay", f"{impairment.delay_ms:g}ms"]
        if impairment.jitter_ms:
            args += [f"{impairment.jitter_ms:g}ms", "distribution", "normal"]
    if impairment.loss:
        args += ["loss", f"{100 * impairment.loss:g}%"]
    if impairment.reorder:
        args += ["reorder", f"{100 * impairment.reorder:g}%"]
    if impairment.rate_bit:
        args += ["rate", f"{impairment.rate_bit}bit"]
    return args


def nfqueue_rule(device: str, queue: int, add: bool = True) -> list[str]:
    """iptables arguments sending what leaves on `device` to our delay line's queue."""
    return [
        "-w", "-A" if add else "-D", "OUTPUT", "-o", device, "-j", "NFQUEUE",
        "--queue-num", str(queue),
    ]  # fmt: skip


def loss_packets_dropped(nft_listing: str) -> int | None:
    """The drop counter from `nft list table inet swarm_impair` (None when there is none)."""
    import re

    match = re.search(r"counter packets (\d+) bytes \d+ drop", nft_listing)
    return int(match.group(1)) if match else None


def loss_packets_seen(nft_listing: str) -> int | None:
    """The counting rule's packets: everything that arrived, dropped or not (None if none)."""
    import re

    match = re.search(r'iifname "[^"]+" counter packets (\d+) bytes \d+\s*$', nft_listing, re.M)
    return int(match.group(1)) if match else None
