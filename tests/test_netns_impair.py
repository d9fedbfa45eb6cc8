"""Kernel impairments between namespace hosts, for real (`pytest -m netns`; root).

The delay line against what it was asked (added delay, jitter, nothing lost), an impaired
paper formation over UDP whose recording shows the loss and the delay asked for, and
`swarm up --hosts-netns` leaving nothing behind when interrupted or killed. Real delay
cannot be lockstep: runs are short and wall-clock, and every tolerance is stated here.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

import harness
from netns import unavailable_reason

pytestmark = [pytest.mark.netns, pytest.mark.network, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(autouse=True)
def _needs_the_kernel_side():
    from swarm.tools.launch.impair_kernel import missing_capabilities
    from swarm.tools.launch.impair_spec import parse

    reason = unavailable_reason() or "; ".join(
        missing_capabilities(parse("delay=1ms loss=1% rate=1mbit"))
    )
    if reason:
        pytest.skip(reason)


ECHO = textwrap.dedent(
    """
    import json, socket, struct, sys, time
    if sys.argv[1] == "server":
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM); s.bind(("0.0.0.0", 9999))
        print("serving", flush=True)
        while True:
            data, peer = s.recvfrom(2048); s.sendto(data, peer)
    host, n, gap = sys.argv[2], int(sys.argv[3]), float(sys.argv[4])
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM); s.settimeout(0.005)
    sent, rtts, end = {}, [], None
    for i in range(n):
        sent[i] = time.monotonic(); s.sendto(struct.pack("!I", i), (host, 9999))
        wake = time.monotonic() + gap
        while time.monotonic() < wake or (i == n - 1 and len(rtts) < n and time.monotonic() < wake + 2):
            try:
                data = s.recv(2048)
            except socket.timeout:
                continue
            rtts.append((time.monotonic() - sent[struct.unpack("!I", data)[0]]) * 1e3)
    print(json.dumps(rtts))
    """
)


def _echo_rtts(hosts, count: int, gap: float) -> list[float]:
    server = subprocess.Popen(
        hosts.wrap(hosts.agent_hosts[0], [sys.executable, "-c", ECHO, "server"]),
        stdout=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    try:
        assert server.stdout.readline().strip() == "serving"
        client = subprocess.run(
            hosts.wrap(
                hosts.bridge,
                [
                    sys.executable,
                    "-c",
                    ECHO,
                    "client",
                    hosts.agent_hosts[0].address,
                    str(count),
                    str(gap),
                ],
            ),  # fmt: skip
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert client.returncode == 0, client.stderr
        return json.loads(client.stdout)
    finally:
        os.killpg(server.pid, signal.SIGKILL)
        server.wait(5)


DELAY_MS, JITTER_MS = 30.0, 5.0


@pytest.mark.timeout(90)
def test_the_delay_line_adds_the_delay_and_jitter_asked_for_and_loses_nothing():
    import numpy as np

    from swarm.tools.launch.impair_spec import parse
    from swarm.tools.launch.netns_hosts import NetnsHosts

    hosts = NetnsHosts(groups=1, impairment=parse(f"delay={DELAY_MS}ms jitter={JITTER_MS}ms"))
    hosts.check()
    hosts.build()
    try:
        rtts = np.array(_echo_rtts(hosts, count=300, gap=0.02))  # 50 packets/s each way
    finally:
        hosts.close()
    lines = hosts.stats["delay_lines"]
    # Nothing lost: every echo came back, and each delay line let go all it was given.
    assert len(rtts) == 300
    for name, line in lines.items():
        assert line["received"] == line["accepted"] >= 300, (name, line)
        assert line["verdict_errors"] == 0
        assert line["kernel"]["queue_dropped"] == 0 and line["kernel"]["user_dropped"] == 0
        held = line["held_ms"]
        # Its holds: the asked delay, late by at most 3 ms at the median (the machine's
        # scheduling), with the asked jitter's spread (normal, std 5 ms: within 30 %).
        assert DELAY_MS - 1.0 <= held["p50"] <= DELAY_MS + 3.0, (name, held)
        assert line["held_ms_std"] == pytest.approx(JITTER_MS, rel=0.3), (name, line)
    # The round trip crosses two delay lines: 2 x 30 ms, plus the echo's own few ms.
    assert 2 * DELAY_MS - 2.0 <= np.median(rtts) <= 2 * DELAY_MS + 8.0, np.median(rtts)
    assert np.std(rtts) == pytest.approx(np.sqrt(2) * JITTER_MS, rel=0.35)


def _deployed_config(tmp_path: Path) -> Path:
    import yaml

    from swarm.formation.config import with_overrides
    from swarm.runtime.run_config import load_config

    config = with_overrides(load_config(ROOT / "configs" / "paper-fig1.yaml"), v_max=2.0)
    path = tmp_path / "paper-vmax2.yaml"
    path.write_text(yaml.safe_dump(config.model_dump(mode="json"), sort_keys=False))
    return path


LOSS, DELAY = 0.10, 20.0  # each way
PLANT_HZ = 200  # configs/paper-fig1.yaml's plant_hz: the round trip waits up to one step
LUMP = 10  # messages one lost packet can take: a host's 5 agents, for up to two ticks


@pytest.mark.timeout(120)
def test_an_impaired_paper_formation_over_udp_shows_the_loss_and_delay_asked_for(tmp_path):
    from swarm.tools.recording.link_report import link_report
    from swarm.tools.recording.reader import read_run

    record = tmp_path / "run.mcap"
    result = subprocess.run(
        [*harness.SWARM, "up", str(_deployed_config(tmp_path)), "--hosts-netns", "2",
         "--transport", "udp", "--impair", f"delay={DELAY:g}ms loss={100 * LOSS:g}%",
         "--duration", "6", "--record", str(record), "--json", "--seed", "5"],
        capture_output=True, text=True, timeout=100, start_new_session=True,
    )  # fmt: skip
    assert result.returncode in (0, 3), result.stderr[-3000:]
    verdict = json.loads(result.stdout.strip().splitlines()[-1])
    assert verdict["network"]["transport"] == "udp"
    assert verdict["network"]["backend"] == "nftables+nfqueue+tbf"
    report = link_report(read_run(record, agent_messages=True))
    network = verdict["network"]
    # The recording names what it ran under.
    assert report["network"]["transport"] == "udp"
    assert report["network"]["impairment"]["loss"] == LOSS
    assert report["seam_dropped"] == 0  # the seam did nothing: the kernel did it all
    # Loss, from the kernel's own counters: each host's rule dropped about LOSS of what it
    # saw arrive (within 5 binomial sd of that host's count), whatever the load.
    seen, dropped = network["loss_seen"], network["loss_drops"]
    assert set(seen) == set(dropped) == {"b", "h1", "h2"}, network
    for host, n in seen.items():
        assert n > 300, (host, seen)
        assert abs(dropped[host] / n - LOSS) <= 5 * (LOSS * (1 - LOSS) / n) ** 0.5, (host, network)
    # Every datagram the rule let through reached its socket, or was counted lost at a full
    # receive buffer (a receiver too slow on a busy machine): so the share of messages each
    # side lost is, in expectation, what the kernel lost at its hosts. Not message for
    # message: each agent host is one `swarm host` session, so zenoh carries its five
    # agents' measurements (and their commands) of one tick in one packet, and more after a
    # stall; a packet lost loses them all. Messages are lost in lumps of up to LUMP, which
    # widens a share's spread by sqrt(LUMP) over a binomial's (a CI run lost 6.5 % of its
    # measurements at a 10 % packet loss, 2.9 binomial sd); 4 of those widened sd.
    buffers = network["udp_rcvbuf_errors"]

    def kernel_lost(hosts):
        return sum(dropped[h] + buffers[h] for h in hosts) / sum(seen[h] for h in hosts)

    def spread(messages):
        return 4 * (LOSS * (1 - LOSS) * LUMP / messages) ** 0.5

    cmds = report["cmd_counted"]["sent"]
    assert cmds > 1500
    assert report["cmd_delivered"] <= 1 - LOSS + spread(cmds), report
    assert report["cmd_delivered"] == pytest.approx(1 - kernel_lost(["b"]), abs=spread(cmds)), (
        report
    )
    # Measurements: what arrived at the agents (their bus counts those replaced unread by a
    # newer one while the agent was busy, `overwritten`) is what the agent hosts let in.
    senses = report["sense_counted"]["sent"]
    assert senses > 1000
    assert report["sense_delivered"] <= report["sense_arrived"] <= 1 - LOSS + spread(senses), report
    assert report["sense_arrived"] == pytest.approx(
        1 - kernel_lost(["h1", "h2"]), abs=spread(senses)
    ), (report, network)
    # Delay: a measurement and its command cross two impaired directions, each held by its
    # delay line for what that line measured (about DELAY); on top come one plant step
    # (the command waits for the next), the agent's compute and the wake-ups of the agent
    # and the bridge on this machine. A wake-up is bounded by what the delay lines saw of
    # their own (`lateness_us` p99, this run's scheduling); compute by 5 ms. On a quiet
    # machine that is under 2 x DELAY + 15 ms, which stays the bound there.
    lines = network["delay_lines"]
    held = {name: line["held_ms"]["p50"] for name, line in lines.items()}
    wake_ms = max(line["lateness_us"]["p99"] for line in lines.values()) / 1e3
    step_ms = 1e3 / PLANT_HZ
    measured = held["b"] + max(held["h1"], held["h2"]) + step_ms + 5.0 + 2 * wake_ms
    rtt_ms = 1e3 * report["rtt"]["p50"]
    assert 2 * DELAY <= rtt_ms <= max(2 * DELAY + 15.0, measured), (report["rtt"], held, wake_ms)
    # and the delay lines held every packet for about DELAY, losing none
    for name, line in lines.items():
        assert line["received"] == line["accepted"], (name, line)
        assert line["kernel"]["queue_dropped"] == 0, (name, line)
        assert DELAY - 1.0 <= line["held_ms"]["p50"] <= DELAY + 3.0, (name, line)


def _ours(prefix: str, run: str) -> list[str]:
    """Processes still alive whose command line names this run or its namespaces."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:
            continue
        if (prefix in cmdline or f"--run {run}" in cmdline) and "pytest" not in cmdline:
            found.append(f"{entry.name}: {cmdline[:200]}")
    return found


def _start_impaired_run(tmp_path: Path, run: str) -> subprocess.Popen:
    return subprocess.Popen(
        [*harness.SWARM, "up", str(_deployed_config(tmp_path)), "--hosts-netns", "2",
         "--impair", "delay=10ms jitter=2ms loss=5% rate=2mbit", "--duration", "60",
         "--run", run],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True,
    )  # fmt: skip


def _wait_for_plant(process: subprocess.Popen) -> str:
    seen = []
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        line = process.stderr.readline()
        seen.append(line)
        if "up: plant started" in line:
            return "".join(seen)
        if not line and process.poll() is not None:
            break
    raise AssertionError("".join(seen)[-3000:])


def _namespaces(prefix: str) -> list[str]:
    from swarm.tools.launch.netns_hosts import namespaces

    return [name for name in namespaces() if name.startswith(prefix)]


@pytest.mark.timeout(120)
def test_an_interrupted_run_leaves_no_namespace_rule_queue_or_process(tmp_path):
    run = f"netns-int-{os.getpid()}"
    process = _start_impaired_run(tmp_path, run)
    prefix = f"swu{process.pid}x"
    try:
        _wait_for_plant(process)
        made = _namespaces(prefix)
        assert len(made) == 4, made  # hub, the bridge's host, two agent hosts
        assert _ours(prefix, run)  # the delay lines and the run's processes, found by name
        time.sleep(1.0)
        os.killpg(process.pid, signal.SIGINT)
        process.wait(60)
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait(10)
    # The rules, qdiscs, veths and queues all lived in those namespaces: with them, gone.
    assert _namespaces(prefix) == []
    assert _ours(prefix, run) == []


@pytest.mark.timeout(120)
def test_after_a_kill_9_the_processes_die_and_the_next_run_removes_the_namespaces(tmp_path):
    from swarm.tools.launch.netns_hosts import remove_orphans

    run = f"netns-kill-{os.getpid()}"
    process = _start_impaired_run(tmp_path, run)
    prefix = f"swu{process.pid}x"
    try:
        _wait_for_plant(process)
        os.kill(process.pid, signal.SIGKILL)  # swarm up alone: its children see it die
        process.wait(10)
        deadline = time.monotonic() + 15
        while _ours(prefix, run) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert _ours(prefix, run) == []
        assert len(_namespaces(prefix)) == 4  # what a killed run cannot remove itself
    finally:
        removed = remove_orphans()  # what the next run does first
    assert len([name for name in removed if name.startswith(prefix)]) == 4
    assert _namespaces(prefix) == []


@pytest.mark.timeout(120)
def test_direct_peer_carriage_over_quic_crosses_the_impaired_links_host_to_host_and_converges(
    tmp_path,
):
    """exchange: peer, peer_carriage: direct on two agent hosts: each host's session is a
    zenoh peer of the other, so the broadcasts between them go host to host through the
    kernel's impairments, nothing of ours in between (docs/network.md, peer exchange). On
    QUIC, which is TLS: each agent host listens for the other with a certificate of its own
    from the run's CA (tools/launch/quic_certs.py)."""
    import yaml

    from swarm.runtime.run_config import load_config

    data = load_config(ROOT / "configs" / "paper-fig1-saturated.yaml").model_dump(mode="json")
    data.pop("transport")  # left to the hosts' zenoh files: peers of each other
    data.update(exchange="peer", peer_carriage="direct")
    config = tmp_path / "peer-direct.yaml"
    config.write_text(yaml.safe_dump(data, sort_keys=False))
    result = subprocess.run(
        [*harness.SWARM, "up", str(config), "--hosts-netns", "2", "--transport", "quic",
         "--impair", "delay=20ms jitter=5ms loss=5%", "--until-converged", "--duration", "20",
         "--json", "--seed", "3"],
        capture_output=True, text=True, timeout=100, start_new_session=True,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr[-3000:]
    verdict = json.loads(result.stdout.strip().splitlines()[-1])
    assert verdict["converged"] is True
    assert verdict["peer"]["carriage"] == "direct" and verdict["peer"]["malformed"] == 0
    # every agent broadcast on nearly every tick (QUIC resends what the kernel drops)
    sent = sum(row["sent"] for row in verdict["per_agent"].values())
    assert verdict["peer"]["broadcasts"] >= 0.9 * sent > 0, (verdict["peer"], sent)
    network = verdict["network"]
    assert network["transport"] == "quic"
    # The kernel's view while the run went: each agent host has had packets from the bridge's
    # host and from the other agent host (10.78.0.2 <-> .3) on a zenoh listener's port, not
    # only the star (QUIC's sockets are never connected: an nftables set, not `ss`).
    assert network["sessions"]["h1"] == ["10.78.0.1", "10.78.0.3"], network["sessions"]
    assert network["sessions"]["h2"] == ["10.78.0.1", "10.78.0.2"], network["sessions"]
    # and the impairment acted on it: every host's delay line held and let go every packet,
    # and nftables dropped some arriving at each agent host
    for name, line in network["delay_lines"].items():
        assert line["received"] == line["accepted"] > 0, (name, line)
    assert all(network["loss_drops"][host] > 0 for host in ("h1", "h2")), network
