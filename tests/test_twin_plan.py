"""The twin's planned deliveries (formation/twin_plan.py) against its calendar.

The calendar (`formation.twin._Links` without a plan) is what the lockstep equality
tests of tests/test_twin.py hold to the bridge bit for bit; the plan must give the same
trajectories, so every case here runs both ways and compares every sample exactly.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from swarm.formation import twin, twin_plan
from swarm.formation.config import parse_config

ROOT = Path(__file__).resolve().parents[1]
PAPER = yaml.safe_load((ROOT / "configs" / "paper-fig1.yaml").read_text())

LINKS = {
    "reorder_jitter_duplicates": {
        "agent": "*",
        "direction": "both",
        "delay": {"ms": 5, "jitter_ms": 30, "reorder": True},
        "duplicate": 0.4,
    },
    "held_back_jitter_duplicates": {
        "agent": "*",
        "direction": "both",
        "delay": {"ms": 5, "jitter_ms": 30, "reorder": False, "jitter": "normal"},
        "duplicate": 0.4,
    },
    "burst_loss": {
        "agent": "*",
        "direction": "both",
        "delay": {"ms": 20, "jitter_ms": 8, "jitter": "uniform"},
        "loss": {"kind": "gilbert_elliott", "p": 0.1, "r": 0.3},
    },
    "fixed_delay_iid_loss": {
        "agent": "*",
        "direction": "both",
        "delay": {"ms": 50},
        "loss": {"kind": "iid", "p": 0.3},
    },
}
# agent 5 is pushed a billion metres away and back: its parents' measurements leave
# MAX_ABS, are not sent and draw nothing, so its links leave the plan mid-run
THROWN = [
    {"kind": "gust", "at": 0.6, "duration": 0.5, "velocity": [5e9, 0.0], "agents": [5]},
    {"kind": "gust", "at": 1.4, "duration": 0.5, "velocity": [-5e9, 0.0], "agents": [5]},
]


def config(links, seed, **changes):
    data = {**PAPER, **changes, "seed": seed, "faults": {"links": links}}
    return parse_config(data)


def both_ways(monkeypatch, configs, duration):
    planned = twin.run_twin(configs, duration)
    with monkeypatch.context() as patch:
        patch.setattr(twin, "plan_or_none", lambda *args: None)
        calendar = twin.run_twin(configs, duration)
    return planned.states, calendar.states


def assert_same(planned, calendar):
    same = (planned == calendar) | (np.isnan(planned) & np.isnan(calendar))
    assert same.all(), f"{np.count_nonzero(~same)} values differ, first at {np.argwhere(~same)[0]}"


@pytest.mark.parametrize("name", sorted(LINKS))
def test_the_plan_delivers_what_the_calendar_delivers(monkeypatch, name):
    # runs of one seed share their streams; K and v_max differ, so their messages do too
    configs = [
        config([LINKS[name]], 3),
        config([LINKS[name]], 3, K=2.0, v_max=1.5),
        config([LINKS[name]], 4),
    ]
    assert_same(*both_ways(monkeypatch, configs, 2.0))


def test_links_that_stop_sending_leave_the_plan_and_keep_their_draws(monkeypatch):
    left = []
    leave = twin_plan.Plan.leave

    def recording(self, links, m):
        left.append((int(links.sum()), m))
        return leave(self, links, m)

    monkeypatch.setattr(twin_plan.Plan, "leave", recording)
    configs = [config([LINKS[name]], 2, scenario=THROWN) for name in sorted(LINKS)]
    configs.append(config([LINKS["burst_loss"]], 2))  # the same streams, never thrown
    planned, calendar = both_ways(monkeypatch, configs, 2.4)
    assert left, "no link left the plan: the case does not test what it says"
    assert (np.abs(planned[:, : len(LINKS), 4]) > 1e9).any()  # agent 5 was out there
    assert_same(planned, calendar)


def test_outages_and_fault_windows_keep_their_links_out_of_the_plan(monkeypatch):
    outages = [
        {"agent": 3, "kind": "deaf", "start": 0.3, "end": 0.8},
        {"agent": "*", "kind": "mute", "start": 0.5, "end": 1.1},
    ]
    window = [
        {"kind": "fault", "at": 0.4, "duration": 0.6, "link": {"agent": 2, "loss": {"p": 1.0}}}
    ]
    configs = [
        parse_config(
            {**PAPER, "seed": 1, "faults": {"links": [LINKS["burst_loss"]], "outages": outages}}
        ),
        config([LINKS["fixed_delay_iid_loss"]], 1, scenario=window),
        config([LINKS["fixed_delay_iid_loss"]], 1),
    ]
    assert_same(*both_ways(monkeypatch, configs, 2.0))


def test_the_control_ticks_are_the_twins_sample_times():
    for rate_hz, plant_hz in ((50, 200), (30, 200), (300, 200)):
        batch = twin.run_twin([config([], 1, rate_hz=rate_hz, plant_hz=plant_hz)], 1.0)
        steps, times, ticks = twin.control_ticks(rate_hz, plant_hz, len(batch.times) + 3)
        assert times[: len(batch.times)] == batch.times.tolist()
        assert ticks == sorted(set(ticks)) and steps == sorted(set(steps))


def test_a_plan_too_large_is_not_made(monkeypatch):
    links = twin._Links(
        [config([LINKS["fixed_delay_iid_loss"]], 1)],
        [1],
        10,
        twin.CMD,
        twin.control_ticks(50, 200, 10),
        200.0,
        2,
    )
    assert links.plan is not None
    monkeypatch.setattr(twin_plan, "MAX_EVENTS", 99)  # 10 links x 10 messages
    planned = np.ones((1, 10), dtype=bool)
    assert twin_plan.plan_or_none(links, planned, twin.control_ticks(50, 200, 10), 2) is None
