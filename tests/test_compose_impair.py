"""`swarm compose-impair`: the commands it runs in each container's network namespace, and
its bad input; pure, no processes (the real run: docs/containers.md, "Impaired links")."""

from __future__ import annotations

import subprocess

import pytest
from typer.testing import CliRunner

from swarm.tools.cli.main import app
from swarm.tools.launch import container_impair
from swarm.tools.launch.container_impair import apply_commands, delay_line_argv, remove_commands
from swarm.tools.launch.impair_spec import parse

ENTER = ["nsenter", "-t", "42", "-n"]


def test_each_rule_is_made_in_the_containers_namespace_and_undone_in_reverse():
    impairment = parse("delay=30ms jitter=5ms loss=10% rate=1mbit")
    made = apply_commands(impairment, 42, "iptables-legacy")
    assert [argv[:4] for argv, _ in made] == [ENTER] * 3
    tbf, queue, loss = made
    assert tbf[0][4:9] == ["tc", "qdisc", "add", "dev", "eth0"] and "tbf" in tbf[0]
    assert queue == (
        ENTER + ["iptables-legacy", "-w", "-A", "OUTPUT", "-o", "eth0", "-j", "NFQUEUE",
                 "--queue-num", "1", "--queue-bypass"],
        None,
    )  # fmt: skip
    assert loss[0] == ENTER + ["nft", "-f", "-"]
    assert 'iifname "eth0" numgen random mod 10000 < 1000 counter drop' in loss[1]
    assert remove_commands(impairment, 42, "iptables-legacy") == [
        ENTER + ["nft", "delete", "table", "inet", "swarm_impair"],
        ENTER + ["iptables-legacy", "-w", "-D", "OUTPUT", "-o", "eth0", "-j", "NFQUEUE",
                 "--queue-num", "1", "--queue-bypass"],
        ENTER + ["tc", "qdisc", "del", "dev", "eth0", "root"],
    ]  # fmt: skip
    line = delay_line_argv(impairment, 42, "p-agent-1-1", container_impair.Path("/s.json"))
    assert line[:4] == ENTER and line[5:7] == ["-m", "swarm.tools.launch.delay_line"]
    assert line[line.index("--delay-ms") + 1] == "30.0"
    assert line[line.index("--jitter-ms") + 1] == "5.0"


def test_only_what_was_asked_is_made():
    assert apply_commands(parse("loss=5%"), 42, "iptables") == [
        (ENTER + ["nft", "-f", "-"], container_impair.impair_kernel.loss_ruleset(
            parse("loss=5%"), "eth0"))
    ]  # fmt: skip
    assert [argv[4] for argv, _ in apply_commands(parse("delay=1ms"), 42, "iptables")] == [
        "iptables"
    ]


def run(*args: str):
    return CliRunner().invoke(app, ["compose-impair", *args])


def one_line(result, text: str) -> None:
    assert result.exit_code == 1
    assert result.output.strip().splitlines() == [text]


def test_not_root_is_one_line(monkeypatch):
    monkeypatch.setattr(container_impair.os, "geteuid", lambda: 1000)
    one_line(
        run("c1", "--impair", "delay=5ms"),
        "error: compose-impair: needs root (it enters the containers' network namespaces); "
        "run it as root",
    )


def test_no_nsenter_is_one_line(monkeypatch):
    monkeypatch.setattr(container_impair.os, "geteuid", lambda: 0)
    which = container_impair.shutil.which
    monkeypatch.setattr(
        container_impair.shutil, "which", lambda name: None if name == "nsenter" else which(name)
    )
    one_line(run("c1", "--impair", "loss=5%"), "error: compose-impair: needs `nsenter`")


@pytest.fixture
def tools_present(monkeypatch):
    monkeypatch.setattr(container_impair, "missing", lambda impairment: [])


def test_an_unknown_container_is_one_line(monkeypatch, tools_present):
    def inspect(args, **kwargs):  # `docker inspect` of a name docker does not know
        assert args[:2] == ["docker", "inspect"]
        return subprocess.CompletedProcess(args, 1, "", "Error: No such object: nope\n")

    monkeypatch.setattr(container_impair.subprocess, "run", inspect)
    one_line(run("nope", "--impair", "delay=5ms"), "error: compose-impair: nope: no such container")


def test_an_empty_project_a_bad_string_and_no_target_are_one_line(monkeypatch, tools_present):
    monkeypatch.setattr(container_impair, "project_containers", lambda project: [])
    one_line(
        run("-p", "gone", "--impair", "delay=5ms"),
        "error: compose-impair: no running container in project 'gone'",
    )
    one_line(run("c1", "--impair", "delay=5"), "error: --impair: delay=5: a time such as 30ms, "
             "0.5s or 200us")  # fmt: skip
    one_line(
        run("--impair", "delay=5ms"),
        "error: compose-impair: name the containers, or a project with --project",
    )


def test_the_closing_report_says_what_each_line_held_and_what_nftables_dropped():
    impaired = object.__new__(container_impair.ContainerImpairment)  # nothing applied
    impaired.drops = {"p-agent-1-1": 5, "p-bridge-1": None}
    impaired.stats = {
        "p-agent-1-1": {"accepted": 9, "received": 9, "held_ms": {"p50": 10.2, "max": 12.9}},
        "p-bridge-1": None,
    }
    assert impaired.stats_lines() == [
        "loss: nftables dropped 5 arriving at p-agent-1-1, "
        "? at p-bridge-1 (exited: its namespace went with it)",
        "p-agent-1-1: delay line held 9/9 packets, p50 10.2 ms, max 12.9 ms",
        "p-bridge-1: the delay line left no statistics",
    ]
