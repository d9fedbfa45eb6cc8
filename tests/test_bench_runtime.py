"""The runtime benchmarks run through real processes and report the contract's keys.

Structure only: keys present, numbers finite and consistent with each other. Never
timing: speed targets live in `swarm bench`, not in tests.
"""

from __future__ import annotations

import json
import math

import pytest

import harness

pytestmark = [pytest.mark.network, pytest.mark.slow]


def finite(value) -> bool:
    return isinstance(value, (int, float)) and math.isfinite(value)


def assert_percentiles(block: dict, keys=("p50", "p99", "max")) -> None:
    for key in keys:
        assert finite(block[key]) and block[key] >= 0, (key, block)
    assert block["p50"] <= block["p99"] <= block["max"]
    assert block["samples"] > 0


@pytest.mark.timeout(120)
def test_swarm_bench_only_zenoh_rtt_prints_the_floor_as_json():
    result = harness.run_swarm("bench", "--only", "zenoh_rtt", "--json", timeout=100)
    assert result.returncode == 0, result.stderr
    floor = json.loads(result.stdout)["zenoh_rtt_us"]
    assert_percentiles(floor)
    assert floor["samples"] >= 1000
    cpu = floor["cpu_us_per_round_trip"]
    assert finite(cpu["listener"]) and finite(cpu["echo"])


@pytest.mark.timeout(120)
def test_control_rtt_reports_its_ratio_to_a_floor_measured_in_the_same_run():
    from tools.bench.runtime import control_rtt

    control = control_rtt(rounds=300, blocks=2)["control_rtt_us"]
    assert_percentiles(control)
    assert_percentiles(control["floor"])
    assert control["samples"] == control["floor"]["samples"] == 300
    assert control["ratio_p50"] == pytest.approx(control["p50"] / control["floor"]["p50"], rel=0.01)


@pytest.mark.timeout(120)
def test_loop_lateness_reads_every_tick_of_ten_agents_from_their_commands():
    from tools.bench.runtime import loop_lateness

    lateness = loop_lateness(agents=10, rate_hz=100.0, seconds=1.5, settle=0.5)["loop_lateness_us"]
    assert_percentiles(lateness)
    assert_percentiles(lateness["baseline_sleep_loop"])
    assert lateness["agents"] == 10
    # ticks are read off the command stream: about as many as 10 agents x 100 Hz x 1.5 s
    assert 0.5 * lateness["expected_ticks"] <= lateness["samples"] <= 1.2 * lateness["expected_ticks"]
    assert 0.0 <= lateness["late_fraction"] <= 1.0


@pytest.mark.timeout(180)
def test_lockstep_rtf_times_the_paper_formation_between_the_bridges_start_and_finish():
    from tools.bench.runtime import lockstep_rtf

    rtf = lockstep_rtf(seconds=1.0, recording=False)["lockstep_rtf"]
    assert rtf["rtf_recording"] is None
    for key in ("rtf", "wall_s", "floor_p50_us", "rtf_bound_from_floor"):
        assert finite(rtf[key]) and rtf[key] > 0, key
    assert rtf["plant_s"] == pytest.approx(1.0, abs=0.02)
    assert rtf["rtf"] == pytest.approx(rtf["plant_s"] / rtf["wall_s"], rel=0.01)
    assert rtf["agents"] == 10 and rtf["rate_hz"] == 100.0
