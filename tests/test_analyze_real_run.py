"""`swarm analyze` on the recording of a real `swarm up` run gives that run's verdict."""

import json

import jsonschema
import numpy as np
import pytest
from mcap.reader import make_reader

import harness
from recording_helpers import PAPER
from tools.recording import read_run


@pytest.mark.slow
@pytest.mark.network
@pytest.mark.timeout(180)
def test_analyze_on_the_recording_of_the_networked_paper_formation_reproduces_its_json_verdict(
        tmp_path, no_leftovers):
    recording = tmp_path / "paper.mcap"
    up = harness.run_swarm("up", PAPER, "--lockstep", "--duration", "10", "--record", recording, "--json",
                           timeout=150)
    assert up.returncode == 0, up.stderr[-2000:]
    verdict = json.loads(up.stdout)
    assert verdict["converged"] is True
    assert no_leftovers() == []

    analyzed = harness.run_swarm("analyze", "--json", recording, timeout=60)
    assert analyzed.returncode == 0, analyzed.stderr
    report = json.loads(analyzed.stdout)
    recomputed = {k: v for k, v in report.items()
                  if k not in ("file", "run", "truncated", "truncation", "matches_recorded_verdict",
                               "differences_from_recorded")}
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
    assert run.message_counts["/scene"] > 0 and "/faults" not in run.message_counts  # no faults injected
    for agent, counts in verdict["per_agent"].items():  # every message the bridge handled is recorded
        assert len(run.cmd[int(agent)]) == counts["delivered"] + counts["dropped"] > 0
        assert len(run.sense[int(agent)]) == counts["sense_delivered"] + counts["sense_dropped"] > 0
    joined = {e["agent"] for e in run.events if e["kind"] == "joined"}
    assert joined == set(range(1, 11))

    # what the bridge records matches the JSON Schema each channel declares (first 40 per topic)
    with open(recording, "rb") as handle:
        reader = make_reader(handle)
        summary = reader.get_summary()
        schemas = {c.id: json.loads(summary.schemas[c.schema_id].data) for c in summary.channels.values()}
        checked: dict[str, int] = {}
        for _, channel, message in reader.iter_messages():
            if checked.get(channel.topic, 0) < 40:
                jsonschema.validate(json.loads(message.data), schemas[channel.id])
                checked[channel.topic] = checked.get(channel.topic, 0) + 1
    assert {"/state", "/scene", "/status", "/events", "/agent/10/sense", "/agent/10/cmd"} <= set(checked)

    plotted = harness.run_swarm("plot", recording, "-o", tmp_path / "paper.png", timeout=60)
    assert plotted.returncode == 0, plotted.stderr
    assert (tmp_path / "paper.png").read_bytes()[:4] == b"\x89PNG"
