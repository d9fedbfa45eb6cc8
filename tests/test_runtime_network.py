"""The networked runtime through real processes on loopback: `swarm up` starts the bridge
and one `swarm agent` process per agent, talking only through zenoh."""

from __future__ import annotations

import json
import signal
import time

import numpy as np
import pytest

import harness
from harness import CONFIGS
from lockstep_compare import anomalies, assert_same_states

pytestmark = pytest.mark.network

TRIANGLE = CONFIGS / "triangle.yaml"
PAPER = CONFIGS / "paper-fig1.yaml"
SAME_VERDICT = (
    "converged",
    "convergence_time",
    "final_max_edge_error",
    "flipped_cliques",
    "flips",
    "duration",
)


def up(*args, timeout: float = 90.0):
    """`swarm up ... --json`: (exit status, verdict or None, stderr)."""
    result = harness.run_swarm("up", *map(str, args), "--json", timeout=timeout)
    verdict = json.loads(result.stdout.strip().splitlines()[-1]) if result.stdout.strip() else None
    return result.returncode, verdict, result.stderr


def messages(path, topic_prefix: str):
    """(topic, log_time ns, decoded JSON) of every message on topics starting with the prefix."""
    from mcap.reader import make_reader

    with open(path, "rb") as handle:
        for _schema, channel, message in make_reader(handle).iter_messages():
            if channel.topic.startswith(topic_prefix):
                yield channel.topic, message.log_time, json.loads(message.data)


@pytest.fixture(scope="module")
def lockstep_paper(tmp_path_factory):
    """The paper's formation in lockstep until converged, recorded twice with one seed."""
    folder = tmp_path_factory.mktemp("lockstep")
    runs = []
    for name in ("a", "b"):
        path = folder / f"{name}.mcap"
        code, verdict, stderr = up(
            PAPER, "--lockstep", "--until-converged", "--seed", "5", "--record", path
        )
        runs.append((code, verdict, stderr, path))
    return runs


@pytest.mark.timeout(120)
def test_the_paper_formation_converges_in_lockstep_with_every_agent_answering_every_tick(
    lockstep_paper,
):
    code, verdict, stderr, _ = lockstep_paper[0]
    assert code == 0, stderr
    assert (
        verdict["converged"]
        and verdict["mode"] == "lockstep"
        and verdict["stopped_by"] == "converged"
    )
    assert verdict["final_max_edge_error"] <= 0.01 and verdict["flipped_cliques"] == []
    ticks = round(verdict["duration"] * 50) + 1
    for agent, row in verdict["per_agent"].items():
        assert row["alive"] and row["deaths"] == 0, agent
        assert row["delivered"] == row["sense_delivered"] == ticks - 1, (
            agent
        )  # none at the final tick
        assert row["dropped"] == row["malformed"] == row["stale_ticks"] == 0, agent
    # and in both runs every answer was computed from its own tick's measurement, no agent
    # died or joined late, none spent a tick without a fresh measurement
    for _code, _verdict, _stderr, path in lockstep_paper:
        assert anomalies(path) == [], path.name


@pytest.mark.timeout(120)
def test_two_lockstep_runs_with_one_seed_record_bit_identical_states(lockstep_paper):
    (_, first, _, path_a), (_, second, _, path_b) = lockstep_paper
    states = assert_same_states(path_a, path_b, "two runs of seed 5")
    assert len(states) > 100
    assert {k: first[k] for k in SAME_VERDICT} == {k: second[k] for k in SAME_VERDICT}
    assert first["run"] != second["run"]  # two separate runs, separate keys


@pytest.mark.timeout(120)
def test_agents_see_only_turned_frames_yet_the_formation_converges(lockstep_paper):
    _, verdict, _, path = lockstep_paper[0]
    states = {
        t: np.array([msg["positions"][str(a)] for a in range(1, 11)])
        for _, t, msg in messages(path, "/state")
    }
    checked = 0
    angles = {}
    for topic, t, sense in messages(path, "/agent/"):
        if not topic.endswith("/sense") or t not in states:
            continue
        agent = int(topic.split("/")[2])
        p = states[t]
        for nb, (dx, dy) in sense["rel"].items():
            world = p[int(nb) - 1] - p[agent - 1]
            assert np.hypot(dx, dy) == pytest.approx(np.linalg.norm(world), rel=1e-9)
            turn = np.arctan2(dy, dx) - np.arctan2(world[1], world[0])
            angles.setdefault(agent, set()).add(round(float(np.mod(turn, 2 * np.pi)), 6))
            checked += 1
    assert checked > 1000
    for agent, seen in angles.items():
        assert len(seen) == 1, agent  # one fixed rotation per agent ...
        assert (
            min(abs(a) for a in seen) > 1e-3 and min(abs(a - 2 * np.pi) for a in seen) > 1e-3
        )  # ... not identity
    assert len({next(iter(s)) for s in angles.values()}) == len(angles)  # and each agent its own
    assert verdict["converged"]


@pytest.mark.timeout(180)
def test_analyze_on_the_recording_reproduces_the_whole_verdict_and_each_message_its_schema(
    lockstep_paper, tmp_path
):
    import jsonschema
    from mcap.reader import make_reader

    from swarm.tools.recording.reader import read_run

    _, verdict, _, recording = lockstep_paper[0]
    analyzed = harness.run_swarm("analyze", "--json", recording, timeout=60)
    assert analyzed.returncode == 0, analyzed.stderr
    report = json.loads(analyzed.stdout)
    recomputed = {
        k: v
        for k, v in report.items()
        if k
        not in (
            "file",
            "run",
            "truncated",
            "truncation",
            "matches_recorded_verdict",
            "differences_from_recorded",
        )
    }
    assert recomputed == {k: verdict[k] for k in recomputed}  # exactly, floats included
    assert report["truncated"] is False and report["matches_recorded_verdict"] is True
    assert report["differences_from_recorded"] == []
    assert report["run"] == verdict["run"]

    run = read_run(recording, agent_messages=True)
    # the whole verdict, per-agent counts included; `interrupted` is added by `swarm up`
    # itself after the bridge has closed the recording
    assert run.verdict == {k: v for k, v in verdict.items() if k != "interrupted"}
    assert run.info["mode"] == "lockstep" and run.config.name == "paper-fig1"
    assert run.positions.shape == (verdict["samples"], 10, 2)
    assert np.all(np.diff(run.times) > 0)
    assert run.message_counts["/scene"] > 0 and "/faults" not in run.message_counts  # no faults
    # every message the bridge handled is recorded
    for agent, counts in verdict["per_agent"].items():
        assert len(run.cmd[int(agent)]) == counts["delivered"] + counts["dropped"] > 0
        assert len(run.sense[int(agent)]) == counts["sense_delivered"] + counts["sense_dropped"] > 0
    joined = {e["agent"] for e in run.events if e["kind"] == "joined"}
    assert joined == set(range(1, 11))

    # what the bridge records matches the JSON Schema each channel declares (first 40 per topic)
    with open(recording, "rb") as handle:
        reader = make_reader(handle)
        summary = reader.get_summary()
        validators = {}
        for c in summary.channels.values():  # each schema checked once, then used for each message
            schema = json.loads(summary.schemas[c.schema_id].data)
            kind = jsonschema.validators.validator_for(schema)
            kind.check_schema(schema)
            validators[c.id] = kind(schema)
        checked: dict[str, int] = {}
        for _, channel, message in reader.iter_messages():
            if checked.get(channel.topic, 0) < 40:
                validators[channel.id].validate(json.loads(message.data))
                checked[channel.topic] = checked.get(channel.topic, 0) + 1
    topics = {"/state", "/scene", "/status", "/events", "/agent/10/sense", "/agent/10/cmd"}
    assert topics <= set(checked)

    plotted = harness.run_swarm("plot", recording, "-o", tmp_path / "paper.png", timeout=60)
    assert plotted.returncode == 0, plotted.stderr
    assert (tmp_path / "paper.png").read_bytes()[:4] == b"\x89PNG"


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_the_triangle_converges_in_lockstep():
    code, verdict, stderr = up(TRIANGLE, "--lockstep", "--until-converged")
    assert code == 0 and verdict["converged"], stderr
    assert verdict["agents_alive"] == 3


def saturated_paper(folder) -> str:
    """The paper's formation with v_max = 5. Unsaturated, its agents start at up to ~170 m/s,
    and a loaded machine stalling one process for 0.1 s (which a wall-clock run cannot
    rule out) then throws it metres off and the quartic law blows up; lockstep runs
    cannot stall and keep the paper's unsaturated law."""
    import yaml

    data = yaml.safe_load(PAPER.read_text())
    data["v_max"] = 5.0
    path = folder / "paper-fig1-vmax5.yaml"
    path.write_text(yaml.safe_dump(data))
    return str(path)


@pytest.mark.slow
@pytest.mark.timeout(120)
@pytest.mark.parametrize("which", ["triangle", "paper"])
def test_the_formation_converges_in_wall_clock_mode(which, tmp_path):
    config = TRIANGLE if which == "triangle" else saturated_paper(tmp_path)
    code, verdict, stderr = up(config, "--until-converged", "--duration", "30")
    assert code == 0, stderr
    assert (
        verdict["converged"] and verdict["mode"] == "wall" and verdict["stopped_by"] == "converged"
    )
    for agent, row in verdict["per_agent"].items():
        assert row["alive"] and row["sent"] > 0 and row["delivered"] > 0, agent
        assert row["malformed"] == 0, agent


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_sigterm_to_swarm_up_leaves_a_complete_recording_and_no_process(tmp_path, no_leftovers):
    from mcap.reader import make_reader

    path = tmp_path / "cut.mcap"
    run = harness.swarm("up", TRIANGLE, "--duration", "60", "--record", path, timeout=90)
    run.wait_for_line(
        lambda line: "t =" in line and "agents alive 3/3" in line, timeout=40, stream="stderr"
    )
    time.sleep(1.0)
    run.signal_leader(signal.SIGTERM)  # as `kill <pid>` would
    code = run.wait(timeout=30)
    assert code in (0, 3), run.stderr
    assert no_leftovers() == []
    with open(path, "rb") as handle:
        reader = make_reader(handle)
        summary = reader.get_summary()
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    assert summary is not None and summary.statistics.message_count > 0
    verdict = json.loads(metadata["verdict"]["verdict"])
    assert verdict["stopped_by"] == "signal" and 0 < verdict["duration"] < 60
    kinds = [event["kind"] for _, _, event in messages(path, "/events")]
    assert kinds[-1] == "stop" and kinds.count("joined") == 3


@pytest.mark.slow
@pytest.mark.timeout(60)
def test_an_agent_exits_within_a_second_of_sigterm_and_closes_its_session():
    bridge = harness.swarm(
        "bridge", TRIANGLE, "--jsonl", "--run", "exit-test", "--duration", "30", timeout=60
    )
    ready = json.loads(bridge.wait_for_line(lambda line: '"ready"' in line, timeout=20))
    agent = harness.swarm(
        "agent",
        TRIANGLE,
        "--id",
        "2",
        "--run",
        "exit-test",
        "--connect",
        ready["connect"],
        timeout=60,
    )
    bridge.wait_for_line(lambda line: '"joined"' in line, timeout=20)
    began = time.monotonic()
    for _ in range(20):  # a burst, as impatient supervisors send (a handler must take no lock)
        agent.signal_leader(signal.SIGTERM)
    assert agent.wait(timeout=10) == 0, agent.stderr
    took = time.monotonic() - began
    assert took < 1.5, took  # the contract is 1 s; margin for a loaded machine
    bridge.wait_for_line(lambda line: '"died"' in line and '"liveliness"' in line, timeout=10)
    bridge.terminate()
    assert bridge.wait(timeout=20) == 1  # stopped while waiting for its agents: nothing ran


def readme_first_command() -> list[str]:
    """The `swarm ...` part of the README's first command (after `pip install -e . &&`)."""
    import re
    import shlex

    block = re.search(r"```bash\n(.*?)```", (harness.ROOT / "README.md").read_text(), re.S).group(1)
    install, _, command = block.splitlines()[0].partition(" && ")
    assert install == "pip install -e ."
    return shlex.split(command)


@pytest.mark.slow
@pytest.mark.timeout(150)
def test_the_readme_first_command_runs_the_networked_paper_formation_and_leaves_its_recording(
    tmp_path, no_leftovers
):
    """As a user would run it from a fresh checkout: the unsaturated paper law in lockstep,
    and a `runs/` folder that does not exist yet. Lockstep makes the verdict the machine's
    load cannot change, so it must converge."""
    command = readme_first_command()
    assert command[:3] == ["swarm", "up", "configs/paper-fig1.yaml"] and "--lockstep" in command, (
        command
    )
    (tmp_path / "configs").symlink_to(CONFIGS)
    record = tmp_path / command[command.index("--record") + 1]
    assert not record.parent.exists()
    run = harness.run_swarm(*command[1:], timeout=120, cwd=tmp_path)
    assert run.returncode == 0, run.stderr[-2000:]
    assert "agents alive 10/10" in run.stderr and run.stdout.startswith("converged at t = ")
    assert no_leftovers() == []
    analyzed = harness.run_swarm("analyze", "--json", record, timeout=60)
    assert analyzed.returncode == 0, analyzed.stderr
    report = json.loads(analyzed.stdout)
    assert report["matches_recorded_verdict"] and not report["truncated"] and report["converged"]


def children(pid: int) -> list[int]:
    try:
        with open(f"/proc/{pid}/task/{pid}/children") as handle:
            return [int(child) for child in handle.read().split()]
    except OSError:
        return []


@pytest.mark.timeout(60)
def test_ctrl_c_while_the_bridge_starts_ends_with_one_line_and_no_process(tmp_path, no_leftovers):
    """The bridge is interrupted during its ~0.4 s of start-up, before it handles signals:
    one clear line, exit 1, nothing behind. (A machine fast enough to finish start-up first
    is still before the plant's start: the same line; tests/test_stop_early.py has each window.)"""
    run = harness.swarm("up", TRIANGLE, "--record", tmp_path / "run.mcap", timeout=45)
    assert harness.wait_for(lambda: children(run.popen.pid), timeout=20, interval=0.005)
    run.signal_leader(signal.SIGINT)
    code = run.wait(timeout=30)
    assert "Traceback" not in run.stderr
    assert code == 1, run.stderr
    assert run.stderr.strip().splitlines()[-1] == (
        "error: up: interrupted before the run started: nothing ran, nothing was recorded"
    )
    assert not (tmp_path / "run.mcap").exists()
    assert no_leftovers() == []
