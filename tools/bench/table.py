"""The figures of a `swarm bench --json` result as a Markdown table, against the goals.

    python -m swarm.tools.bench.table benchmarks/results-2026-12-15.json

One row per contract key: what is measured, the goal, the measured value (with its
baseline from the same run where there is one) and whether the goal is met. The
goals are those of the performance issue; a key that is missing from the file is
listed as not run. A row named `key.field` judges one field of the figure `key`.
A figure taken while the machine's 1-minute load exceeded its CPUs (`"loaded": true`,
`tools.bench.load`) carries a `⚠ load L` mark: L is the higher of the loads before and
after it.
"""

from __future__ import annotations

import json
import sys
from typing import Callable, Optional


def _fmt(value, digits: int = 3) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.{digits}g}" if abs(value) < 1e5 else f"{value:.3g}"
    return str(value)


def _us(value) -> str:
    return "-" if value is None else (f"{value:,.0f}" if value >= 100 else f"{value:.3g}")


def _pct(value) -> str:
    return "-" if value is None else f"{100 * value:.2g} %"


def _zenoh(r: dict) -> tuple[str, Optional[bool]]:
    return f"p50 {_us(r['p50'])} µs, p99 {_us(r['p99'])} µs", None


def _control(r: dict) -> tuple[str, Optional[bool]]:
    floor = r["floor"]
    exchange = r.get("floor_exchange")
    if exchange is None:  # a result from before the stand-in of the same exchange
        text = (
            f"p50 {_us(r['p50'])} µs, p99 {_us(r['p99'])} µs; ping-pong in the same run p50 "
            f"{_us(floor['p50'])}, p99 {_us(floor['p99'])}: ratio_p50 {_fmt(r['ratio_p50'])} "
            "to the ping-pong"
        )
        return text, None
    text = (
        f"p50 {_us(r['p50'])} µs, p99 {_us(r['p99'])} µs; stand-in of the same exchange p50 "
        f"{_us(exchange['p50'])}, p99 {_us(exchange['p99'])}: "
        f"**ratio_p50 {_fmt(r['ratio_p50'])}**"
        f"; ping-pong p50 {_us(floor['p50'])} (ratio {_fmt(r.get('ratio_p50_pingpong'))})"
    )
    wire = r.get("floor_exchange_json")
    if wire is not None:  # the stand-in in our own messages and codecs
        text += f"; in our messages p50 {_us(wire['p50'])} (ratio {_fmt(r['ratio_p50_json'])})"
    return text, r["ratio_p50"] <= 1.2


def _lateness(r: dict) -> tuple[str, Optional[bool]]:
    base = r["baseline_sleep_loop"]
    text = (
        f"**p99 {_us(r['p99'])} µs**, p50 {_us(r['p50'])}, max {_us(r['max'])}; bare sleep loop "
        f"p99 {_us(base['p99'])}, max {_us(base['max'])}; {_pct(r['late_fraction'])} of ticks late"
    )
    return text, r["p99"] <= 1000


def _max_agents(r: dict) -> tuple[str, Optional[bool]]:
    trials = ", ".join(
        f"N {t['n']}: late {_pct(t['late_fraction'])} (bare loop {_pct(t.get('baseline_late_fraction'))}),"
        f" control p99 {_fmt(t['control_p99_us'] / 1000)} ms"
        for t in r["trials"]
    )
    return f"**{r['n']}** (first failing N {r['first_failing_n']}; {trials})", r["n"] >= 100


def _rtf(r: dict) -> tuple[str, Optional[bool]]:
    text = (
        f"**{_fmt(r['rtf'])}** ({_fmt(r['rtf_recording'])} recording); "
        f"bound from one floor round trip per tick {_fmt(r['rtf_bound_from_floor'])}"
    )
    return text, r["rtf"] >= 20


def _not_in(r: dict, field: str) -> Optional[tuple[str, Optional[bool]]]:
    return None if r.get(field) is not None else (f"not in this result (no `{field}`)", None)


def _rtf_hosted(r: dict) -> tuple[str, Optional[bool]]:
    missing = _not_in(r, "ratio_hosted_to_floor")
    if missing:
        return missing
    text = (
        f"**{_fmt(r['ratio_hosted_to_floor'])}** (RTF {_fmt(r['hosted_rtf'])} in "
        f"{r['hosts']} host(s) against the host stand-ins' {_fmt(r['floor_hosted_rtf'])}; "
        f"CPU µs: the bridge {_fmt(r.get('hosted_bridge_cpu_us_per_tick'))} a tick against "
        f"the stand-in's {_fmt(r.get('floor_hosted_peer_cpu_us_per_tick'))}, an agent "
        f"{_fmt(r.get('hosted_agent_cpu_us_per_answer'))} an answer against "
        f"{_fmt(r.get('floor_hosted_echo_cpu_us_per_answer'))}{_hosted_wire(r)})"
    )
    return text, None


def _hosted_wire(r: dict) -> str:
    if r.get("ratio_hosted_to_json_floor") is None:  # the wire's own floor (older results: none)
        return ""
    return (
        f"; against the host stand-ins in our messages and codecs alone "
        f"{_fmt(r['ratio_hosted_to_json_floor'])} (their RTF {_fmt(r.get('floor_json_hosted_rtf'))})"
    )


def _rtf_floor(r: dict) -> tuple[str, Optional[bool]]:
    missing = _not_in(r, "ratio_to_floor")
    if missing:
        return missing
    bracket = r.get("ratio_range")  # the rounds' own ratios (older results: none)
    rounds = f"; rounds between {_fmt(bracket[0])} and {_fmt(bracket[1])}" if bracket else ""
    cpu = ""
    if r.get("bridge_cpu_us_per_tick") is not None:  # where the time goes (older results: none)
        cpu = (
            f"; CPU µs: the bridge {_fmt(r['bridge_cpu_us_per_tick'])} a tick against the "
            f"stand-in's {_fmt(r.get('floor_peer_cpu_us_per_tick'))}, an agent "
            f"{_fmt(r.get('agent_cpu_us_per_answer'))} an answer against an echo's "
            f"{_fmt(r.get('floor_echo_cpu_us_per_answer'))}"
        )
    wire = ""
    if r.get("ratio_to_json_floor") is not None:  # the wire's own floor (older results: none)
        wire = (
            f"; against the same exchange in our messages and codecs alone "
            f"{_fmt(r['ratio_to_json_floor'])} (its RTF {_fmt(r.get('floor_json_rtf'))})"
        )
    text = (
        f"**{_fmt(r['ratio_to_floor'])}** (RTF {_fmt(r['rtf'])} against the stand-in's "
        f"{_fmt(r['floor_rtf'])}, {r['agents']} agents, alternating{rounds}; one message a "
        f"tick for all: {_fmt(r.get('floor_batched_rtf'))}{wire}{cpu})"
    )
    return text, r["ratio_to_floor"] >= 0.9


def _agents_floor(r: dict) -> tuple[str, Optional[bool]]:
    missing = _not_in(r, "floor_n")
    if missing:
        return missing
    floor = r.get("floor") or {}
    hosts = r.get("hosts")
    what = f"agents in {hosts} pure-zenoh host stand-ins" if hosts else "raw echo processes"
    bracket = r.get("ratio_range")  # from the two searches' edges (older results: none)
    within = f"; between {_fmt(bracket[0])} and {_fmt(bracket[1])}" if bracket else ""
    wire = ""
    if "floor_json_n" in r:  # the wire's own floor (older results: none)
        stand_ins = "host stand-ins" if hosts else "echoes"
        wire = (
            f"; against {stand_ins} in our messages and codecs alone "
            f"{_fmt(r.get('ratio_to_json_floor'))} (N {r['floor_json_n']})"
        )
    text = (
        f"**{_fmt(r['ratio_to_floor'])}** (N {r['n']} against {r['floor_n']} {what}; "
        f"first failing echo N {floor.get('first_failing_n')}{within}{wire})"
    )
    return text, None if r["ratio_to_floor"] is None else r["ratio_to_floor"] >= 0.9


def _load_mark(r: dict) -> str:
    from swarm.tools.bench.load import load_max

    if not (isinstance(r, dict) and r.get("loaded")):
        return ""
    load = load_max(r)
    return " ⚠ load" if load is None else f" ⚠ load {load:.1f}"


def _peer_rtf(r: dict) -> tuple[str, Optional[bool]]:
    direct = r.get("direct") or {}
    text = (
        f"**{_fmt(r['ratio_to_floor'])}** ({_fmt(r['ticks_per_s'])} ticks/s against the "
        f"stand-in's {_fmt(r['floor_ticks_per_s'])}, simulated channel); direct carriage "
        f"{_fmt(direct.get('ratio_to_floor'))} ({_fmt(direct.get('ticks_per_s'))} against "
        f"{_fmt(direct.get('floor_ticks_per_s'))})"
    )
    simulated = r.get("simulated") or {}
    if r.get("ratio_to_json_floor") is not None:  # files from before the third stand-in lack it
        text += (
            f"; against the same exchange in our messages and codecs alone "
            f"{_fmt(r['ratio_to_json_floor'])} (its {_fmt(r['floor_json_ticks_per_s'])} ticks/s), "
            f"direct {_fmt(direct.get('ratio_to_json_floor'))}; CPU µs: the bridge "
            f"{_fmt(simulated.get('bridge_cpu_us_per_tick'))} a tick against the stand-ins' "
            f"{_fmt(simulated.get('floor_peer_cpu_us_per_tick'))} and "
            f"{_fmt(simulated.get('floor_json_peer_cpu_us_per_tick'))} in our messages, an agent "
            f"{_fmt(simulated.get('agent_cpu_us_per_answer'))} an answer against "
            f"{_fmt(simulated.get('floor_echo_cpu_us_per_answer'))} and "
            f"{_fmt(simulated.get('floor_json_echo_cpu_us_per_answer'))}"
        )
    return text, r["ratio_to_floor"] >= r.get("goal_ratio", 0.8)


def _offline(r: dict) -> tuple[str, Optional[bool]]:
    text = (
        f"**{_fmt(r['lattice_1000'])}** on the 1,000-agent lattice ({_fmt(r['ratio_lattice'])}× a Python loop); "
        f"8 starts at once {_fmt(r['lattice_1000_x8'])}; 4,000-sample triangle batch "
        f"{_fmt(r['triangle_batch_4000'])}"
    )
    return text, r["lattice_1000"] >= 2e7


def _mcap(r: dict) -> tuple[str, Optional[bool]]:
    """Met by the ratio to `json.dumps` in the same run (tools/bench/mcap.py says why)."""
    ratio = r.get("vs_json_dumps")
    if ratio is None:  # a file from before the ratio was reported
        ratio = r["value"] / r["baseline"]["json_dumps_us_per_msg"]
    return (
        f"**{_fmt(ratio)}× json.dumps**, **{_fmt(r['value'])} µs/msg** ({r['workload']}; "
        f"json.dumps alone {_fmt(r['baseline']['json_dumps_us_per_msg'])} µs)"
    ), ratio <= 1.0


def _startup(r: dict) -> tuple[str, Optional[bool]]:
    text = (
        f"**up {_fmt(r['up_s'])} s** (CPU of every process {_fmt(r.get('up_cpu_s'))} s), "
        f"**--help {_fmt(r['help_s'])} s**; `python -c pass` {_fmt(r.get('python_s'))} s"
    )
    met = r.get("met") or {}
    return text, None if not met else all(met.values())


def _sweep_pool(r: dict) -> tuple[str, Optional[bool]]:
    text = (
        f"**{_fmt(r['ratio'])}×** (pool {_fmt(r['pool'])} against fresh {_fmt(r['fresh'])} runs "
        f"a minute; per run {_fmt(r.get('ratio_per_run'))}×; {r['what']})"
    )
    long = r.get("long")
    if long:
        text += (
            f"; {long['runs']} runs per sweep: {_fmt(long['ratio'])}× "
            f"(pool {_fmt(long['pool'])} against fresh {_fmt(long['fresh'])})"
        )
    return text, r["ratio"] >= r.get("goal_ratio", 5.0)


def _sweep_twin(r: dict) -> tuple[str, Optional[bool]]:
    identical = r.get("verdicts_identical")
    text = (
        f"**{_fmt(r['speedup_wall'])}×** wall, {_fmt(r.get('speedup_cpu'))}× CPU (the twin "
        f"{_fmt(r['twin_wall_s'])} s against {_fmt(r['process_map_wall_s'])} s of processes, "
        f"estimated from {r.get('process_runs_timed')} timed runs; {r.get('map')}; verdicts "
        f"{'identical' if identical else 'NOT identical'})"
    )
    return text, bool(identical) and r["speedup_wall"] >= 100


def _sweep_cluster(r: dict) -> tuple[str, Optional[bool]]:
    overhead = r.get("overhead_ms") or {}
    text = (
        f"local `--pool` {_fmt(r['local_pool_jobs1'])} (`--jobs 2` {_fmt(r['local_pool_jobs2'])}); "
        f"**cluster of 1 worker {_fmt(r['cluster_1_worker'])}, of 2 {_fmt(r['cluster_2_workers'])}** "
        f"runs a minute; overhead {_fmt(overhead.get('median'))} ms per run ({r['what']})"
    )
    return text, None


def _bridge_rss(r: dict) -> tuple[str, Optional[bool]]:
    cases = [(name, c) for name, c in r.items() if isinstance(c, dict) and "mb_per_hour" in c]
    text = "; ".join(
        f"{name}: **{_fmt(c['mb_per_hour'])} ± {_fmt(c.get('stderr_mb_per_hour'))} MB/h** "
        f"({c['mode']}, {_fmt(c['window_s'])} s window, {_fmt(c['rss_mb_window_end'])} MB)"
        for name, c in cases
    )
    goal = r.get("goal", 1.0)
    return text, bool(cases) and all(c["mb_per_hour"] < goal for _, c in cases)


ROWS: list[tuple[str, str, str, Callable[[dict], tuple[str, Optional[bool]]]]] = [
    ("zenoh_rtt_us", "raw zenoh ping-pong on loopback (the floor)", "baseline", _zenoh),
    (
        "control_rtt_us",
        "measurement publish -> its command's arrival",
        "ratio_p50 <= 1.2",
        _control,
    ),
    ("loop_lateness_us", "agent tick lateness, 10 agents at 100 Hz", "p99 <= 1000 µs", _lateness),
    ("max_agents_50hz", "largest N of agent processes holding 50 Hz", ">= 100", _max_agents),
    (
        "max_agents_50hz.ratio_to_floor",
        "that N over the N of raw echo processes, same criteria",
        ">= 0.9",
        _agents_floor,
    ),
    (
        "max_hosted_agents_50hz",
        "the same, agents in 2 `swarm host` processes",
        "(no goal; >= 100 to match)",
        _max_agents,
    ),
    (
        "max_hosted_agents_50hz.ratio_to_floor",
        "that N over the N of pure-zenoh host stand-ins on the same keys, same criteria",
        ">= 0.9",
        _agents_floor,
    ),
    ("lockstep_rtf", "real-time factor, paper formation, 100 Hz lockstep", ">= 20", _rtf),
    (
        "lockstep_rtf.ratio_to_floor",
        "that RTF over the stand-in of the same exchange",
        ">= 0.9",
        _rtf_floor,
    ),
    (
        "lockstep_rtf.ratio_hosted_to_floor",
        "the same formation in `swarm host` processes, over host stand-ins on the same keys",
        "(no goal yet)",
        _rtf_hosted,
    ),
    (
        "lockstep_peer_rtf",
        "lockstep peer mode, paper formation at 100 Hz, over the stand-in of the same exchange",
        ">= 0.8",
        _peer_rtf,
    ),
    ("offline_agent_steps_per_s", "offline simulator, agent-steps/s", ">= 2e7", _offline),
    (
        "mcap_us_per_msg",
        "recording cost per message, over `json.dumps` of the same records",
        "<= 1.0× (5 µs on the developers' machine)",
        _mcap,
    ),
    (
        "startup_s",
        "`swarm up` of the paper formation to the plant's first step; `swarm --help`",
        "<= 1.5 s; <= 0.3 s",
        _startup,
    ),
    (
        "sweep_twin_speedup",
        "a delay × loss map by the twin against the same map in processes, wall time",
        ">= 100×, verdicts identical",
        _sweep_twin,
    ),
    (
        "sweep_runs_per_min",
        "`swarm sweep --pool` runs a minute against fresh processes, same sweep",
        ">= 5×",
        _sweep_pool,
    ),
    (
        "sweep_cluster_runs_per_min",
        "`swarm sweep --pool --cluster local:N` runs a minute, N = 1, 2, against local `--pool`",
        "(no goal; the gain stops at the cores)",
        _sweep_cluster,
    ),
    (
        "bridge_rss_growth_mb_per_hour",
        "the bridge's resident memory growth after warm-up",
        "< 1 MB/h",
        _bridge_rss,
    ),
]


def table(results: dict) -> str:
    lines = ["| key | what | goal | measured | met |", "|---|---|---|---|---|"]
    for key, what, goal, describe in ROWS:
        figure = key.split(".")[0]
        if figure not in results:
            lines.append(f"| `{key}` | {what} | {goal} | not run | - |")
            continue
        text, met = describe(results[figure])
        text += _load_mark(results[figure])
        lines.append(
            f"| `{key}` | {what} | {goal} | {text} | {'-' if met is None else ('yes' if met else 'no')} |"
        )
    return "\n".join(lines)


if __name__ == "__main__":
    with open(sys.argv[1]) as handle:
        print(table(json.load(handle)))
