"""Chaos tests: crashes, stalls, stubborn processes and bad bytes, through real processes.

Every test runs `swarm up` (or pieces of it) on loopback, breaks something on
purpose, and checks the recovery and the invariant it promises. Processes are
found through /proc as children of *our* `swarm up` (never by name) and signalled
by pid; tests/harness.py gives every process a hard timeout and kills every
process group at teardown.

Plant time and wall time are matched through the recording: `/state` carries
plant time as log_time and wall-clock time as publish_time.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
import uuid
from pathlib import Path
from typing import Optional

import pytest
import yaml

import harness
from swarm.runtime.clock import histogram_percentile

ROOT = Path(__file__).resolve().parents[1]
TRIANGLE = ROOT / "configs" / "triangle.yaml"
RATE_HZ = 50  # the triangle config's default control rate

pytestmark = [pytest.mark.chaos, pytest.mark.network, pytest.mark.slow]


# ---- processes ---------------------------------------------------------------------------------


def _children(pid: int) -> list[int]:
    found = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
        except OSError:
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        if ppid == pid:
            found.append(int(entry))
    return found


def _cmdline(pid: int) -> list[str]:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().decode().split("\0")
    except OSError:
        return []


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


class Up:
    """One `swarm up` in the background (through tests/harness.py) with a known run id."""

    def __init__(self, tmp_path: Path, config: Path, *args: str, timeout: float = 50.0):
        self.run = f"chaos-{uuid.uuid4().hex[:8]}"
        self.record = tmp_path / "run.mcap"
        self.config = config
        self.proc = harness.swarm(
            "up",
            config,
            "--run",
            self.run,
            "--record",
            self.record,
            "--json",
            *args,
            timeout=timeout,
        )

    def find(self, role: str, agent: Optional[int] = None, timeout: float = 30.0) -> int:
        """The pid of our bridge or of agent N, once it exists."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for pid in _children(self.proc.pid):
                argv = _cmdline(pid)
                if role not in argv:
                    continue
                if agent is None or argv[argv.index("--id") + 1] == str(agent):
                    return pid
            time.sleep(0.05)
        raise AssertionError(f"no {role} {agent or ''} under swarm up within {timeout} s")

    def endpoint(self) -> str:
        argv = _cmdline(self.find("agent", 1))
        return argv[argv.index("--connect") + 1]

    def wait_started(self, timeout: float = 30.0) -> None:
        """Until the run has started (its recording holds a start event)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.record.exists() and any(
                e["kind"] == "start" for e in read_topic(self.record, "/events")
            ):
                return
            time.sleep(0.1)
        raise AssertionError("the run did not start")

    def wait(self, timeout: float) -> int:
        try:
            return self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:  # what it and its children are stuck on
            report = harness.hang_report([self.proc.pid, *_children(self.proc.pid)])
            raise AssertionError(f"swarm up still running after {timeout} s\n{report}") from None

    @property
    def verdict(self) -> dict:
        return json.loads(self.proc.stdout)

    @property
    def stderr(self) -> str:
        return self.proc.stderr

    def run_processes(self) -> list[int]:
        """Every live process whose command line names this run."""
        mine = []
        for entry in os.listdir("/proc"):
            if entry.isdigit() and self.run in _cmdline(int(entry)) and _alive(int(entry)):
                mine.append(int(entry))
        return mine


# ---- the recording -----------------------------------------------------------------------------


def read_messages(path: Path, topic_prefix: str):
    """(topic, log_time s, publish_time s, decoded) of every message, in file order.

    Reads sequentially, so a file still being written, or cut by a crash, yields
    everything before the cut.
    """
    from mcap.records import Channel, Message
    from mcap.stream_reader import StreamReader

    out, topics = [], {}
    with path.open("rb") as handle:
        try:
            for record in StreamReader(handle, emit_chunks=False).records:
                if isinstance(record, Channel):
                    topics[record.id] = record.topic
                elif isinstance(record, Message) and topics.get(record.channel_id, "").startswith(
                    topic_prefix
                ):
                    out.append(
                        (
                            topics[record.channel_id],
                            record.log_time / 1e9,
                            record.publish_time / 1e9,
                            json.loads(record.data),
                        )
                    )
        except Exception:  # the end of what was written so far
            pass
    return out


def read_topic(path: Path, topic: str) -> list[dict]:
    return [m[3] for m in read_messages(path, topic) if m[0] == topic]


def plant_time_at(path: Path, wall: float) -> float:
    """The plant time of the last /state recorded at or before wall-clock time `wall`."""
    states = [(pub, log) for _topic, log, pub, _ in read_messages(path, "/state")]
    before = [log for pub, log in states if pub <= wall]
    assert before, "no /state recorded before that moment"
    return before[-1]


def statuses(path: Path, agent: int) -> list[tuple[float, dict]]:
    return [
        (log, data) for _t, log, _p, data in read_messages(path, "/status") if data["id"] == agent
    ]


def events(path: Path, kind: str, agent: Optional[int] = None) -> list[dict]:
    """Events of the run itself: agents leaving after the `stop` event are not deaths."""
    found = []
    for event in read_topic(path, "/events"):
        if event["kind"] == "stop":
            break
        if event["kind"] == kind and (agent is None or event.get("agent") == agent):
            found.append(event)
    return found


def write_config(tmp_path: Path, **changes) -> Path:
    config = yaml.safe_load(TRIANGLE.read_text())
    config.update(changes)
    path = tmp_path / "config.yaml"
    path.write_text(yaml.safe_dump(config))
    return path


def commands_in(path: Path, agent: int, since: float, until: float) -> int:
    """How many of agent `agent`'s commands the bridge received in plant times [since, until]."""
    cmds = read_messages(path, f"/agent/{agent}/cmd")
    return sum(since <= log <= until for _t, log, _p, _d in cmds)


def command_rate(path: Path, agent: int, since: float, until: float) -> float:
    return commands_in(path, agent, since, until) / (until - since)


def assert_rate_kept(
    path: Path, agent: int, since: float, until: float, usual: float = RATE_HZ
) -> None:
    """The bridge received agent `agent`'s commands at about RATE_HZ in plant times [since, until]
    (no slower than 0.8 `usual`: a test may pass the run's own rate elsewhere, which a loaded
    machine lowers for reasons of its own)."""
    rate = command_rate(path, agent, since, until)
    assert 0.8 * min(usual, RATE_HZ) <= rate <= 1.2 * RATE_HZ, (
        f"agent {agent}: {rate:.1f} commands/s in [{since:.2f}, {until:.2f}], usually {usual:.1f}"
    )


def tick_lateness(
    path: Path, agent: int, inside: tuple[float, float]
) -> tuple[list[int], list[int]]:
    """Agent `agent`'s ticks per lateness bucket (`runtime.clock.LATENESS_EDGES_US`) inside
    a window of plant time and outside it, from the cumulative histograms of its recorded
    statuses (about one a second, so the window runs from the status at or before its start
    to the one at or before its end). Each tick's lateness is how long after its trigger, the arrival of its
    measurement or a deadline, it started. Ticks before the first status are left out."""
    statuses = [
        (log, s) for _topic, log, _p, s in read_messages(path, "/status") if s["id"] == agent
    ]
    first, last = statuses[0][1], statuses[-1][1]
    start = [s for log, s in statuses if log <= inside[0]][-1:] or [first]
    end = [s for log, s in statuses if log <= inside[1]][-1:] or [first]
    during = [b - a for a, b in zip(start[0]["lateness_hist"], end[0]["lateness_hist"])]
    total = [b - a for a, b in zip(first["lateness_hist"], last["lateness_hist"])]
    return during, [t - d for t, d in zip(total, during)]


# ---- crashes -----------------------------------------------------------------------------------


@pytest.mark.timeout(60)
def test_an_agent_killed_with_sigkill_is_reported_dead_while_the_others_keep_their_rate(tmp_path):
    """Setup: the triangle in wall-clock mode under `swarm up`, 5 s.
    Fault: agent 3 gets SIGKILL about 1.5 s into the run.
    Expected: its death is in /events within 1 s of plant time of the kill; `swarm up` says
    so on stderr and in the verdict (agent 3 not alive, one death).
    Invariant: agents 1 and 2 keep ticking at rate_hz and the bridge misses no control tick
    because of it; the run ends normally with a complete recording."""
    up = Up(tmp_path, TRIANGLE, "--duration", "5")
    victim = up.find("agent", 3)
    up.wait_started()
    time.sleep(1.5)
    killed_at = time.time()
    os.kill(victim, signal.SIGKILL)
    assert up.wait(40) in (0, 3)

    kill_plant = plant_time_at(up.record, killed_at)
    (died,) = events(up.record, "died", 3)
    assert 0 <= died["t"] - kill_plant <= 1.0, (died, kill_plant)
    verdict = up.verdict
    assert verdict["per_agent"]["3"]["alive"] is False and verdict["per_agent"]["3"]["deaths"] == 1
    assert verdict["per_agent"]["1"]["alive"] and verdict["per_agent"]["2"]["alive"]
    assert "agent 3 died" in up.stderr
    for agent in (1, 2):
        assert_rate_kept(up.record, agent, since=kill_plant, until=4.9)
    assert verdict["bridge_overruns"] <= 0.05 * 5 * RATE_HZ
    assert {m.name for m in _metadata(up.record)} >= {"run", "verdict"}


# Agents 1 and 2 start on their edge and agent 3 two lengths above its place, at most V_MAX
# fast: the formation cannot converge before agent 3 has moved for about 2 s of plant time,
# so a kill that comes late on a loaded machine (by less than that) still comes before.
REJOIN_START = {1: [0.0, 0.0], 2: [1.0, 0.0], 3: [0.5, 2.0 + 3**0.5 / 2]}
V_MAX = 1.0


@pytest.mark.timeout(120)
def test_a_killed_agent_restarted_with_the_same_id_rejoins_and_the_formation_converges_again(
    tmp_path,
):
    """Setup: the triangle in wall-clock mode under `swarm up --until-converged` (at most 30 s
    of plant time), agent 3 starting two lengths from its place at v_max = 1.
    Fault: agent 3 gets SIGKILL as soon as the plant starts; once `swarm up` reports it dead,
    a new `swarm agent --id 3` is started by hand on the same run and endpoint.
    Expected: /events shows agent 3 joined, died, joined again; the verdict has it alive with
    two joins and one death, and the formation converges (exit 0) after the rejoin.
    Invariant: the restarted agent's commands are taken although its seq starts from 0 (the
    formation converges only once it has moved agent 3); it exits 0 on SIGTERM after the run.
    Every step waits for the run's own report, so a slow restart makes the run longer, not
    the test fail."""
    config = write_config(tmp_path, v_max=V_MAX, initial={"positions": REJOIN_START})
    up = Up(tmp_path, config, "--until-converged", "--duration", "30", timeout=100)
    victim = up.find("agent", 3)
    endpoint = up.endpoint()
    up.proc.wait_for_line(lambda line: line.startswith("up: plant started"), 60, stream="stderr")
    os.kill(victim, signal.SIGKILL)
    up.proc.wait_for_line(lambda line: "up: agent 3 died" in line, 30, stream="stderr")
    again = harness.swarm(
        "agent", config, "--id", "3", "--run", up.run, "--connect", endpoint, timeout=100
    )
    code = up.wait(90)
    assert again.stop(grace=10) == 0  # the restarted agent exits cleanly on SIGTERM

    kinds = [e["kind"] for e in events(up.record, "joined", 3) + events(up.record, "died", 3)]
    assert sorted(kinds) == ["died", "joined", "joined"]
    (first_join, rejoin), (death,) = events(up.record, "joined", 3), events(up.record, "died", 3)
    assert first_join["t"] < death["t"] < rejoin["t"]
    verdict = up.verdict
    row = verdict["per_agent"]["3"]
    assert (row["alive"], row["joins"], row["deaths"]) == (True, 2, 1)
    assert code == 0 and verdict["converged"] and verdict["stopped_by"] == "converged", verdict
    assert verdict["convergence_time"] > rejoin["t"]


@pytest.mark.timeout(60)
def test_an_agent_stopped_past_stale_after_is_held_by_the_watchdog_and_recovers_after_sigcont(
    tmp_path,
):
    """Setup: the triangle in wall-clock mode under `swarm up`, 6 s.
    Fault: agent 3 gets SIGSTOP about 0.5 s in for 1.2 s (past stale_after = 0.2 s and
    cmd_timeout = 0.5 s), then SIGCONT.
    Expected: while it is stopped the bridge's watchdog zeroes its command, so agent 3 holds
    still in /state; agents 1 and 2, which do not depend on it, go on at their rate; after
    SIGCONT agent 3 counts the missed deadlines as overruns (it does not burst) and the
    formation converges (exit 0).
    Invariant: a stalled process is not declared dead (its session outlives the stall)."""
    up = Up(tmp_path, TRIANGLE, "--duration", "6")
    victim = up.find("agent", 3)
    up.wait_started()
    time.sleep(0.5)
    stopped_at = time.time()
    os.kill(victim, signal.SIGSTOP)
    time.sleep(1.2)
    os.kill(victim, signal.SIGCONT)
    resumed_at = time.time()
    code = up.wait(40)

    t_stop, t_cont = plant_time_at(up.record, stopped_at), plant_time_at(up.record, resumed_at)
    assert t_cont - t_stop > 1.0
    held = [
        s["positions"]["3"]
        for s in read_topic(up.record, "/state")
        if t_stop + 0.6 <= s["t"] <= t_cont - 0.1
    ]
    assert len(held) >= 10 and all(p == held[0] for p in held), "agent 3 moved while it was stopped"
    assert events(up.record, "died") == []
    for agent in (1, 2):
        assert_rate_kept(up.record, agent, since=t_stop, until=t_cont)
    verdict = up.verdict
    assert verdict["per_agent"]["3"]["watchdog"] >= 1
    missed = 1.2 * RATE_HZ
    assert 0.7 * missed <= verdict["per_agent"]["3"]["overruns"] <= 1.5 * missed
    assert code == 0 and verdict["converged"], verdict


@pytest.mark.timeout(60)
def test_a_bridge_killed_with_sigkill_leaves_a_recording_that_analyze_reads_up_to_the_cut(tmp_path):
    """Setup: the triangle in wall-clock mode under `swarm up`, 20 s.
    Fault: the bridge gets SIGKILL about 2.5 s into the run.
    Expected: `swarm up` exits 1 with one error line and takes every agent down with it;
    `swarm analyze` reads the recording up to the cut, says it is incomplete (a warning line
    and `truncated` in its JSON), and gives the verdict of what it read, without a traceback.
    Invariant: at most the last second (the flush interval) before the kill is lost."""
    up = Up(tmp_path, TRIANGLE, "--duration", "20")
    bridge = up.find("bridge")
    up.wait_started()
    time.sleep(2.5)
    killed_at = time.time()
    kill_plant = plant_time_at(up.record, killed_at)
    os.kill(bridge, signal.SIGKILL)
    assert up.wait(20) == 1
    lines = up.stderr.strip().splitlines()
    assert lines[-1].startswith("error: "), lines[-3:]
    deadline = time.monotonic() + 10
    while up.run_processes() and time.monotonic() < deadline:
        time.sleep(0.1)
    assert up.run_processes() == [], "processes of the run outlived swarm up"

    result = harness.run_swarm("analyze", up.record, "--json", timeout=30)
    assert "Traceback" not in result.stderr and result.returncode in (0, 3), result.stderr
    assert "incomplete recording" in result.stderr
    report = json.loads(result.stdout)
    assert report["truncated"] is True
    assert report["duration"] >= kill_plant - 1.0 - 0.1


# ---- stubborn agents ---------------------------------------------------------------------------


@pytest.mark.timeout(60)
def test_an_agent_that_ignores_sigterm_is_killed_after_the_grace_period_and_the_recording_is_complete(
    tmp_path,
):
    """Setup: the triangle in wall-clock mode under `swarm up`, 2 s; agent 3 runs with the
    hidden `--misbehave ignore-sigterm`.
    Fault: at the end `swarm up` sends SIGTERM, which agent 3 ignores.
    Expected: `swarm up` SIGKILLs it after its grace period and finishes with the normal
    exit status; nothing of the run is left behind.
    Invariant: the recording is complete: summary section, `run` and `verdict` metadata."""
    up = Up(tmp_path, TRIANGLE, "--duration", "2", "--misbehave", "3:ignore-sigterm")
    stubborn = up.find("agent", 3)
    code = up.wait(40)
    assert code in (0, 3)
    assert not _alive(stubborn)
    assert up.run_processes() == []
    assert {m.name for m in _metadata(up.record)} >= {"run", "verdict"}
    from mcap.reader import make_reader

    with up.record.open("rb") as handle:
        summary = make_reader(handle).get_summary()
    assert summary is not None and summary.statistics.message_count > 0


@pytest.mark.timeout(60)
def test_a_hung_agent_in_lockstep_is_declared_dead_and_the_others_run_on(tmp_path):
    """Setup: the triangle in lockstep mode under `swarm up`, 2 s of plant time; agent 3 runs
    with `--misbehave hang` (holds its liveliness token, never answers, ignores SIGTERM).
    Fault: agent 3 never answers a tick.
    Expected: the bridge declares it dead ("no answer") after its lockstep timeout, the run
    goes on to the end with agents 1 and 2, and `swarm up` kills the hung process.
    Invariant: virtual time advances for the live agents; the recording is complete."""
    up = Up(tmp_path, TRIANGLE, "--lockstep", "--duration", "2", "--misbehave", "3:hang")
    hung = up.find("agent", 3)
    code = up.wait(45)
    assert code in (0, 3)
    (died,) = events(up.record, "died", 3)
    assert died["reason"] == "no answer"
    verdict = up.verdict
    assert verdict["duration"] == pytest.approx(2.0) and verdict["per_agent"]["3"]["alive"] is False
    assert verdict["per_agent"]["1"]["alive"] and verdict["per_agent"]["2"]["alive"]
    assert not _alive(hung) and up.run_processes() == []
    assert {m.name for m in _metadata(up.record)} >= {"run", "verdict"}


def _metadata(path: Path):
    from mcap.reader import make_reader

    with path.open("rb") as handle:
        return list(make_reader(handle).iter_metadata())


# ---- bad bytes ---------------------------------------------------------------------------------


def junk_payloads(kind: str, agent: int) -> list[bytes]:
    """Every way a message on a `kind` key can be wrong; none of them may decode."""
    import random

    noise = random.Random(agent)
    valid = {
        "sense": '{"v":%s,"seq":7,"t":0.5,"rel":{"1":[%s,0.0],"2":[0.5,0.5]}}',
        "cmd": '{"v":%s,"seq":7,"t":0.5,"u":[%s,0.0],"sense_seq":6}',
        "status": (
            '{"v":%s,"id":'
            + str(agent)
            + ',"t":0.5,"mode":"wall","ticks":%s,"overruns":0,"late_ticks":0,'
            '"max_lateness_us":0.0,"stale_ticks":0,"waiting_ticks":0,"malformed":0,"received":0,'
            '"sent":0,"final":false}'
        ),
        "tick": '{"v":%s,"tick":7,"t":%s}',
    }[kind]
    payloads = [
        noise.randbytes(64),  # random bytes
        b"\xff\xfe\x00garbage",  # not UTF-8
        b"",  # empty
        b'{"hello": "world"}',  # wrong schema
        b"[" * 10_000,  # deeply nested
        (valid % ("1", "NaN")).encode(),  # NaN
        (valid % ("1", "Infinity")).encode(),  # inf
        (valid % ("1", "1e300")).encode(),  # huge
        (valid % ("2", "0.1")).encode(),  # wrong schema version
    ]
    if kind == "status":  # well formed, but claims to be another agent
        payloads.append(
            (valid.replace(f'"id":{agent}', f'"id":{agent % 3 + 1}') % ("1", "5")).encode()
        )
    return payloads


@pytest.mark.timeout(60)
def test_malformed_payloads_on_every_key_are_dropped_and_counted_and_nobody_dies(tmp_path):
    """Setup: the triangle in wall-clock mode under `swarm up`, 5 s.
    Fault: for about 2 s a stranger on the same zenoh network publishes, 10 times a second,
    random bytes, wrong schemas, NaN, inf, huge values and a wrong schema version on every
    agent's sense, cmd and status key and on the clock and state keys, the same on keys of
    agents that do not exist (ids 99 and 0), and declares liveliness tokens for unknown ids.
    Expected: every bad cmd and status is counted exactly by the bridge, every message from an
    unknown id is counted as foreign, the agents count the bad measurements they saw, and the
    run ends normally with the formation converged.
    Invariant: no process dies, every agent's commands keep arriving at rate_hz while the
    junk flows (at least 0.8 of its rate in the rest of the run), with no more overruns
    than a loaded machine explains, and each agent's tick
    lateness (p90) while the junk flows stays within twice its usual p90 in the same run plus
    a quarter period."""
    import zenoh

    from swarm.runtime.keys import Keys
    from swarm.runtime.run_config import TransportConfig
    from swarm.runtime.session import open_session, zenoh_config

    up = Up(tmp_path, TRIANGLE, "--duration", "5")
    endpoint = up.endpoint()
    keys = Keys(up.run)
    up.wait_started()
    session = open_session(zenoh_config(TransportConfig(), "agent", connect=[endpoint]))
    sent = {(agent, kind): 0 for agent in (1, 2, 3) for kind in ("cmd", "status")}
    foreign = 0
    try:
        tokens = [session.liveliness().declare_token(keys.alive(who)) for who in ("99", "0x", "0")]
        foreign += 2 * len(tokens)  # each seen twice by the bridge: declared, then undeclared
        block = dict(congestion_control=zenoh.CongestionControl.BLOCK)
        targets = [(keys.sense(a), "sense", a) for a in (1, 2, 3)]
        targets += [
            (getattr(keys, kind)(a), kind, a) for a in (1, 2, 3) for kind in ("cmd", "status")
        ]
        targets += [
            (getattr(keys, kind)(a), kind, a)
            for a in (99, 0)
            for kind in ("sense", "cmd", "status")
        ]
        targets += [(keys.clock, "tick", 1), (keys.state, "tick", 1)]
        publishers = [
            (session.declare_publisher(key, **block), kind, a) for key, kind, a in targets
        ]
        junk_from = time.time()
        for _round in range(20):
            for publisher, kind, agent in publishers:
                for payload in junk_payloads(kind, agent):
                    publisher.put(payload)
                    if kind in ("cmd", "status") and agent in (1, 2, 3):
                        sent[(agent, kind)] += 1
                    elif kind in ("sense", "cmd", "status") and agent in (99, 0):
                        foreign += (
                            1 if kind != "sense" else 0
                        )  # the bridge does not listen to sense
            time.sleep(0.1)
        junk_until = time.time()
        for token in tokens:
            token.undeclare()
        for publisher, _kind, _agent in publishers:
            publisher.undeclare()
    finally:
        session.close()
    code = up.wait(40)

    verdict = up.verdict
    assert code == 0 and verdict["converged"], verdict
    assert events(up.record, "died") == [] and verdict["agents_alive"] == 3
    final = {s["id"]: s for s in read_topic(up.record, "/status") if s["final"]}
    assert set(final) == {1, 2, 3}, "every agent lived to publish its final status"
    for agent in (1, 2, 3):
        row = verdict["per_agent"][str(agent)]
        seen_by_agent = final[agent]["malformed"]
        assert 1 <= seen_by_agent <= 20 * len(junk_payloads("sense", agent))
        assert row["malformed"] == sent[(agent, "cmd")] + sent[(agent, "status")] + seen_by_agent
        assert final[agent]["overruns"] <= 0.05 * final[agent]["ticks"]
        t0, t1 = plant_time_at(up.record, junk_from), plant_time_at(up.record, junk_until)
        # its rate in the rest of the run, before and after the junk
        end = verdict["duration"]
        rest = commands_in(up.record, agent, 0.0, t0) + commands_in(up.record, agent, t1, end)
        usual = rest / (t0 + end - t1) if t0 + end - t1 >= 1.0 else RATE_HZ
        assert_rate_kept(up.record, agent, since=t0, until=t1, usual=usual)
        during, usual = tick_lateness(up.record, agent, (t0, t1))
        assert sum(during) >= RATE_HZ / 2 and sum(usual) >= RATE_HZ, (sum(during), sum(usual))
        # The usual spread is this run's own, outside the junk window (a loaded machine moves both).
        during_p90, usual_p90 = histogram_percentile(during, 90), histogram_percentile(usual, 90)
        print(
            f"agent {agent}: tick lateness p90 <= {during_p90:.0f} us with junk, <= {usual_p90:.0f} us without"
        )
        assert during_p90 <= 2 * usual_p90 + 0.25e6 / RATE_HZ, (agent, during_p90, usual_p90)
    assert verdict["foreign_messages"] == foreign
    assert verdict["bridge_overruns"] <= 0.05 * 5 * RATE_HZ
