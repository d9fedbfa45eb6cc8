"""The impairment string, the kernel commands it becomes, the delay line's schedule and
the link report: pure, no processes (the kernel side: tests/test_netns_impair.py)."""

from __future__ import annotations

import pytest

from swarm.tools.launch import impair_kernel
from swarm.tools.launch.delay_line import DelayLine
from swarm.tools.launch.impair_spec import Impairment, parse


def test_a_full_string_parses_and_its_text_parses_back_to_the_same():
    impairment = parse("delay=30ms jitter=5ms loss=10% rate=1mbit reorder=5%")
    assert impairment == Impairment(30.0, 5.0, 0.1, 1_000_000, 0.05)
    assert parse(impairment.text()) == impairment
    assert parse("loss=0.1,delay=0.5s") == Impairment(delay_ms=500.0, loss=0.1)
    assert parse("jitter=200us").jitter_ms == pytest.approx(0.2)
    assert parse("rate=500KBIT").rate_bit == 500_000


@pytest.mark.parametrize(
    "text, words",
    [
        ("", "empty"),
        ("delay=30", "delay=30: a time such as 30ms"),
        ("delay", "each term is key=value"),
        ("latency=3ms", "latency: unknown; the keys are delay, jitter, loss, rate, reorder"),
        ("delay=1ms delay=2ms", "delay: given twice"),
        ("loss=100%", "must be at least 0 and below 100 %"),
        ("loss=-1%", "a percentage such as 10%"),
        ("rate=1kbit", "rate=1kbit: at least 8kbit"),
        ("rate=fast", "a rate such as 1mbit"),
        ("reorder=5%", "reorder: needs a delay"),
        ("delay=11s", "delay: at most 10 s"),
    ],
)
def test_a_string_that_cannot_be_done_is_one_line_naming_the_term(text, words):
    with pytest.raises(ValueError) as caught:
        parse(text)
    assert words in str(caught.value) and "\n" not in str(caught.value)


def test_what_needs_what(monkeypatch):
    monkeypatch.setattr(impair_kernel.os, "geteuid", lambda: 1000)
    assert impair_kernel.missing_capabilities(parse("loss=1%")) == [
        "needs root (network namespaces and netfilter rules); run it as root"
    ]
    monkeypatch.setattr(impair_kernel.os, "geteuid", lambda: 0)
    monkeypatch.setattr(impair_kernel.shutil, "which", lambda name: None)
    monkeypatch.setattr(impair_kernel.importlib.util, "find_spec", lambda name: None)
    problems = impair_kernel.missing_capabilities(parse("delay=1ms loss=1% rate=1mbit"))
    assert problems == [
        "needs `ip` (iproute2)",
        "loss needs `nft` (nftables)",
        "delay needs `iptables-legacy` or `iptables` (the NFQUEUE target)",
        "delay needs the Python package netfilterqueue (pip install netfilterqueue; "
        "it builds against libnetfilter-queue-dev)",
        "rate needs `tc` (iproute2)",
    ]
    # no impairment: only namespaces are needed
    assert impair_kernel.missing_capabilities(Impairment()) == ["needs `ip` (iproute2)"]


def test_the_kernel_commands():
    ruleset = impair_kernel.loss_ruleset(parse("loss=12.5%"), "eth0")
    assert "hook prerouting" in ruleset  # on the way in: a drop on output fails the sender
    assert 'iifname "eth0" numgen random mod 10000 < 1250 counter drop' in ruleset
    assert impair_kernel.tbf_args(1_000_000, "eth0")[:8] == [
        "qdisc", "add", "dev", "eth0", "root", "tbf", "rate", "1000000bit",
    ]  # fmt: skip
    assert impair_kernel.netem_args(parse("delay=30ms jitter=5ms loss=1% reorder=2%"), "eth0") == [
        "qdisc", "add", "dev", "eth0", "root", "netem", "delay", "30ms", "5ms",
        "distribution", "normal", "loss", "1%", "reorder", "2%",
    ]  # fmt: skip
    assert impair_kernel.nfqueue_rule("eth0", 1) == [
        "-w", "-A", "OUTPUT", "-o", "eth0", "-j", "NFQUEUE", "--queue-num", "1",
    ]  # fmt: skip
    # a first rule counts everything arriving, so the drops can be set against it
    assert 'iifname "eth0" counter\n' in ruleset
    assert ruleset.index('"eth0" counter\n') < ruleset.index("counter drop")
    listing = (
        "table inet swarm_impair {\n\tchain lose {\n"
        '\t\tiifname "eth0" counter packets 170 bytes 20400\n'
        '\t\tiifname "eth0" numgen random mod 10000 < 1250 counter packets 17 bytes 2040 drop\n'
        "\t}\n}\n"
    )
    assert impair_kernel.loss_packets_dropped(listing) == 17
    assert impair_kernel.loss_packets_seen(listing) == 170


def test_udp_receive_buffer_drops_are_read_from_proc_net_snmp():
    from swarm.tools.launch.netns_hosts import udp_counter

    snmp = (
        "Udp: InDatagrams NoPorts InErrors OutDatagrams RcvbufErrors SndbufErrors\n"
        "Udp: 2458 0 3 2700 3 0\n"
        "UdpLite: InDatagrams NoPorts InErrors OutDatagrams RcvbufErrors SndbufErrors\n"
        "UdpLite: 0 0 0 0 0 0\n"
    )
    assert udp_counter(snmp, "RcvbufErrors") == 3
    assert udp_counter("", "RcvbufErrors") is None


def test_the_delay_line_holds_each_packet_for_its_delay_and_never_lets_one_overtake():
    line = DelayLine(delay_s=0.030, jitter_s=0.010, reorder=0.0, seed=3)
    for i in range(2000):
        assert line.arrive(i, now=i * 0.001) is False
    released = line.due(float("inf"))
    assert [packet for _, _, packet in released] == list(range(2000))  # in order, none lost
    holds = [release - arrived for release, arrived, _ in released]
    assert min(holds) >= 0.0
    releases = [release for release, _, _ in released]
    assert releases == sorted(releases)
    # the draws themselves: normal around the delay (ordering only ever adds to a hold)
    draws = [DelayLine(0.030, 0.010, 0.0, seed).hold_for() for seed in range(3000)]
    mean = sum(draws) / len(draws)
    std = (sum((d - mean) ** 2 for d in draws) / len(draws)) ** 0.5
    assert mean == pytest.approx(0.030, abs=0.001) and std == pytest.approx(0.010, rel=0.08)


def test_reordered_packets_go_at_once_and_the_rest_wait():
    line = DelayLine(delay_s=0.050, jitter_s=0.0, reorder=0.25, seed=1)
    at_once = sum(line.arrive(i, now=0.0) for i in range(4000))
    assert at_once == pytest.approx(1000, rel=0.1)
    assert line.received == 4000 and len(line.held) == 4000 - at_once
    assert line.due(0.049) == [] and len(line.due(0.050)) == 4000 - at_once


# --- bad input at `swarm up`: one line, exit 1, before anything starts ----------------------

TRIANGLE = "configs/triangle.yaml"


def up_error(*args: str) -> str:
    from pathlib import Path

    from typer.testing import CliRunner

    from swarm.tools.cli.main import app

    config = str(Path(__file__).resolve().parents[1] / TRIANGLE)
    result = CliRunner().invoke(app, ["up", config, *args])
    assert result.exit_code == 1, result.output
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in result.output
    return lines[0]


@pytest.mark.parametrize(
    "args, line",
    [
        (["--impair", "loss=5%"], "error: --impair: needs --hosts-netns N"),
        (["--hosts-netns", "1", "--impair", "delay=30"], "error: --impair: delay=30: a time"),
        (["--hosts-netns", "0"], "error: --hosts-netns: must be 1 or more, got 0"),
        (["--transport", "sctp"], "error: --transport: 'sctp': one of tcp, udp, quic"),
        (["--transport", "quic", "--agent-cmd", "true {id}"], "error: --transport quic: not yet"),
        (["--hosts-netns", "2", "--hosts", "2"], "error: --hosts-netns: replaces --hosts"),
        (
            ["--hosts-netns", "1", "--lockstep", "--impair", "delay=5ms"],
            "error: --impair: not with --lockstep",
        ),
    ],
)
def test_bad_network_flags_are_one_line(args, line):
    assert up_error(*args).startswith(line)


def test_without_root_it_says_so_in_one_line(monkeypatch):
    monkeypatch.setattr(impair_kernel.os, "geteuid", lambda: 1000)
    assert up_error("--hosts-netns", "2", "--impair", "loss=5%") == (
        "error: --hosts-netns: needs root (network namespaces and netfilter rules); run it as root"
    )


def test_compose_impair_checks_the_string_writes_the_file_and_names_the_step_that_applies_it(
    tmp_path,
):
    from pathlib import Path

    from typer.testing import CliRunner

    from swarm.tools.cli.main import app

    config = str(Path(__file__).resolve().parents[1] / TRIANGLE)
    out = tmp_path / "compose.yml"
    result = CliRunner().invoke(app, ["compose", config, "-o", str(out), "--impair", "loss=5%"])
    assert result.exit_code == 0 and out.exists()
    assert (
        "swarm compose-impair -p swarm-triangle --until swarm-triangle-bridge-1 "
        "--impair 'loss=5%'" in result.output
    )
    bad = CliRunner().invoke(app, ["compose", config, "-o", str(out), "--impair", "loss=5"])
    assert bad.exit_code == 1
    assert bad.output.strip() == "error: --impair: loss=5: must be at least 0 and below 100 %"


@pytest.mark.network
@pytest.mark.slow
@pytest.mark.timeout(60)
@pytest.mark.parametrize("transport", ["udp", "quic"])
def test_a_loopback_run_over_udp_or_quic_names_its_transport_in_the_recording(tmp_path, transport):
    import subprocess
    from pathlib import Path

    import harness
    from swarm.tools.recording.link_report import link_report
    from swarm.tools.recording.reader import read_run

    record = tmp_path / "udp.mcap"
    config = str(Path(__file__).resolve().parents[1] / TRIANGLE)
    result = subprocess.run(
        [*harness.SWARM, "up", config, "--transport", transport, "--duration", "1",
         "--record", str(record)],
        capture_output=True, text=True, timeout=50, start_new_session=True,
    )  # fmt: skip
    assert result.returncode in (0, 3), result.stderr[-2000:]
    report = link_report(read_run(record, agent_messages=True))
    assert report["network"] == {"hosts": "loopback", "transport": transport, "impair": "none"}
    assert report["cmd_counted"]["arrived"] > 100  # 3 agents at 50 Hz for 1 s
