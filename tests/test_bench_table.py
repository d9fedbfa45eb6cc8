"""`python -m tools.bench.table`: a bench result as the Markdown table of benchmarks/README.md."""

from __future__ import annotations

from tools.bench.table import ROWS, table


def test_every_contract_key_gets_a_row_and_a_missing_one_says_not_run():
    text = table({"zenoh_rtt_us": {"p50": 60.0, "p99": 300.0}})
    rows = text.splitlines()[2:]
    assert len(rows) == len(ROWS)
    assert "p50 60 µs, p99 300 µs" in rows[0]
    assert all("not run" in row for row in rows[1:])


def test_a_goal_is_met_or_not_by_the_measured_value():
    lockstep = {"rtf": 25.0, "rtf_recording": 19.0, "rtf_bound_from_floor": 150.0}
    mcap = {"value": 6.1, "workload": "w", "baseline": {"json_dumps_us_per_msg": 6.5}}
    rows = {row.split("|")[1].strip(" `"): row for row in table({"lockstep_rtf": lockstep,
                                                                 "mcap_us_per_msg": mcap}).splitlines()[2:]}
    assert rows["lockstep_rtf"].rstrip(" |").endswith("yes")
    assert rows["mcap_us_per_msg"].rstrip(" |").endswith("no")
