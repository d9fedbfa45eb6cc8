"""Benchmark `bridge_rss_growth_mb_per_hour`: how fast the bridge's resident memory grows.

Three runs through real processes (tools/bench/procs.py):
- `paper`: configs/paper-fig1.yaml in wall-clock mode, one `swarm agent` process per agent;
- `paper_recording`: the same, recording the run to MCAP (`--record`), as `swarm up --record`
  and sweeps do: what the recorder keeps shows here and only here;
- `lattice_1000_hosts_4`: configs/lattice-1000.yaml in lockstep (wall-clock at 1,000 agents
  falls behind on small machines, and a run that falls behind queues messages, which is
  not growth of the bridge), the agents in 4 `swarm host` processes.

After the plant starts and a warm-up (imports, zenoh buffers, first allocations), the
bridge's VmRSS is read from /proc every `SAMPLE_EVERY` s over the window, and a least
squares line is fitted through all the samples. Reported: the slope in MB per hour with
its standard error (a slope within a few standard errors of 0 is no measurable growth), the
same per hour of plant time (lockstep runs faster or slower than real time),
the samples, the resident memory at the window's start, end and maximum, the plant time
covered, and the load average before and after. Durations: tools/bench/settings.py.

    python -m swarm.tools.bench.bridge_rss [--case paper|paper_recording|lattice] [--warmup S]
        [--window S]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import time
from pathlib import Path
from typing import Optional

from swarm.runtime import bridge_events
from swarm.tools.bench.settings import PAPER, ROOT, RSS_WARMUP_S, RSS_WINDOW_S

SAMPLE_EVERY = 0.5  # wall s
START_TIMEOUT = 600.0  # wall s for every agent to join (1,000 agents on a loaded machine)
LOCKSTEP_TIMEOUT = 30.0  # wall s without an answer before the bridge declares an agent dead
GOAL_MB_PER_HOUR = 1.0
CASES = {
    "paper": {"config": PAPER, "lockstep": False, "hosts": 0},
    "paper_recording": {"config": PAPER, "lockstep": False, "hosts": 0, "record": True},
    "lattice_1000_hosts_4": {
        "config": ROOT / "configs" / "lattice-1000.yaml",
        "lockstep": True,
        "hosts": 4,
    },
}


def rss_mb(pid: int) -> Optional[float]:
    """The resident memory of process `pid` (MB), or None once it is gone."""
    try:
        with open(f"/proc/{pid}/status") as handle:
            for line in handle:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024
    except OSError:
        return None
    return None


def fit_slope(samples: list[tuple[float, float]]) -> tuple[float, float]:
    """Least squares slope through (t, y) samples, and its standard error (y per t)."""
    n = len(samples)
    if n < 3:
        raise ValueError("a slope needs at least 3 samples")
    t_mean = sum(t for t, _ in samples) / n
    y_mean = sum(y for _, y in samples) / n
    stt = sum((t - t_mean) ** 2 for t, _ in samples)
    if stt == 0:
        raise ValueError("the samples span no time")
    slope = sum((t - t_mean) * (y - y_mean) for t, y in samples) / stt
    intercept = y_mean - slope * t_mean
    residual = sum((y - intercept - slope * t) ** 2 for t, y in samples)
    return slope, math.sqrt(residual / (n - 2) / stt)


def measure(
    case: str,
    warmup: float = RSS_WARMUP_S,
    window: float = RSS_WINDOW_S,
    spec: Optional[dict] = None,
) -> dict:
    """One run: `case` names one of CASES, or `spec` gives its config, mode and hosts."""
    from swarm.agent.host import format_ids, split_ids
    from swarm.runtime.run_config import load_config
    from swarm.tools.bench.procs import Processes

    spec = spec or CASES[case]
    config = load_config(spec["config"])
    lockstep = ["--lockstep"] if spec["lockstep"] else []
    # long enough never to end by itself: the window ends the run
    duration = 1e6 if spec["lockstep"] else warmup + window + 60.0
    load_before = round(os.getloadavg()[0], 2)
    with Processes() as procs:
        path = procs.write_config(config)
        record = ["--record", str(procs.directory / "run.mcap")] if spec.get("record") else []
        bridge = procs.bridge(
            path,
            *record,
            "--duration",
            repr(duration),
            "--start-timeout",
            repr(START_TIMEOUT),
            "--lockstep-timeout",
            repr(LOCKSTEP_TIMEOUT),
            *lockstep,
        )
        ids = list(config.agent_ids)
        if spec["hosts"]:
            for group in split_ids(ids, spec["hosts"]):
                procs.command(
                    [
                        "host",
                        path,
                        "--ids",
                        format_ids(group),
                        "--run",
                        bridge.run,
                        "--connect",
                        bridge.endpoint,
                        *lockstep,
                    ]
                )
        else:
            procs.agents(path, ids, bridge, *lockstep)
        bridge.wait_event(bridge_events.Start, START_TIMEOUT + 60)
        pid = bridge.popen.pid
        began = time.monotonic()
        started_mb = rss_mb(pid)
        samples: list[tuple[float, float]] = []
        plant_t: list[float] = []
        while (now := time.monotonic() - began) < warmup + window:
            mb = rss_mb(pid)
            if mb is None:
                raise RuntimeError(f"the bridge exited during the {case} run")
            if now >= warmup:
                samples.append((now, mb))
            for _, event in bridge.drain_events():
                if isinstance(event, bridge_events.Progress) and now >= warmup:
                    plant_t.append(float(event.t))
            time.sleep(SAMPLE_EVERY)
        os.killpg(pid, signal.SIGTERM)  # the verdict says whether the run kept up
        _, verdict = bridge.wait_event(bridge_events.Verdict, 60)
    verdict = verdict.verdict or {}
    slope, error = fit_slope(samples)
    growth = slope * 3600
    window_s = samples[-1][0] - samples[0][0]
    plant_s = plant_t[-1] - plant_t[0] if len(plant_t) > 1 else None
    return {
        "mb_per_hour": round(growth, 2),
        "stderr_mb_per_hour": round(error * 3600, 2),
        "met": growth < GOAL_MB_PER_HOUR,
        "config": str(Path(spec["config"]).resolve().relative_to(ROOT)),
        "mode": "lockstep" if spec["lockstep"] else "wall",
        "recording": bool(spec.get("record")),
        "agents": len(ids),
        "hosts": spec["hosts"],
        "warmup_s": warmup,
        "window_s": round(window_s, 1),
        "samples": len(samples),
        "rss_mb_at_start": None if started_mb is None else round(started_mb, 1),
        "rss_mb_window_start": round(samples[0][1], 1),
        "rss_mb_window_end": round(samples[-1][1], 1),
        "rss_mb_max": round(max(mb for _, mb in samples), 1),
        "plant_s_in_window": None if plant_s is None else round(plant_s, 2),
        # lockstep runs faster (or slower) than real time: the growth per hour of plant time
        "mb_per_plant_hour": round(growth * window_s / plant_s, 2) if plant_s else None,
        "control_ticks": verdict.get("samples"),
        "bridge_overruns": verdict.get("bridge_overruns"),
        "realtime": (verdict.get("realtime") or {}).get("assessment"),
        "load_average_before": load_before,
        "load_average_after": round(os.getloadavg()[0], 2),
        "cores": os.cpu_count(),
    }


def bridge_rss_growth(
    cases=tuple(CASES), warmup: float = RSS_WARMUP_S, window: float = RSS_WINDOW_S
) -> dict:
    results = {case: measure(case, warmup, window) for case in cases}
    for row in results.values():
        row["loaded"] = max(row["load_average_before"], row["load_average_after"]) > row["cores"]
    return {"bridge_rss_growth_mb_per_hour": {**results, "goal": GOAL_MB_PER_HOUR}}


def run() -> dict:
    return bridge_rss_growth()


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--case",
        choices=[*CASES, "lattice"],
        action="append",
        help="one of the runs (default: both)",
    )
    parser.add_argument("--warmup", type=float, default=RSS_WARMUP_S)
    parser.add_argument("--window", type=float, default=RSS_WINDOW_S)
    args = parser.parse_args()
    chosen = [
        ("lattice_1000_hosts_4" if case == "lattice" else case) for case in args.case or CASES
    ]
    print(json.dumps(bridge_rss_growth(chosen, args.warmup, args.window), indent=2))
