"""Stopping `swarm up` (and `swarm bridge`) before the plant's first step: "nothing ran".

Each window is reached by waiting for the line `swarm up` prints as it enters it, then
sending SIGINT, so the moment is the same on a quiet and on a loaded machine:

- before the bridge runs: `up: starting the bridge` (printed before the bridge is spawned);
- while the bridge starts: `up: bridge process running, opening its zenoh session`;
- while the agents start: `up: bridge ready; starting N agents` (the plant waits for all).

In every window: one line `error: up: interrupted before the run started: ...`, exit 1,
and no recording left.
"""

from __future__ import annotations

import signal

import pytest

import harness

TRIANGLE = str(harness.CONFIGS / "triangle.yaml")
NOTHING_RAN = "error: up: interrupted before the run started: nothing ran, nothing was recorded"


@pytest.mark.network
@pytest.mark.slow
@pytest.mark.parametrize(
    "line",
    [
        "up: starting the bridge",
        "up: bridge process running, opening its zenoh session",
        "up: bridge ready; starting 3 agents",
    ],
)
def test_a_stop_before_the_plant_starts_is_nothing_ran_in_one_line_and_exit_1(tmp_path, line):
    record = tmp_path / "runs" / "run.mcap"
    up = harness.swarm(
        "up", TRIANGLE, "--lockstep", "--duration", "5", "--record", str(record), timeout=120
    )
    up.wait_for_line(lambda text: text.strip() == line, timeout=60, stream="stderr")
    up.signal(signal.SIGINT)
    assert up.wait(60) == 1, up.stderr
    errors = [text for text in up.stderr.splitlines() if text.startswith("error:")]
    assert errors == [NOTHING_RAN], up.stderr
    assert "up: plant started" not in up.stderr
    assert not record.exists()
    assert up.stdout == ""  # no verdict of a run that never ran
    assert harness.leftovers() == []


@pytest.mark.network
@pytest.mark.slow
def test_a_bridge_stopped_while_waiting_for_its_agents_says_nothing_ran_and_keeps_no_recording(
    tmp_path,
):
    record = tmp_path / "run.mcap"
    bridge = harness.swarm("bridge", TRIANGLE, "--record", str(record), timeout=120)
    bridge.wait_for_line(lambda text: "waiting for agents" in text, timeout=60, stream="stderr")
    assert record.exists()  # the recording is open while it waits
    bridge.signal(signal.SIGINT)
    assert bridge.wait(60) == 1
    errors = [text for text in bridge.stderr.splitlines() if text.startswith("error:")]
    assert errors == [
        "error: bridge: interrupted before the run started: nothing ran, nothing was recorded"
    ]
    assert not record.exists()
