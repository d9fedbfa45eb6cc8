"""`python -m swarm.tools.bench.table`: a bench result as the Markdown table of benchmarks/README.md."""

from __future__ import annotations

from swarm.tools.bench.table import ROWS, table


def test_every_contract_key_gets_a_row_and_a_missing_one_says_not_run():
    text = table({"zenoh_rtt_us": {"p50": 60.0, "p99": 300.0}})
    rows = text.splitlines()[2:]
    assert len(rows) == len(ROWS)
    assert "p50 60 µs, p99 300 µs" in rows[0]
    assert all("not run" in row for row in rows[1:])


def test_a_goal_is_met_or_not_by_the_measured_value():
    lockstep = {"rtf": 25.0, "rtf_recording": 19.0, "rtf_bound_from_floor": 150.0}
    mcap = {"value": 6.1, "workload": "w", "baseline": {"json_dumps_us_per_msg": 5.5}}
    rows = {
        row.split("|")[1].strip(" `"): row
        for row in table({"lockstep_rtf": lockstep, "mcap_us_per_msg": mcap}).splitlines()[2:]
    }
    assert rows["lockstep_rtf"].rstrip(" |").endswith("yes")
    assert rows["mcap_us_per_msg"].rstrip(" |").endswith("no")  # 1.11× json.dumps
    # the goal is the ratio to json.dumps in the same run, whatever the absolute figure
    mcap.update(value=7.9, vs_json_dumps=0.83, baseline={"json_dumps_us_per_msg": 9.5})
    row = by_key(table({"mcap_us_per_msg": mcap}))["mcap_us_per_msg"]
    assert row.rstrip(" |").endswith("yes") and "0.83× json.dumps" in row and "7.9 µs" in row


def by_key(text: str) -> dict[str, str]:
    return {row.split("|")[1].strip(" `"): row for row in text.splitlines()[2:]}


def test_a_figure_is_loaded_when_the_1_minute_load_before_or_after_exceeds_the_cpus():
    from swarm.tools.bench.load import load_record

    assert load_record([1.9, 5.0, 5.0], [2.0, 5.0, 5.0], cpus=2)["loaded"] is False  # 5-min ignored
    assert load_record([2.1, 0.1, 0.1], [1.0, 0.1, 0.1], cpus=2)["loaded"] is True
    assert load_record([0.5, 0.1, 0.1], [3.1, 0.1, 0.1], cpus=2)["loaded"] is True
    record = load_record([0.5, 0.4, 0.3], [0.6, 0.4, 0.3], cpus=4)
    assert record["load"] == {"before": [0.5, 0.4, 0.3], "after": [0.6, 0.4, 0.3], "cpus": 4}


def test_every_figure_of_a_benchmark_gets_the_load_around_it_and_its_own_record_wins():
    from swarm.tools.bench.load import mark

    own = {"load": {"before": [0.1, 0, 0], "after": [0.2, 0, 0], "cpus": 2}, "loaded": False}
    results = mark(
        {"a_us": {"p50": 1.0}, "b": dict(own), "scalar": 3}, [3.0, 0, 0], [1.0, 0, 0], cpus=2
    )
    assert results["a_us"]["loaded"] is True and results["a_us"]["load"]["before"] == [3.0, 0, 0]
    assert results["b"] == own
    assert results["scalar"] == 3


def test_a_loaded_figure_is_flagged_in_the_table_with_its_higher_load():
    loaded = {
        "p50": 60.0,
        "p99": 300.0,
        "loaded": True,
        "load": {"before": [1.5, 1, 1], "after": [3.14, 1, 1], "cpus": 2},
    }
    calm = {
        "p50": 60.0,
        "p99": 300.0,
        "loaded": False,
        "load": {"before": [0.5, 1, 1], "after": [0.4, 1, 1], "cpus": 2},
    }
    assert "⚠ load 3.1" in table({"zenoh_rtt_us": loaded}).splitlines()[2]
    assert "⚠" not in table({"zenoh_rtt_us": calm}).splitlines()[2]
    assert "⚠" not in table({"zenoh_rtt_us": {"p50": 60.0, "p99": 300.0}}).splitlines()[2]


def test_ratios_to_the_floors_get_their_own_rows_and_older_results_say_they_lack_them():
    lockstep = {
        "rtf": 2.0,
        "rtf_recording": 1.9,
        "rtf_bound_from_floor": 40.0,
        "agents": 10,
        "floor_rtf": 4.0,
        "ratio_to_floor": 0.5,
        "floor_batched_rtf": 5.0,
    }
    agents = {
        "n": 12,
        "first_failing_n": 18,
        "trials": [],
        "floor_n": 10,
        "ratio_to_floor": 1.2,
        "floor": {"first_failing_n": 15},
    }
    rows = by_key(table({"lockstep_rtf": lockstep, "max_agents_50hz": agents}))
    assert "**0.5**" in rows["lockstep_rtf.ratio_to_floor"]
    assert rows["lockstep_rtf.ratio_to_floor"].rstrip(" |").endswith("no")
    assert rows["max_agents_50hz.ratio_to_floor"].rstrip(" |").endswith("yes")
    agents["ratio_range"] = [1.1, 1.3]  # the bracket, when the result has it
    row = by_key(table({"max_agents_50hz": agents}))["max_agents_50hz.ratio_to_floor"]
    assert "between 1.1 and 1.3" in row
    assert "messages and codecs" not in row  # a result without the wire's own floor
    agents.update(floor_json_n=8, ratio_to_json_floor=1.5)
    row = by_key(table({"max_agents_50hz": agents}))["max_agents_50hz.ratio_to_floor"]
    assert "echoes in our messages and codecs alone 1.5 (N 8)" in row
    assert "rounds between" not in rows["lockstep_rtf.ratio_to_floor"]
    row = by_key(table({"lockstep_rtf": {**lockstep, "ratio_range": [0.42, 0.61]}}))
    assert "rounds between 0.42 and 0.61" in row["lockstep_rtf.ratio_to_floor"]
    assert "CPU µs" not in row["lockstep_rtf.ratio_to_floor"]  # a result without the split
    split = {
        "bridge_cpu_us_per_tick": 673.0,
        "floor_peer_cpu_us_per_tick": 290.0,
        "agent_cpu_us_per_answer": 117.0,
        "floor_echo_cpu_us_per_answer": 71.2,
    }
    row = by_key(table({"lockstep_rtf": {**lockstep, **split}}))["lockstep_rtf.ratio_to_floor"]
    assert "the bridge 673 a tick against the stand-in's 290" in row
    assert "an agent 117 an answer against an echo's 71.2" in row
    assert "messages and codecs alone" not in row  # a result without the wire's own floor
    wire = {"floor_json_rtf": 9.8, "ratio_to_json_floor": 0.71}
    row = by_key(table({"lockstep_rtf": {**lockstep, **wire}}))["lockstep_rtf.ratio_to_floor"]
    assert "in our messages and codecs alone 0.71 (its RTF 9.8)" in row
    old = by_key(
        table({"lockstep_rtf": {"rtf": 2.0, "rtf_recording": None, "rtf_bound_from_floor": 40.0}})
    )
    assert "not in this result" in old["lockstep_rtf.ratio_to_floor"]
    assert "not in this result" in old["lockstep_rtf.ratio_hosted_to_floor"]
    hosted = {
        "hosts": 1,
        "hosted_rtf": 15.1,
        "floor_hosted_rtf": 40.2,
        "ratio_hosted_to_floor": 0.38,
        "hosted_bridge_cpu_us_per_tick": 430.0,
        "floor_hosted_peer_cpu_us_per_tick": 173.0,
        "hosted_agent_cpu_us_per_answer": 37.0,
        "floor_hosted_echo_cpu_us_per_answer": 14.8,
    }
    row = by_key(table({"lockstep_rtf": {**lockstep, **hosted}}))
    assert (
        "**0.38** (RTF 15.1 in 1 host(s) against the host stand-ins' 40.2"
        in row["lockstep_rtf.ratio_hosted_to_floor"]
    )
    assert (
        "the bridge 430 a tick against the stand-in's 173"
        in row["lockstep_rtf.ratio_hosted_to_floor"]
    )
    assert row["lockstep_rtf.ratio_hosted_to_floor"].rstrip(" |").endswith("-")  # no goal
    assert "messages and codecs" not in row["lockstep_rtf.ratio_hosted_to_floor"]
    hosted.update(floor_json_hosted_rtf=30.5, ratio_hosted_to_json_floor=0.5)
    row = by_key(table({"lockstep_rtf": {**lockstep, **hosted}}))
    assert (
        "host stand-ins in our messages and codecs alone 0.5 (their RTF 30.5)"
        in row["lockstep_rtf.ratio_hosted_to_floor"]
    )
    hosted_agents = {**agents, "hosts": 2, "floor_json_n": 6, "ratio_to_json_floor": 2.0}
    row = by_key(table({"max_hosted_agents_50hz": hosted_agents}))
    assert "host stand-ins in our messages and codecs alone 2 (N 6)" in str(row)


def test_control_ratio_is_judged_against_the_same_exchange_and_an_old_result_is_not_judged():
    control = {
        "p50": 300.0,
        "p99": 600.0,
        "ratio_p50": 1.1,
        "ratio_p50_pingpong": 1.5,
        "floor": {"p50": 200.0, "p99": 400.0},
        "floor_exchange": {"p50": 273.0, "p99": 500.0},
    }
    row = by_key(table({"control_rtt_us": control}))["control_rtt_us"]
    assert "stand-in of the same exchange p50 273" in row and row.rstrip(" |").endswith("yes")
    assert "in our messages" not in row  # a result from before that stand-in
    control |= {"floor_exchange_json": {"p50": 290.0, "p99": 520.0}, "ratio_p50_json": 1.03}
    row = by_key(table({"control_rtt_us": control}))["control_rtt_us"]
    assert "in our messages p50 290 (ratio 1.03)" in row and row.rstrip(" |").endswith("yes")
    del control["floor_exchange"]
    row = by_key(table({"control_rtt_us": control}))["control_rtt_us"]
    assert "to the ping-pong" in row and row.rstrip(" |").endswith("-")


def test_the_search_steps_up_then_bisects_and_never_goes_below_a_lattice():
    from swarm.tools.bench.max_agents import Bisection

    search, limit, tried = Bisection((25, 50, 100), resolution=10), 37, []
    while (n := search.next()) is not None:
        tried.append(n)
        search.record(n, n <= limit)
    assert tried == [25, 50, 37, 43] and search.best == 37 and search.worst == 43
    small, tried = Bisection((3, 6), resolution=2), []
    while (n := small.next()) is not None:
        tried.append(n)
        small.record(n, False)
    assert tried == [3] and small.best == 0 and small.searched_up_to == 3
    whole = Bisection((3, 6), resolution=2)
    for n in (3, 6):
        assert whole.next() == n
        whole.record(n, True)
    assert whole.next() is None and whole.best == 6 and whole.worst is None


def test_the_search_repeats_its_edges_until_a_majority_agrees_and_reopens_on_a_flip():
    from swarm.tools.bench.max_agents import Bisection, ratio_range

    # a clean edge at 37: each edge is tried until 2 of 3 agree
    search, tried = Bisection((25, 50, 100), resolution=10, repeats=3), []
    while (n := search.next()) is not None:
        tried.append(n)
        search.record(n, n <= 37)
    assert tried == [25, 50, 37, 43, 37, 43] and (search.best, search.worst) == (37, 43)
    assert search.edge_votes() == [[37, 2, 2], [43, 0, 2]]
    # an edge that held once by chance: its repeats fail, the bisection reopens below it
    lucky = iter([True, False, False])
    search, tried = Bisection((25, 50, 100), resolution=10, repeats=3), []
    while (n := search.next()) is not None:
        tried.append(n)
        search.record(n, next(lucky) if n == 37 else n < 37)
    # (the tie after its first repeat is broken at once, before the search goes on)
    assert tried == [25, 50, 37, 43, 37, 37, 31, 31] and (search.best, search.worst) == (31, 37)
    assert search.confirmed(31) and search.confirmed(37)
    assert ratio_range(search, Bisection((25,), 10)) is None  # an open bracket
    floor = Bisection((40, 80), resolution=10)
    for n, held in ((40, True), (80, False), (60, False), (50, True), (55, False)):
        floor.record(n, held)
    assert (floor.best, floor.worst) == (50, 55)
    assert ratio_range(search, floor) == [round(31 / 55, 2), round(37 / 50, 2)]


def test_the_searches_take_turns_and_each_goes_first_in_turn():
    from swarm.tools.bench.max_agents import _turns

    assert [_turns(["real", "echo"], r) for r in range(3)] == [
        ["real", "echo"],
        ["echo", "real"],
        ["real", "echo"],
    ]
    three = [_turns(["real", "echo", "json"], r) for r in range(3)]
    assert [order[0] for order in three] == ["real", "echo", "json"]
    assert all(sorted(order) == ["echo", "json", "real"] for order in three)
    assert _turns(["real"], 5) == ["real"]


def test_start_up_pool_and_memory_rows_are_judged_against_their_goals():
    startup = {"up_s": 1.2, "up_cpu_s": 3.0, "help_s": 0.4, "python_s": 0.2}
    startup["met"] = {"up_s": True, "help_s": False}
    sweep = {"ratio": 5.5, "pool": 55.0, "fresh": 10.0, "ratio_per_run": 7.0, "what": "w"}
    case = {"mb_per_hour": 0.4, "stderr_mb_per_hour": 0.1, "mode": "wall"}
    case.update(window_s=600.0, rss_mb_window_end=70.0)
    rss = {"paper": case, "lattice": dict(case, mb_per_hour=1.5), "goal": 1.0}
    rows = by_key(
        table(
            {
                "startup_s": startup,
                "sweep_runs_per_min": sweep,
                "bridge_rss_growth_mb_per_hour": rss,
            }
        )
    )
    assert "**up 1.2 s**" in rows["startup_s"] and rows["startup_s"].rstrip(" |").endswith("no")
    assert rows["sweep_runs_per_min"].rstrip(" |").endswith("yes")
    sweep["long"] = {"runs": 24, "fresh": 40.0, "pool": 240.0, "ratio": 6.0}
    longer = by_key(table({"sweep_runs_per_min": sweep}))["sweep_runs_per_min"]
    assert "24 runs per sweep: 6×" in longer and "(pool 240 against fresh 40)" in longer
    memory = rows["bridge_rss_growth_mb_per_hour"]
    assert "paper: **0.4 ± 0.1 MB/h**" in memory and "lattice: **1.5" in memory
    assert memory.rstrip(" |").endswith("no")
    rss["lattice"]["mb_per_hour"] = 0.9
    rows = by_key(table({"bridge_rss_growth_mb_per_hour": rss}))
    assert rows["bridge_rss_growth_mb_per_hour"].rstrip(" |").endswith("yes")


def test_the_echo_floor_s_latency_is_counted_to_the_next_plant_step_as_the_bridge_counts_it():
    from swarm.tools.bench.max_agents import plant_steps_latency

    # 200 Hz plant: a 5 ms step. Answers 0.3, 4.9, 5.0 and 5.1 ms after the tick's measuring
    # are taken 1, 1, 1 and 2 steps later; the percentiles are the bridge's histogram's
    got = plant_steps_latency([300.0, 4900.0, 5000.0, 5100.0], plant_hz=200.0)
    assert 5000.0 <= got["p50"] <= 5050.0 and got["max"] == 10000.0
    assert 10000.0 <= got["p99"] <= 10000.0 * 1.01
    assert plant_steps_latency([], 200.0) == {}


def test_the_peer_rtf_row_judges_the_simulated_channel_against_its_stand_in():
    peer = {
        "ticks_per_s": 202.0,
        "floor_ticks_per_s": 277.0,
        "ratio_to_floor": 0.73,
        "goal_ratio": 0.8,
        "direct": {"ticks_per_s": 217.0, "floor_ticks_per_s": 254.0, "ratio_to_floor": 0.86},
    }
    row = by_key(table({"lockstep_peer_rtf": peer}))["lockstep_peer_rtf"]
    assert "**0.73**" in row and "direct carriage 0.86" in row
    assert "in our messages" not in row  # a file from before the third stand-in
    assert row.rstrip(" |").endswith("no")
    peer |= {"ratio_to_json_floor": 0.91, "floor_json_ticks_per_s": 222.0}
    peer["direct"]["ratio_to_json_floor"] = 0.95
    peer["simulated"] = {
        "bridge_cpu_us_per_tick": 1370.0,
        "floor_peer_cpu_us_per_tick": 704.0,
        "floor_json_peer_cpu_us_per_tick": 820.0,
        "agent_cpu_us_per_answer": 222.0,
        "floor_echo_cpu_us_per_answer": 106.0,
        "floor_json_echo_cpu_us_per_answer": 134.0,
    }
    row = by_key(table({"lockstep_peer_rtf": peer}))["lockstep_peer_rtf"]
    assert "in our messages and codecs alone 0.91 (its 222 ticks/s), direct 0.95" in row
    assert "the bridge 1.37e+03 a tick against the stand-ins' 704 and 820" in row, row
    assert row.rstrip(" |").endswith("no")  # judged against the opaque stand-in, as before


def test_the_twin_row_is_met_at_a_hundred_times_with_identical_verdicts_only():
    twin = {
        "map": "paper-fig1.yaml, 120 runs of 30 s (lockstep)",
        "twin_wall_s": 4.2,
        "process_map_wall_s": 430.0,
        "process_runs_timed": 4,
        "speedup_wall": 102.4,
        "speedup_cpu": 150.0,
        "verdicts_identical": True,
    }
    row = by_key(table({"sweep_twin_speedup": twin}))["sweep_twin_speedup"]
    assert "**102×** wall, 150× CPU" in row and "verdicts identical" in row
    assert row.rstrip(" |").endswith("yes")
    row = by_key(table({"sweep_twin_speedup": {**twin, "speedup_wall": 94.4}}))
    assert row["sweep_twin_speedup"].rstrip(" |").endswith("no")
    row = by_key(table({"sweep_twin_speedup": {**twin, "verdicts_identical": False}}))
    assert "NOT identical" in row["sweep_twin_speedup"]
    assert row["sweep_twin_speedup"].rstrip(" |").endswith("no")
