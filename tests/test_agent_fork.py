"""`swarm up` forks its agents from itself instead of spawning them (tools/launch/agent_fork.py):
each is still a process of its own (pid, session, command line, exit status), the run is
the same to the bit, and nothing is left behind."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import uuid
from pathlib import Path

import pytest

import harness
from lockstep_compare import assert_same_states
from swarm.tools.launch import agent_fork

PAPER = harness.CONFIGS / "paper-fig1.yaml"
TRIANGLE = str(harness.CONFIGS / "triangle.yaml")


def _children(pid: int) -> list[int]:
    found = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                fields = Path(f"/proc/{entry}/stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid:
                found.append(int(entry))
    return found


def _process(pid: int) -> tuple[str, int, int, list[str]]:
    """(name, process group, session, command line) of a live process."""
    stat = Path(f"/proc/{pid}/stat").read_text()
    name = stat[stat.index("(") + 1 : stat.rindex(")")]
    fields = stat.rsplit(")", 1)[1].split()
    argv = Path(f"/proc/{pid}/cmdline").read_bytes().decode().split("\0")
    return name, int(fields[2]), int(fields[3]), argv


def _agents_of(up: harness.Proc, n: int, timeout: float = 60.0) -> dict[int, tuple]:
    """agent id -> (pid, name, process group, session, command line), once all n run."""
    agents: dict[int, tuple] = {}

    def all_there() -> bool:
        for pid in _children(up.pid):
            try:
                name, group, session, argv = _process(pid)
            except OSError:
                continue
            if "agent" in argv and "--id" in argv:
                agents[int(argv[argv.index("--id") + 1])] = (pid, name, group, session, argv)
        return len(agents) == n

    assert harness.wait_for(all_there, timeout), f"agents seen: {sorted(agents)}\n{up.stderr}"
    return agents


def _descriptors(pid: int, from_fd: int = 3) -> set[str]:
    """What a process's descriptors from `from_fd` on refer to (pipe:[inode], socket:[...])."""
    found = set()
    for name in os.listdir(f"/proc/{pid}/fd"):
        if int(name) >= from_fd:
            try:
                found.add(os.readlink(f"/proc/{pid}/fd/{name}"))
            except OSError:
                pass
    return found


def _states(path) -> list[tuple[int, bytes]]:
    from mcap.reader import make_reader

    with open(path, "rb") as handle:
        messages = make_reader(handle).iter_messages(topics=["/state"])
        return [(m.log_time, bytes(m.data)) for _s, _c, m in messages]


def _up(tmp_path: Path, name: str, env=None) -> tuple[harness.Proc, Path, str]:
    record = tmp_path / f"{name}.mcap"
    run = f"fork-{uuid.uuid4().hex[:8]}"
    args = ("up", PAPER, "--lockstep", "--until-converged", "--seed", "5", "--run", run)
    up = harness.swarm(*args, "--record", record, "--json", timeout=150, env=env)
    return up, record, run


@pytest.mark.slow
@pytest.mark.network
@pytest.mark.timeout(400)
def test_forked_agents_are_processes_of_their_own_and_run_as_spawned_ones_to_the_bit(tmp_path):
    up, forked_record, run = _up(tmp_path, "forked")
    agents = _agents_of(up, 10)
    ups = _descriptors(up.pid)  # the bridge's stdout among them
    assert any(target.startswith("pipe:") for target in ups)
    for agent, (pid, name, group, session, argv) in agents.items():
        assert _descriptors(pid) & ups == set()  # it inherited none of them
        assert name == f"swarm agent {agent}"  # forked: a spawned one is named `swarm`
        assert group == session == pid  # its own session, as a spawned agent
        assert run in argv
        assert argv[argv.index("--connect") + 1].startswith("tcp/127.0.0.1:")
    assert up.wait(180) == 0, up.stderr
    verdict = json.loads(up.stdout.strip().splitlines()[-1])
    assert verdict["converged"] and verdict["agents_alive"] == 10
    assert all(row["deaths"] == 0 for row in verdict["per_agent"].values())
    forked = _states(forked_record)
    assert len(forked) > 10
    assert harness.wait_for(lambda: harness.leftovers() == [], 10), harness.leftovers()

    # SWARM_AGENT_START=spawn: the agents are exec'd `swarm agent` processes, as before
    spawned_up, spawned_record, _ = _up(
        tmp_path, "spawned", env=dict(os.environ, SWARM_AGENT_START="spawn")
    )
    names = {name for _pid, name, *_ in _agents_of(spawned_up, 10).values()}
    assert not any(name.startswith("swarm agent") for name in names), names
    assert spawned_up.wait(180) == 0, spawned_up.stderr
    assert_same_states(spawned_record, forked_record, "spawned against forked agents")
    assert harness.wait_for(lambda: harness.leftovers() == [], 10), harness.leftovers()


# A forked agent from a process of one thread, managed as `swarm up` does (tools/processes.py).
MANAGED = """
import json, os, signal, subprocess, sys
from swarm.tools.launch import agent_fork
from swarm.tools.processes import stop_all
agent_fork.import_numpy_single_threaded()
assert agent_fork.warm()
config = sys.argv[1]
swarm = ["swarm"]
bad = ["swarm", "agent", config, "--id", "99"]
waiting = ["swarm", "agent", config, "--id", "1", "--run", "fork-unit",
           "--connect", "tcp/127.0.0.1:9", "--connect-timeout", "60"]
deaf = waiting + ["--misbehave", "ignore-sigterm"]
out = {"usable": agent_fork.usable(waiting, 1)}
out["bad"] = agent_fork.fork_agent(bad, 1).wait(30)
proc = agent_fork.fork_agent(waiting, 1)
out["pgid_is_pid"] = os.getpgid(proc.pid) == proc.pid
try:
    proc.wait(0.3)
    out["still_running"] = False
except subprocess.TimeoutExpired:
    out["still_running"] = proc.poll() is None
stop_all([proc], grace=10)
out["stopped"] = proc.returncode
deaf_proc = agent_fork.fork_agent(deaf, 1)
import time; time.sleep(1.5)  # until it ignores SIGTERM (before that, SIGTERM ends it)
stop_all([deaf_proc], grace=1)
out["killed"] = deaf_proc.returncode
print(json.dumps(out))
"""


@pytest.mark.network
@pytest.mark.slow
def test_a_forked_agent_has_its_exit_status_and_stops_or_is_killed_by_its_group():
    out = subprocess.run(
        [sys.executable, "-c", MANAGED, TRIANGLE],
        capture_output=True,
        text=True,
        timeout=90,
        cwd=harness.ROOT,
        start_new_session=True,
    )
    assert out.returncode == 0, out.stderr
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert result["usable"] is True
    assert result["bad"] == 1  # its own error line, its own exit status
    assert "error: --id 99: formation 'triangle' has agents 1..3" in out.stderr
    assert result["pgid_is_pid"] and result["still_running"]
    assert result["stopped"] == 0  # SIGTERM: it stops cleanly, as a spawned agent does
    assert result["killed"] == -signal.SIGKILL  # one that ignores SIGTERM is killed


def test_an_agent_is_spawned_where_its_command_line_has_no_room(monkeypatch):
    args = ["/a/python", "/a/swarm", "agent", "c.yaml", "--id", "3", "--run", "r"]
    monkeypatch.setattr(agent_fork, "_argv_area", lambda: (4096, 1000))
    assert agent_fork.title(args, 2) == b"\0".join(a.encode() for a in args) + b"\0"
    monkeypatch.setattr(agent_fork, "_argv_area", lambda: (4096, 30))
    assert agent_fork.title(args, 2) == b"swarm\0agent\0--id\x003\0--run\0r\0"
    monkeypatch.setattr(agent_fork, "_argv_area", lambda: (4096, 10))
    assert agent_fork.title(args, 2) is None
    assert not agent_fork.usable(args, 2)


def test_no_fork_when_asked_not_to_or_without_fork(monkeypatch):
    monkeypatch.setenv(agent_fork.ENV, "spawn")
    assert not agent_fork.wanted()
    monkeypatch.delenv(agent_fork.ENV)
    assert agent_fork.wanted() == (hasattr(os, "fork") and sys.platform.startswith("linux"))


@pytest.mark.network
def test_an_unknown_way_to_start_agents_is_one_error_line():
    env = dict(os.environ, **{agent_fork.ENV: "vfork"})
    result = harness.run_swarm("up", TRIANGLE, "--duration", "0.1", env=env, timeout=60)
    assert result.returncode == 1
    assert result.stderr.strip() == "error: SWARM_AGENT_START: 'vfork' is neither fork nor spawn"
