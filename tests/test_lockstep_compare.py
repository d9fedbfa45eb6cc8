"""The comparison of lockstep recordings the runtime tests rely on: equal ones pass, and
two that differ fail in one paragraph that says where and what either shows."""

from __future__ import annotations

import numpy as np
import pytest

from lockstep_compare import anomalies, assert_same_states
from recording_helpers import TRIANGLE, record_synthetic_run
from swarm.formation.config import load_config
from swarm.formation.graph import Formation


def test_equal_recordings_pass_and_give_their_states(tmp_path):
    record_synthetic_run(tmp_path / "a.mcap", seconds=1.0)
    record_synthetic_run(tmp_path / "b.mcap", seconds=1.0)
    states = assert_same_states(tmp_path / "a.mcap", tmp_path / "b.mcap")
    assert len(states) == 201  # 1 s at the triangle's 200 Hz plant, and the start
    assert anomalies(tmp_path / "a.mcap") == []


def test_recordings_that_part_say_where_and_which_agents(tmp_path):
    record_synthetic_run(tmp_path / "a.mcap", seconds=1.0)
    record_synthetic_run(tmp_path / "b.mcap", seconds=1.0, K=3.0)
    with pytest.raises(pytest.fail.Exception) as failure:
        assert_same_states(tmp_path / "a.mcap", tmp_path / "b.mcap", "K against K = 3")
    text = str(failure.value)
    # the start is the same; the law differs from the first step on, for every agent it moves
    assert text.startswith("K against K = 3: the /state records differ, first at t=0.005 s")
    assert "a.mcap: no anomaly recorded" in text and "b.mcap: no anomaly recorded" in text


def test_a_recordings_deaths_and_answers_from_older_measurements_are_named(tmp_path):
    from swarm.sim_bridge.recorder import Recorder

    formation = Formation(load_config(TRIANGLE))
    path = tmp_path / "odd.mcap"
    rec = Recorder(path, {"run": "odd", "mode": "lockstep"}, formation)
    p = formation.initial_positions()[0]
    rec.event({"t": 0.0, "kind": "joined", "agent": 1}, 0.0)  # at the start: not an anomaly
    rec.event({"t": 0.0, "kind": "start", "missing": [2]}, 0.0)
    rec.event({"t": 0.0, "kind": "joined", "agent": 2}, 0.0)  # while tick 0 was out: one
    rec.state(0.0, p)
    for seq, sense_seq in ((0, 0), (1, 0)):
        t = seq * 0.02
        cmd = {"v": 1, "seq": seq, "t": t, "u": [0.0, 0.0], "sense_seq": sense_seq}
        rec.cmd(2, {**cmd, "sent_at": t, "delivered_at": t, "age": 0.0, "fault": None}, t)
    rec.event({"t": 0.04, "kind": "died", "agent": 3, "reason": "no answer"}, 0.04)
    rec.state(0.04, p + np.array([0.0, 1e-9]))
    rec.close({})
    assert anomalies(path) == [
        "2 deaths/joins (joined 2 at t=0.0, died 3 at t=0.04)",
        "1 answers from an older measurement (2: tick 1 from 0)",
    ]
    record_synthetic_run(tmp_path / "plain.mcap", seconds=0.1)
    with pytest.raises(pytest.fail.Exception) as failure:
        assert_same_states(tmp_path / "plain.mcap", path)
    assert failure.value.msg.splitlines()[-1] == (
        "  odd.mcap: 2 deaths/joins (joined 2 at t=0.0, died 3 at t=0.04); "
        "1 answers from an older measurement (2: tick 1 from 0)"
    )
