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
    assert floor["load"]["cpus"] >= 1 and len(floor["load"]["before"]) == 3
    assert floor["loaded"] == (
        max(floor["load"]["before"][0], floor["load"]["after"][0]) > floor["load"]["cpus"]
    )
    assert floor["samples"] >= 1000
    cpu = floor["cpu_us_per_round_trip"]
    assert finite(cpu["listener"]) and finite(cpu["echo"])


@pytest.mark.timeout(120)
def test_control_rtt_reports_its_ratio_to_a_floor_measured_in_the_same_run():
    from swarm.tools.bench.runtime import control_rtt

    control = control_rtt(rounds=300, blocks=2)["control_rtt_us"]
    assert_percentiles(control)
    assert_percentiles(control["floor"])
    assert control["samples"] == control["floor"]["samples"] == 300
    assert_percentiles(control["floor_exchange"])  # the stand-in of the same exchange
    assert control["floor_exchange"]["samples"] == 300
    exchange, pingpong = control["floor_exchange"]["p50"], control["floor"]["p50"]
    assert control["ratio_p50"] == pytest.approx(control["p50"] / exchange, rel=0.01)
    assert control["ratio_p50_pingpong"] == pytest.approx(control["p50"] / pingpong, rel=0.01)
    wire = control["floor_exchange_json"]  # the same stand-in in our messages and codecs
    assert_percentiles(wire)
    assert wire["samples"] == 300
    assert control["ratio_p50_json"] == pytest.approx(control["p50"] / wire["p50"], rel=0.01)
    assert control["ratio_p99_json"] == pytest.approx(control["p99"] / wire["p99"], rel=0.01)


@pytest.mark.timeout(120)
def test_loop_lateness_sums_the_lateness_histograms_of_ten_agents_statuses():
    from swarm.tools.bench.runtime import loop_lateness

    lateness = loop_lateness(agents=10, rate_hz=100.0, seconds=3.0, settle=0.5)["loop_lateness_us"]
    assert_percentiles(lateness)
    assert_percentiles(lateness["baseline_sleep_loop"])
    assert lateness["agents"] == 10
    # statuses come about once a second, so the window holds up to 3 s of each agent's ticks
    # (on a loaded machine, as little as the 1 s between two of its statuses)
    assert (
        0.15 * lateness["expected_ticks"] <= lateness["samples"] <= 1.1 * lateness["expected_ticks"]
    )
    assert (
        lateness["histogram_edges_us"][0] <= lateness["p50"] <= lateness["p99"] <= lateness["max"]
    )
    # the bridge measures at the agents' rate, so most ticks follow an arrival; on a busy
    # machine the measurements come late more often and the agents' own clocks start more
    # ticks (0.87 seen at load 6), so this asserts a majority, not a quiet machine's 0.9+
    assert lateness["measured_fraction"] > 0.5
    assert 0.0 <= lateness["late_fraction"] <= 1.0


@pytest.mark.timeout(180)
def test_lockstep_rtf_times_a_formation_between_the_bridges_start_and_finish():
    from swarm.runtime.run_config import load_config
    from swarm.tools.bench.runtime import lockstep_rtf
    from swarm.tools.bench.settings import ROOT

    # the triangle: 22 processes rather than the paper formation's 50; 3 s of its plant,
    # so that its few processes' CPU shows in /proc's 10 ms ticks on a fast machine too
    triangle = load_config(ROOT / "configs" / "triangle.yaml")
    rtf = lockstep_rtf(
        seconds=3.0, recording=False, rounds=1, floor_seconds=0.5, formation=triangle
    )["lockstep_rtf"]
    assert rtf["rtf_recording"] is None
    for key in (
        "rtf",
        "wall_s",
        "floor_p50_us",
        "rtf_bound_from_floor",
        "floor_rtf",
        "ratio_to_floor",
        "floor_batched_rtf",
        "ratio_to_batched_floor",
        "floor_json_rtf",
        "ratio_to_json_floor",
        "floor_json_peer_cpu_us_per_tick",
        "hosted_rtf",
        "floor_hosted_rtf",
        "ratio_hosted_to_floor",
        "floor_hosted_peer_cpu_us_per_tick",
        "floor_json_hosted_rtf",
        "ratio_hosted_to_json_floor",
        "floor_json_hosted_peer_cpu_us_per_tick",
    ):
        assert finite(rtf[key]) and rtf[key] > 0, key
    assert rtf["plant_s"] == pytest.approx(3.0, abs=0.02)
    (only,) = rtf["rounds"]  # one round: its ratio is the figure's, and the range is it alone
    assert only["ratio"] == pytest.approx(rtf["ratio_to_floor"], abs=0.011)
    assert rtf["ratio_range"] == [only["ratio"], only["ratio"]]
    assert rtf["rtf"] == pytest.approx(rtf["plant_s"] / rtf["wall_s"], rel=0.01)
    assert rtf["agents"] == 3 and rtf["rate_hz"] == 100.0
    assert rtf["ratio_to_floor"] == pytest.approx(rtf["rtf"] / rtf["floor_rtf"], rel=0.02)
    assert rtf["ratio_to_json_floor"] == pytest.approx(rtf["rtf"] / rtf["floor_json_rtf"], rel=0.02)
    # the same formation in one `swarm host`, against one host stand-in
    assert rtf["hosts"] == 1
    assert rtf["ratio_hosted_to_floor"] == pytest.approx(
        rtf["hosted_rtf"] / rtf["floor_hosted_rtf"], rel=0.02
    )
    (one,) = rtf["rounds"]
    assert one["hosted_rtf"] == pytest.approx(rtf["hosted_rtf"], rel=0.01)  # rounded apart
    assert one["floor_hosted_rtf"] == rtf["floor_hosted_rtf"]
    assert one["floor_json_hosted_rtf"] == rtf["floor_json_hosted_rtf"]
    assert rtf["ratio_hosted_to_json_floor"] == pytest.approx(
        rtf["hosted_rtf"] / rtf["floor_json_hosted_rtf"], rel=0.02
    )
    assert one["floor_rtf"] == rtf["floor_rtf"] and one["load"]["cpus"] >= 1
    # where the time goes: /proc's 10 ms resolution may read a short run's bridge as 0, but
    # three agents and a bridge that ran 3 s of plant used some CPU between them
    for key in ("bridge_cpu_us_per_tick", "agent_cpu_us_per_answer"):
        assert finite(rtf[key]) and rtf[key] >= 0, key
    assert rtf["bridge_cpu_us_per_tick"] + rtf["agent_cpu_us_per_answer"] > 0
    assert finite(rtf["floor_peer_cpu_us_per_tick"]) and rtf["floor_peer_cpu_us_per_tick"] > 0
    assert isinstance(one["loaded"], bool)


@pytest.mark.timeout(240)
def test_lockstep_peer_rtf_sets_each_carriage_against_both_stand_ins():
    from swarm.runtime.run_config import load_config
    from swarm.tools.bench.runtime import lockstep_peer_rtf
    from swarm.tools.bench.settings import ROOT

    # the triangle: 12 processes a carriage rather than the paper formation's 33
    triangle = load_config(ROOT / "configs" / "triangle.yaml")
    peer = lockstep_peer_rtf(seconds=1.0, rounds=1, floor_seconds=0.4, formation=triangle)[
        "lockstep_peer_rtf"
    ]
    assert peer["agents"] == 3
    for carriage in ("simulated", "direct"):
        got = peer[carriage]
        for key in ("ticks_per_s", "floor_ticks_per_s", "floor_json_ticks_per_s"):
            assert finite(got[key]) and got[key] > 0, (carriage, key)
        assert got["ratio_to_floor"] == pytest.approx(
            got["ticks_per_s"] / got["floor_ticks_per_s"], abs=0.011
        )
        assert got["ratio_to_json_floor"] == pytest.approx(
            got["ticks_per_s"] / got["floor_json_ticks_per_s"], abs=0.011
        )
        (one,) = got["rounds"]
        assert one["floor_json_ticks_per_s"] == pytest.approx(
            got["floor_json_ticks_per_s"], rel=0.01
        )  # the round's figure and the pooled one, rounded apart
        for key in (
            "floor_peer_cpu_us_per_tick",
            "floor_echo_cpu_us_per_answer",
            "floor_json_peer_cpu_us_per_tick",
            "floor_json_echo_cpu_us_per_answer",
        ):
            assert finite(got[key]) and got[key] > 0, (carriage, key)
        # /proc's 10 ms ticks may read a short run's bridge as 0, not the whole run
        assert got["bridge_cpu_us_per_tick"] >= 0 and got["agent_cpu_us_per_answer"] >= 0
        assert got["bridge_cpu_us_per_tick"] + got["agent_cpu_us_per_answer"] > 0
    assert peer["ratio_to_json_floor"] == peer["simulated"]["ratio_to_json_floor"]


def test_late_fraction_counts_skipped_deadlines_as_late_ticks_that_never_ran():
    from swarm.tools.bench.max_agents import late_fraction

    # (ticks, late_ticks, overruns) at the first and the last status of each agent
    spans = {1: ((50, 0, 0), (250, 2, 0)), 2: ((50, 1, 0), (248, 1, 2))}
    fraction, late, deadlines = late_fraction(spans)
    assert (late, deadlines) == (4, 400)
    assert fraction == pytest.approx(0.01)
    assert late_fraction({}) == (None, 0, 0)


@pytest.mark.timeout(240)
def test_max_agents_searches_hex_lattices_of_real_agent_processes_and_keeps_every_trial():
    from swarm.tools.bench.max_agents import max_agents

    # a floor budget of 0 s: one floor trial, enough to check the keys
    # a window of 2.5 s: two of every agent's statuses in it, whatever the agent's phase
    found = max_agents(steps=(4, 8), settle=0.5, window=2.5, floor_budget_s=0.0, repeats=1)[
        "max_agents_50hz"
    ]
    assert found["n"] in (0, 4, 8)
    assert found["first_failing_n"] in (None, 4, 8)
    trials = found["trials"]
    assert [t["n"] for t in trials][:1] == [4] and 1 <= len(trials) <= 2
    for t in trials:
        assert t["processes"] == t["n"] and t["missing_at_start"] == 0
        assert t["agents_reporting"] == t["n"]  # every agent's statuses came through
        assert 0.0 <= t["late_fraction"] <= 1.0 and 0.0 <= t["baseline_late_fraction"] <= 1.0
        # n x 50 Hz at most over the span between each agent's first and last status; on a
        # busy machine the span can be short (150 for 8 agents seen at load 5), so the
        # lower bound is only that every agent's span held some deadlines
        assert t["n"] <= t["deadlines"] <= 1.2 * t["n"] * 50 * 3.5  # window + 1 s
        assert 0 < t["control_p50_us"] <= t["control_p99_us"] <= t["control_max_us"]
        assert t["holds"] == (t["late_fraction"] <= 0.01 and t["control_p99_us"] < 20_000)
    assert found["n"] == max([0] + [t["n"] for t in trials if t["holds"]])
    floor = found["floor"]  # the same search over raw echo processes, alternating
    assert [t["n"] for t in floor["trials"]] == [4] and found["floor_n"] == floor["n"]
    for t in floor["trials"]:
        assert t["missing_at_start"] == 0 and t["agents_reporting"] == t["n"]
        assert 0 < t["control_p50_us"] <= t["control_p99_us"] <= t["control_max_us"]
        assert t["holds"] == (t["late_fraction"] <= 0.01 and t["control_p99_us"] < 20_000)
    expected = round(found["n"] / found["floor_n"], 2) if found["floor_n"] else None
    assert found["ratio_to_floor"] == expected
    assert found["repeats"] == 1 and found["floor"]["out_of_time"]  # a floor budget of 0 s
    assert all(held <= tried for _n, held, tried in found["edge_votes"])
    in_messages = found["json_floor"]  # the third search: echoes in our messages and codecs
    assert [t["n"] for t in in_messages["trials"]] == [4] and in_messages["out_of_time"]
    (t,) = in_messages["trials"]
    assert t["missing_at_start"] == 0 and t["agents_reporting"] == 4
    assert t["holds"] == (t["late_fraction"] <= 0.01 and t["control_p99_us"] < 20_000)
    assert found["floor_json_n"] == (4 if t["holds"] else 0)
    expected = round(found["n"] / found["floor_json_n"], 2) if found["floor_json_n"] else None
    assert found["ratio_to_json_floor"] == expected


@pytest.mark.timeout(180)
def test_max_hosted_agents_runs_the_lattice_in_swarm_host_processes():
    from swarm.tools.bench.max_agents import max_hosted_agents

    found = max_hosted_agents(
        hosts=2, steps=(12,), resolution=100, settle=0.5, window=1.5, floor_budget_s=0.0
    )["max_hosted_agents_50hz"]
    (t,) = found["trials"]
    assert found["hosts"] == 2 and t["processes"] == 2 and t["n"] == 12
    assert t["agents_reporting"] == 12 and t["missing_at_start"] == 0
    assert found["n"] == (12 if t["holds"] else 0)
    # where the time goes: the bridge's and the hosts' CPU per agent tick, zenoh's puts
    assert t["bridge_cpu_us_per_agent_tick"] > 0 and t["agents_cpu_us_per_agent_tick"] > 0
    assert 12 * 50 <= t["zenoh_puts_per_s"] <= 2 * 12 * 50 * 1.2  # measurements + commands
    # its floor: the same trial over 2 pure-zenoh host stand-ins on the same keys
    (f,) = found["floor"]["trials"]
    assert (f["n"], f["processes"], f["missing_at_start"], f["agents_reporting"]) == (12, 2, 0, 12)
    assert f["deadlines"] >= 12 * 1.5 * 50 * 0.9 and 0 < f["control_p50_us"] <= f["control_p99_us"]
    assert found["floor_n"] == (12 if f["holds"] else 0) and f["peer_cpu_us_per_agent_tick"] > 0
    expected = round(found["n"] / found["floor_n"], 2) if found["floor_n"] else None
    assert found["ratio_to_floor"] == expected
    # and over 2 host stand-ins in our own messages and codecs
    (j,) = found["json_floor"]["trials"]
    assert (j["n"], j["processes"], j["missing_at_start"], j["agents_reporting"]) == (12, 2, 0, 12)
    assert found["floor_json_n"] == (12 if j["holds"] else 0)
    expected = round(found["n"] / found["floor_json_n"], 2) if found["floor_json_n"] else None
    assert found["ratio_to_json_floor"] == expected


@pytest.mark.timeout(120)
def test_the_echo_stand_ins_run_two_agents_in_lockstep_both_ways_and_three_on_the_wall_clock():
    from swarm.tools.bench.echo_floor import EchoFloor, message_sizes
    from swarm.tools.bench.max_agents import floor_trial
    from swarm.tools.bench.settings import paper_config

    config = paper_config()
    sizes = message_sizes(config)
    assert sizes.cmd > 40 and sizes.tick > 20 and all(size > 20 for size in sizes.sense.values())
    assert all(sizes.loc[a] > sizes.peer[a] > 20 for a in sizes.loc)  # peer mode's messages
    assert sizes.parents[3] == (1, 2)
    for pattern, codecs, hosts in [
        ("lockstep", False, 0),
        ("lockstep", True, 0),
        ("lockstep", False, 2),  # host stand-ins: 2 agents in one, 1 in the other
        ("lockstep", True, 2),  # the same in our own messages and codecs
        ("batched", False, 0),
        ("peer", False, 0),
        ("peer", True, 0),  # in our messages: localisations, broadcasts, commands
        ("peer_direct", False, 0),
        ("peer_direct", True, 0),
    ]:
        with EchoFloor(config, pattern, ids=[1, 2, 3], codecs=codecs, hosts=hosts) as floor:
            out = floor.lockstep(seconds=0.3, warmup=5)
            trips = floor.round_trips(20)
            assert len(floor.children) == (hosts or 3)
        assert out["agents"] == 3 and out["ticks"] > 0 and out["ticks_per_s"] > 0, out
        assert len(trips) == 20 and min(trips) > 0
    with pytest.raises(ValueError, match="hosts stand in for the wall and lockstep"):
        EchoFloor(config, "batched", hosts=2)
    for codecs, hosts in [(False, 0), (True, 0), (True, 2)]:
        t = floor_trial(3, hosts=hosts, settle=0.3, window=0.6, codecs=codecs)
        assert t["missing_at_start"] == 0 and t["agents_reporting"] == 3, (codecs, hosts)
        assert t["processes"] == (hosts or 3)
        assert t["deadlines"] == 3 * 30  # every deadline of the window, answered, late or skipped
        assert 0.0 <= t["late_fraction"] <= t["late_fraction_from_put"] <= 1.0
        assert 0 < t["control_p50_us"] <= t["control_p99_us"] <= t["control_max_us"]
        assert t["load"]["cpus"] >= 1 and isinstance(t["holds"], bool)
    with pytest.raises(ValueError, match="codecs are for"):  # the one pattern without
        EchoFloor(config, "batched", codecs=True)
