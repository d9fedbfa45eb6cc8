"""Missions and bodies in real runs: `swarm up` over zenoh on loopback, read back from MCAP."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest
import yaml
from test_chaos import Up, read_topic

import harness

pytestmark = [pytest.mark.network, pytest.mark.slow]

TRIANGLE = {
    "name": "triangle",
    "d": 1.0,
    "K": 20.0,
    "triangles": [[1, 2, 3]],
    "initial": {"positions": {1: [0.0, 0.0], 2: [1.2, 0.1], 3: [0.4, 1.0]}},
}


def _config(tmp_path, **changes):
    path = tmp_path / "config.yaml"
    path.write_text(yaml.safe_dump({**TRIANGLE, **changes}))
    return path


def test_an_outsiders_command_of_1e9_m_s_is_clipped_to_the_plants_speed_limit(tmp_path):
    """Setup: the triangle in wall-clock mode, `plant: {v_max: 1}`. Fault: after the start an
    outsider puts `u = [1e9, 0]` (seq 1e9, newer than any agent's) on agent 2's cmd key.
    Expected: the plant holds it (recorded on /agent/2/cmd), clips it, and counts clipped
    steps for agent 2; no agent moves faster than 1 m/s between two /state samples, and
    the run ends with a bounded edge error (issue 24 saw 7e8 times d without a limit)."""
    from swarm.runtime.keys import Keys
    from swarm.runtime.messages import encode_cmd
    from swarm.runtime.run_config import TransportConfig
    from swarm.runtime.session import open_session, zenoh_config

    up = Up(tmp_path, _config(tmp_path, plant={"v_max": 1.0}), "--duration", "4")
    endpoint = up.endpoint()
    up.wait_started()
    session = open_session(zenoh_config(TransportConfig(), "agent", connect=[endpoint]))
    try:
        publisher = session.declare_publisher(Keys(up.run).cmd(2))
        for i in range(5):
            publisher.put(encode_cmd(10**9 + i, 0.0, 1e9, 0.0, None))
            time.sleep(0.05)
        publisher.undeclare()
    finally:
        session.close()
    assert up.wait(40) in (0, 3), up.stderr
    verdict = up.verdict
    huge = [m for m in read_topic(up.record, "/agent/2/cmd") if m["u"][0] == 1e9]
    assert huge and any(m.get("delivered_at") is not None for m in huge)
    assert verdict["per_agent"]["2"]["clipped_steps"] >= 1
    states = read_topic(up.record, "/state")
    times = np.array([s["t"] for s in states])
    positions = np.array([[s["positions"][str(a)] for a in (1, 2, 3)] for s in states])
    speeds = np.linalg.norm(np.diff(positions, axis=0), axis=-1) / np.diff(times)[:, None]
    assert speeds.max() <= 1.0 + 1e-6
    assert verdict["final_max_edge_error"] < 2.0


def _lockstep(tmp_path, config, *args, timeout=90):
    record = tmp_path / "run.mcap"
    result = harness.run_swarm(
        "up", config, "--lockstep", "--json", "--record", record, *args, timeout=timeout
    )
    return result, record


def test_a_lockstep_run_whose_agents_pass_through_each_other_exits_3_collided(tmp_path):
    """Agent 3 starts on the far side of the edge (1, 2), so the paper's law drags it across
    towards its counter-clockwise place, past agent 1 and 2's bodies of radius 0.3.
    Expected: the verdict's bodies block names the collision, exit 3 with reason collided,
    and `swarm analyze` recomputes the same block from the recording."""
    config = _config(
        tmp_path,
        initial={"positions": {1: [0.0, 0.0], 2: [1.0, 0.0], 3: [0.5, -0.9]}},
        body={"radius": 0.3, "margin": 0.1},
    )
    result, record = _lockstep(tmp_path, config, "--duration", "4")
    assert result.returncode == 3, result.stderr
    verdict = json.loads(result.stdout)
    bodies = verdict["bodies"]
    assert verdict["converged"] is False and verdict["reason"] == "collided"
    assert bodies["collisions"]["count"] >= 1 and bodies["collisions"]["first_t"] is not None
    assert bodies["min_separation"]["gap"] < 0
    assert bodies["time_within_margin"] > 0
    analyzed = harness.run_swarm("analyze", record, "--json", timeout=60)
    assert analyzed.returncode == 3
    report = json.loads(analyzed.stdout)
    assert report["bodies"] == bodies and report["matches_recorded_verdict"] is True


@pytest.mark.timeout(200)
@pytest.mark.parametrize(
    "leader, faults",
    [
        (
            {
                "start": 0.3,
                "waypoints": [{"to": [0.5, 0.2], "speed": 0.4}, {"to": [0.5, 1.0], "speed": 0.6}],
            },
            "delay_jitter",
        ),
        ({"circle": {"centre": [0.0, 1.0], "speed": 0.5}}, "none"),
        ({"velocity": [0.3, -0.1], "duration": 1.0, "start": 0.5}, "iid_loss"),
    ],
)
def test_a_lockstep_run_with_a_moving_leader_equals_the_twin_bit_for_bit(tmp_path, leader, faults):
    """The root agent on each kind of trajectory (under link faults for two of them): the
    recorded /state equals the twin's, bit for bit, and the recorded verdict's leader phases
    are the twin's."""
    from test_twin import FAULTS, _lockstep_case, first_difference
    from test_twin import TRIANGLE as SHIPPED

    run, twin = _lockstep_case(tmp_path, SHIPPED, FAULTS[faults], 3, 2.0, leader=leader)
    problem = first_difference(run.times, run.positions, twin.positions(0))
    assert problem is None, problem
    start = run.positions[0, 0]
    assert np.hypot(*(run.positions[-1, 0] - start)) > 0.3  # the leader did move
    assert run.verdict["leader"] == twin.verdict(0)["leader"]


@pytest.mark.timeout(200)
def test_a_lockstep_run_with_gusts_equals_the_twin_and_records_each_event(tmp_path):
    """Two gusts (one on agent 3, one on every agent, the second under a moving leader and
    link delays), a fault window (loss and more delay on agent 2's commands), a sensor
    failure (agent 3 loses its link to 1) and a waypoint change: /state equals the twin's bit
    for bit, /events holds each event's start and end at its plant times, and the verdict's
    events are the twin's."""
    from test_twin import FAULTS, _lockstep_case, first_difference
    from test_twin import TRIANGLE as SHIPPED

    scenario = [
        {"kind": "gust", "at": 0.4, "duration": 0.3, "velocity": [0.6, 0.0], "agents": [3]},
        {"kind": "gust", "at": 1.2, "duration": 0.25, "velocity": [0.0, -0.5]},
        {
            "kind": "fault",
            "at": 0.2,
            "duration": 0.5,
            "link": {"agent": 2, "direction": "cmd", "loss": {"p": 0.5}, "delay": {"ms": 60}},
        },
        {"kind": "sensor", "at": 0.8, "duration": 0.3, "agent": 3, "parents": [1]},
        {"kind": "waypoint", "at": 1.5, "waypoints": [{"to": [0.0, 1.0], "speed": 0.5}]},
    ]
    leader = {"velocity": [0.1, 0.0], "start": 1.0}
    run, twin = _lockstep_case(
        tmp_path, SHIPPED, FAULTS["delay_jitter"], 2, 2.0, scenario=scenario, leader=leader
    )
    problem = first_difference(run.times, run.positions, twin.positions(0))
    assert problem is None, problem
    events = [e for e in read_topic(tmp_path / "run.mcap", "/events") if "index" in e]
    assert [(e["kind"], e["index"], e["t"]) for e in events] == [
        ("fault_start", 2, 0.2),
        ("gust_start", 0, 0.4),
        ("gust_end", 0, 0.7),
        ("fault_end", 2, 0.7),
        ("blind_start", 3, 0.8),
        ("blind_end", 3, 1.1),
        ("gust_start", 1, 1.2),
        ("gust_end", 1, 1.45),
        ("waypoint", 4, 1.5),
    ]
    assert events[4]["agent"] == 3 and events[4]["parents"] == [1]
    faults = read_topic(tmp_path / "run.mcap", "/faults")
    lost = [f for f in faults if f["kind"] == "drop" and f["direction"] == "cmd"]
    assert lost and all(f["agent"] == 2 and 0.2 <= f["t"] < 0.7 for f in lost)
    assert run.verdict["events"] == twin.verdict(0)["events"]
    assert run.verdict["events"][0]["peak_error"] > 0.05


@pytest.mark.timeout(200)
def test_process_events_act_on_real_processes_and_a_lockstep_run_repeats_itself(tmp_path):
    """Agent 3 is added at t = 0.2 (its process started only then), agent 2 is stopped for
    0.3 s (SIGSTOP, then SIGCONT), agent 3 reboots at t = 1 (SIGKILL, a new process 0.4 s
    later) and agent 2 is killed at t = 1.8. Run twice with one seed: /state is the same bit
    for bit, /events has each process event at its plant time, the killed processes exited
    by SIGKILL, and the verdict reports each event with its peak error."""
    scenario = [
        {"kind": "add", "at": 0.2, "agent": 3},
        {"kind": "stop", "at": 0.6, "duration": 0.3, "agent": 2},
        {"kind": "restart", "at": 1.0, "duration": 0.4, "agent": 3},
        {"kind": "kill", "at": 1.8, "agent": 2},
    ]
    config = _config(tmp_path, scenario=scenario)
    runs = []
    for k in range(2):
        record = tmp_path / f"run{k}.mcap"
        result = harness.run_swarm(
            "up",
            config,
            "--lockstep",
            "--duration",
            "2.2",
            "--json",
            "--record",
            record,
            timeout=90,
        )
        assert result.returncode in (0, 3), result.stderr[-2000:]
        runs.append((result, record))
    states = [read_topic(record, "/state") for _, record in runs]
    assert states[0] == states[1]
    events = [
        (e["kind"], e["index"], e["t"], e["agent"])
        for e in read_topic(runs[0][1], "/events")
        if "index" in e
    ]
    assert events == [
        ("agent_start", 0, 0.2, 3),
        ("agent_stop", 1, 0.6, 2),
        ("agent_continue", 1, 0.9, 2),
        ("agent_kill", 2, 1.0, 3),
        ("agent_start", 2, 1.4, 3),
        ("agent_kill", 3, 1.8, 2),
    ]
    stderr = runs[0][0].stderr
    for line in ("SIGKILL agent 3 at t = 1.00 s", "SIGKILL agent 2 at t = 1.80 s"):
        assert f"{line} (its process exited with status -9)" in stderr, stderr[-2000:]
    assert "SIGSTOP agent 2 at t = 0.60 s" in stderr and "new process for agent 3" in stderr
    verdict = json.loads(runs[0][0].stdout)
    assert [(e["kind"], e["agent"]) for e in verdict["events"]] == [
        ("add", 3),
        ("stop", 2),
        ("restart", 3),
        ("kill", 2),
    ]
    assert all(e["peak_error"] > 0 for e in verdict["events"])
    assert verdict["per_agent"]["2"]["alive"] is False
    assert verdict["per_agent"]["3"]["alive"] is True
    # agent 3 holds still until it is added (its first command answers a tick after 0.2)
    before = [s["positions"]["3"] for s in states[0] if s["t"] <= 0.2]
    assert len(before) > 5 and all(p == before[0] for p in before)
