"""A wall-clock run that cannot keep up says so (sim_bridge/realtime.py, docs/realtime.md)."""

from __future__ import annotations

import dataclasses
import gc
import json
import math
import sys

import numpy as np
import pytest
import yaml

import harness
from swarm.formation.config import load_config
from swarm.formation.graph import Formation
from swarm.runtime.histogram import LogHistogram
from swarm.sim_bridge import realtime
from swarm.sim_bridge.bridge import Bridge, BridgeOptions
from swarm.sim_bridge.testing import FakeBridgeBus
from swarm.tools.sweep import grid as sweeps

TRIANGLE = harness.CONFIGS / "triangle.yaml"


def figures(**changes) -> realtime.Figures:
    base = dict(
        rate_hz=20.0,
        plant_hz=200.0,
        control_ticks=1000,
        plant_steps=10_000,
        latency_p50_s=0.002,
        latency_p99_s=0.008,
        latency_samples=3000,
        agents_reporting=3,
        agent_ticks=3000,
    )
    return realtime.Figures(**{**base, **changes})


def test_a_run_within_every_limit_kept_up():
    judged = realtime.assess(figures(missed_ticks=3, skipped_steps=100, agent_late_ticks=100))
    assert judged["assessment"] == "kept_up" and judged["reasons"] == []
    assert judged["figures"]["control_period_s"] == pytest.approx(0.05)


@pytest.mark.parametrize(
    "change, words",
    [
        (dict(missed_ticks=60), "missed 60 of 1000 control ticks"),
        (dict(skipped_steps=3000), "3000 of 10000 plant steps late"),
        (dict(latency_p99_s=0.06), "control latency p99 60.0 ms"),
        (dict(agent_overruns=200), "skipped 200 of 3200 deadlines"),
        (dict(agent_late_ticks=2000), "67 % of the agents' ticks started"),
    ],
)
def test_one_figure_past_its_marginal_limit_makes_the_run_marginal(change, words):
    judged = realtime.assess(figures(**change))
    assert judged["assessment"] == "marginal"
    assert any(words in reason for reason in judged["reasons"]), judged["reasons"]


def test_an_assessment_leaves_nothing_behind_not_even_in_cpythons_free_lists():
    # The early warning assesses twice a second for as long as a wall-clock run goes.
    # `dataclasses.asdict` left one 13-tuple in CPython's tuple free list each time (up to
    # 2,000 of them: ~1 MB an hour of the bridge's live memory until full, docs/memory.md).
    f = figures(missed_ticks=3)
    judged = realtime.assess(f)
    assert judged["figures"] == {**dataclasses.asdict(f), "control_period_s": f.period_s}
    gc.collect()  # a full collection empties the free lists: what fills them shows
    before = sys.getallocatedblocks()
    for _ in range(1000):
        realtime.assess(f)
    assert sys.getallocatedblocks() - before < 100  # asdict: +1,102 blocks


def test_the_issues_lattice_run_on_a_slow_machine_fell_behind():
    # 1,767 bridge overruns, control latency p50 353 ms / p99 2.07 s on a 50 ms period
    judged = realtime.assess(
        figures(control_ticks=2600, missed_ticks=1767, latency_p50_s=0.353, latency_p99_s=2.07)
    )
    assert judged["assessment"] == "fell_behind"
    assert len(judged["reasons"]) == 2 and "353.0 ms" in judged["reasons"][1]
    lines = realtime.verdict_lines(judged)
    assert "FELL BEHIND" in lines[0] and "not the law" in lines[1] and "--lockstep" in lines[1]


def test_a_lockstep_verdict_has_no_realtime_assessment_and_a_wall_one_has():
    formation = Formation(load_config(TRIANGLE))
    for lockstep, expected in ((True, None), (False, "kept_up")):
        bridge = Bridge(formation, FakeBridgeBus(), BridgeOptions(lockstep=lockstep))
        bridge._sample(0.0)
        judged = bridge.verdict()["realtime"]
        assert (judged if judged is None else judged["assessment"]) == expected


def test_a_sweep_counts_runs_that_fell_behind_apart_from_the_laws_failures():
    behind = {
        "converged": False,
        "final_max_edge_error": 9e8,
        "flips": 4,
        "realtime": realtime.assess(figures(missed_ticks=500)),
    }
    ok = {
        "converged": True,
        "convergence_time": 2.0,
        "final_max_edge_error": 1e-4,
        "flips": 0,
        "realtime": realtime.assess(figures()),
    }
    lockstep = {"converged": False, "final_max_edge_error": 0.5, "flips": 1, "realtime": None}
    outcomes = [
        sweeps.RunOutcome(3, behind),
        sweeps.RunOutcome(0, ok),
        sweeps.RunOutcome(3, lockstep),
    ]
    row = sweeps.aggregate(sweeps.Cell(20, 0, 0), outcomes)
    assert (row["runs"], row["errors"], row["fell_behind"]) == (2, 0, 1)
    assert row["success_rate"] == 0.5 and row["mean_flips"] == 0.5


def test_analyze_of_a_run_cut_short_judges_from_what_was_recorded():
    statuses = [
        {"id": 1, "mode": "wall", "ticks": 10, "overruns": 0, "late_ticks": 0},
        {"id": 1, "mode": "wall", "ticks": 100, "overruns": 40, "late_ticks": 0},
    ]
    judged = realtime.from_recording("wall", None, statuses, [], 20.0, 200.0)
    assert judged["assessment"] == "fell_behind" and judged["partial"]
    warned = {"kind": "falling_behind", "realtime": realtime.assess(figures(missed_ticks=500))}
    assert realtime.from_recording("wall", None, statuses, [warned], 20.0, 200.0)["partial"]
    assert realtime.from_recording("lockstep", None, statuses, [], 20.0, 200.0) is None
    recorded = {"realtime": {"assessment": "kept_up"}}
    assert realtime.from_recording("wall", recorded, [], [], 20.0, 200.0) == recorded["realtime"]


def test_a_log_histogram_percentile_is_within_its_resolution_above_the_nearest_rank():
    values = np.random.default_rng(3).lognormal(mean=-6, sigma=1.5, size=5001)
    histogram = LogHistogram()
    for value in values:
        histogram.add(float(value))
    ordered = np.sort(values)
    for q in (1, 50, 90, 99, 100):
        exact = ordered[max(1, math.ceil(q / 100 * len(values))) - 1]
        assert exact <= histogram.percentile(q) <= exact * 1.01, q
    assert histogram.max == values.max() and histogram.count == len(values)
    assert len(histogram.counts) < 2400  # bounded by the range of values, not their number


# ---- through real processes ------------------------------------------------------------------


def short_config(tmp_path, name: str, **fields) -> str:
    config = yaml.safe_load(TRIANGLE.read_text())
    config.update(fields)
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(config))
    return str(path)


@pytest.mark.slow
@pytest.mark.network
@pytest.mark.timeout(120)
def test_a_normal_wall_clock_run_kept_up(tmp_path):
    # 10 Hz control, 100 Hz plant: a 100 ms period and 10 ms plant steps leave room even on a
    # loaded machine (marginal would take 3 missed ticks in 41, 100 stalled plant steps in 400,
    # or a p99 control latency over 100 ms). K = 2 keeps the law stable at this period.
    config = short_config(tmp_path, "slow-rates", K=2.0, rate_hz=10, plant_hz=100)
    result = harness.run_swarm("up", config, "--duration", "4", "--json", timeout=90)
    assert result.returncode in (0, 3), result.stderr
    judged = json.loads(result.stdout)["realtime"]
    assert judged["assessment"] == "kept_up", judged
    assert judged["figures"]["agents_reporting"] == 3 and judged["figures"]["latency_samples"] > 0
    assert "real time: kept up" in result.stderr and "falling behind" not in result.stderr


@pytest.mark.slow
@pytest.mark.network
@pytest.mark.timeout(150)
def test_a_bridge_with_impossible_rates_falls_behind_warns_early_and_says_why(tmp_path):
    # 10,000 control ticks and 100,000 plant steps a second: together they breach several
    # fell-behind limits at once (missed ticks, late plant steps, latency over a 0.1 ms
    # period), so a faster machine cannot make the run merely marginal, as it could with
    # a fast plant alone
    config = short_config(tmp_path, "impossible", K=2.0, rate_hz=10_000, plant_hz=100_000)
    record = tmp_path / "behind.mcap"
    result = harness.run_swarm(
        "up", config, "--duration", "4", "--json", "--record", record, timeout=90
    )
    assert result.returncode in (0, 3), result.stderr
    judged = json.loads(result.stdout)["realtime"]
    assert judged["assessment"] == "fell_behind", judged
    assert judged["figures"]["skipped_steps"] > judged["figures"]["plant_steps"] / 2
    warning = next(line for line in result.stderr.splitlines() if "falling behind" in line)
    assert float(warning.split("at t = ")[1].split(" s")[0]) < 3.0  # early, not at the end
    assert "FELL BEHIND" in result.stderr and "not the law" in result.stderr

    from jsonschema import validate

    from swarm.sim_bridge.record_schemas import EVENT_SCHEMA
    from swarm.tools.recording.reader import read_run

    warned = [e for e in read_run(record).events if e["kind"] == "falling_behind"]
    assert len(warned) == 1 and warned[0]["realtime"]["assessment"] == "fell_behind"
    validate(warned[0], EVENT_SCHEMA)

    analyzed = harness.run_swarm("analyze", record, "--json", timeout=60)
    assert analyzed.returncode in (0, 3), analyzed.stderr
    assert json.loads(analyzed.stdout)["realtime"] == judged
    text = harness.run_swarm("analyze", record, timeout=60)
    assert "FELL BEHIND" in text.stdout and "--lockstep" in text.stdout
