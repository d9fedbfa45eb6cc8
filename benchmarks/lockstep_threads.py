"""Where a lockstep tick's CPU goes, by process and thread: one run of `lockstep_rtf`'s
kind (the paper formation at 100 Hz, 200 Hz plant, a bridge and ten agent processes, no
recording), with the bridge's CPU per tick split by thread (`/proc/PID/task/*/stat` over
a window in mid-run; "main" is the bridge loop's thread, the others are named as zenoh and
zenoh-python name them), the agents' CPU per tick, the bridge's voluntary context
switches per tick, and the verdict's `tick_exchange_us` (from the tick's put to its last
answer).

    python benchmarks/lockstep_threads.py [PLANT_SECONDS] [--window S]

Used for benchmarks/README.md, "The lockstep bridge's tick" (2026-12-24, issue 30).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from collections import defaultdict

from swarm.formation.config import with_overrides
from swarm.runtime import bridge_events
from swarm.tools.bench.procs import Processes
from swarm.tools.bench.settings import paper_config

TICKS = os.sysconf("SC_CLK_TCK")


def thread_cpu(pid: int, part: slice = slice(11, 13)) -> dict[str, tuple[str, float]]:
    """tid -> (its name, CPU seconds so far: user + system, or the `part` of them)."""
    out = {}
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            with open(f"/proc/{pid}/task/{tid}/stat") as f:
                stat = f.read()
        except OSError:
            continue  # ended since the listing
        name = stat[stat.index("(") + 1 : stat.rindex(")")]
        fields = stat[stat.rindex(")") + 2 :].split()
        out[tid] = (name, sum(int(field) for field in fields[part]) / TICKS)
    return out


def voluntary_switches(pid: int, tid: str) -> int:
    with open(f"/proc/{pid}/task/{tid}/status") as f:
        for line in f:
            if line.startswith("voluntary_ctxt_switches"):
                return int(line.split()[1])
    return 0


def process_cpu(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        stat = f.read()
    fields = stat[stat.rindex(")") + 2 :].split()
    return (int(fields[11]) + int(fields[12])) / TICKS


def _agent_threads(processes) -> dict[str, tuple[float, float]]:
    """Thread name -> (user, system) CPU seconds so far, summed over the agent processes."""
    out: dict[str, list[float]] = defaultdict(lambda: [0.0, 0.0])
    for process in processes:
        pid = process.pid
        for i, part in enumerate((slice(11, 12), slice(12, 13))):
            for tid, (name, cpu) in thread_cpu(pid, part).items():
                out["main" if tid == str(pid) else name][i] += cpu
    return {name: (user, system) for name, (user, system) in out.items()}


def run(seconds: float, window: float) -> dict:
    config = with_overrides(paper_config(), rate_hz=100.0, plant_hz=200.0)
    with Processes() as procs:
        path = procs.write_config(config)
        bridge = procs.bridge(
            path, "--lockstep", "--duration", repr(seconds), "--start-timeout", "60"
        )
        agents = procs.agents(path, range(1, 11), bridge, "--lockstep")
        started, _ = bridge.wait_event(bridge_events.Start, timeout=90)
        pid = bridge.popen.pid
        time.sleep(0.3)  # past the start
        t0, cpu0, switches0 = time.monotonic(), thread_cpu(pid), voluntary_switches(pid, str(pid))
        agents0 = sum(process_cpu(p.pid) for p in agents.values())
        agent_threads0 = _agent_threads(agents.values())
        time.sleep(window)
        t1, cpu1, switches1 = time.monotonic(), thread_cpu(pid), voluntary_switches(pid, str(pid))
        agents1 = sum(process_cpu(p.pid) for p in agents.values())
        agent_threads1 = _agent_threads(agents.values())
        finished, event = bridge.wait_event(bridge_events.Finished, timeout=seconds * 50 + 60)
        procs.stop(agents.values())
        _, verdict = bridge.wait_event(bridge_events.Verdict, timeout=30)
    plant = float(event.t or seconds)
    ticks_per_s = plant * config.rate_hz / (finished - started)
    ticks = ticks_per_s * (t1 - t0)  # in the window
    by_thread: dict[str, float] = defaultdict(float)
    for tid, (name, cpu) in cpu1.items():
        by_thread["main" if tid == str(pid) else name] += cpu - cpu0.get(tid, (name, 0.0))[1]
    exchange = verdict.verdict.get("tick_exchange_us", {})
    return {
        "rtf": round(plant / (finished - started), 2),
        "ticks_per_s": round(ticks_per_s, 1),
        "bridge_us_per_tick": round(sum(by_thread.values()) / ticks * 1e6),
        "bridge_threads_us_per_tick": {
            name: round(cpu / ticks * 1e6)
            for name, cpu in sorted(by_thread.items(), key=lambda kv: -kv[1])
            if cpu > 0
        },
        "agents_us_per_tick": round((agents1 - agents0) / ticks * 1e6),
        # each agent's CPU a tick by thread ("main": its Python main thread), user / system
        "agent_threads_us_per_tick": {
            name: [
                round(
                    (agent_threads1[name][i] - agent_threads0.get(name, (0, 0))[i])
                    / ticks
                    / len(agents)
                    * 1e6,
                    1,
                )
                for i in (0, 1)
            ]
            for name in sorted(agent_threads1, key=lambda n: -sum(agent_threads1[n]))
            if sum(agent_threads1[name]) > sum(agent_threads0.get(name, (0, 0)))
        },
        "main_voluntary_switches_per_tick": round((switches1 - switches0) / ticks, 2),
        "tick_exchange_us": {k: exchange.get(k) for k in ("p50", "p99")},
        "load_1min": os.getloadavg()[0],
    }


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("seconds", type=float, nargs="?", default=100.0, help="plant seconds")
    parser.add_argument("--window", type=float, default=3.0, help="wall seconds measured")
    args = parser.parse_args()
    print(json.dumps(run(args.seconds, args.window)))
