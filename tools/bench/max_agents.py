"""Benchmark `max_agents_50hz`: the largest hex lattice whose agents hold 50 Hz.

One trial runs N agents of `swarm make-config lattice --n N --shape hex` against a
real `swarm bridge` in wall-clock mode, for `settle + window` plant seconds:

- late ticks: from the agents' own statuses (about one a second each, cumulative
  `ticks`, `late_ticks`, `overruns`), read by an observer session. Per agent, the
  difference between its first status after `settle` and its last one in the
  window; a skipped deadline (overrun) counts as a late tick that never ran.
  "Late" is the schedule's own threshold: a tick that starts more than a tenth of
  a period (2 ms at 50 Hz) after its deadline.
- control latency: as the bridge measures it (its verdict's `control_latency_us`):
  wall time from measuring a control tick to taking a command computed from that
  measurement, over the whole run.
- baseline: a bare Python loop on the same schedule in this process during the
  window (`baseline_late_fraction`): what the machine itself allows.

N holds when late ticks are at most 1 % and the control p99 is under 20 ms. The
search steps N up (`steps`) until a trial fails, then bisects between the last
pass and the first failure down to `resolution`.

`max_agents_50hz` runs one `swarm agent` process per agent (the contract's key);
`max_hosted_agents_50hz` runs the same trials with the agents in `hosts` processes
of `swarm host`.

    python -m tools.bench.max_agents [--hosts H] [--n N ...]
"""

from __future__ import annotations

import json
import sys
import time
from typing import Optional

from tools.bench.procs import BenchError, Processes, status_spans

RATE_HZ = 50.0
LATE_LIMIT = 0.01  # fraction of ticks
LATENCY_LIMIT_US = 20_000.0  # control p99
JITTER = 0.05  # edge lengths: start near the lattice so the law works but nothing blows up


def lattice(n: int, rate_hz: float = RATE_HZ) -> dict:
    """The hex lattice of `n` agents, starting a little off its shape (seeded)."""
    import numpy as np

    from formation.lattice import lattice_config, lattice_positions

    config = lattice_config(n, "hex")
    rng = np.random.default_rng(n)
    places = np.array(lattice_positions(n, "hex")) + rng.normal(0.0, JITTER, (n, 2))
    config["initial"] = {"positions": {i + 1: [float(x), float(y)] for i, (x, y) in enumerate(places)}}
    config["rate_hz"] = rate_hz
    return config


def _status_counts(samples: list[tuple[float, bytes]], since: float, until: float) -> dict[int, tuple]:
    """Per agent: (ticks, late_ticks, overruns) of its first and last status in [since, until]."""
    spans = status_spans(payload for arrived, payload in samples if since <= arrived <= until)
    return {agent: tuple((s.ticks, s.late_ticks, s.overruns) for s in span) for agent, span in spans.items()}


def late_fraction(spans: dict[int, tuple]) -> tuple[Optional[float], int, int]:
    """(late fraction, late ticks, deadlines) summed over every agent's status span."""
    late = deadlines = 0
    for (ticks0, late0, over0), (ticks1, late1, over1) in spans.values():
        overruns = over1 - over0
        late += (late1 - late0) + overruns
        deadlines += (ticks1 - ticks0) + overruns
    return (late / deadlines if deadlines else None), late, deadlines


def trial(n: int, hosts: int = 0, settle: float = 2.0, window: float = 4.0,
          rate_hz: float = RATE_HZ) -> dict:
    """Run N agents for `settle + window` s; what they and the bridge measured."""
    import os

    import zenoh

    from runtime.keys import Keys
    from runtime.run_config import parse_config

    config = lattice(n, rate_hz)
    formation_config = parse_config(config)
    ids = list(range(1, n + 1))
    start_timeout = 60.0 + 0.5 * n  # every process imports numpy, pydantic and zenoh first
    statuses: list[tuple[float, bytes]] = []
    with Processes() as procs:
        path = procs.write_config(config, f"lattice-{n}.yaml")
        bridge = procs.bridge(path, "--duration", repr(settle + window), "--start-timeout", repr(start_timeout),
                              "--finish-grace", "3")
        observer = procs.observer(formation_config, bridge)
        channel = observer.declare_subscriber(Keys(bridge.run).every_status, zenoh.handlers.FifoChannel(1 << 16))
        cpu0 = os.times()
        if hosts:
            from agent.host import format_ids, split_ids

            children = [procs.command(["host", path, "--ids", format_ids(group), "--run", bridge.run,
                                       "--connect", bridge.endpoint])
                        for group in split_ids(ids, hosts)]
        else:
            children = list(procs.agents(path, ids, bridge).values())
        started, event = bridge.wait_event("start", timeout=start_timeout + 30)
        missing = event.get("missing") or []
        baseline = _Baseline(rate_hz, delay=settle, seconds=window)
        finished, _ = _wait_collecting(bridge, "finished", settle + window + 60, channel, statuses)
        procs.stop(children)
        _, verdict = _wait_collecting(bridge, "verdict", 30, channel, statuses)
        cpu1 = os.times()
    spans = _status_counts(statuses, started + settle, finished)
    fraction, late, deadlines = late_fraction(spans)
    latency = verdict["verdict"].get("control_latency_us") or {}
    wall = finished - started
    result = {
        "n": n,
        "processes": hosts or n,
        "late_fraction": None if fraction is None else round(fraction, 4),
        "late_ticks": late,
        "deadlines": deadlines,
        "agents_reporting": len(spans),
        "missing_at_start": len(missing),
        "control_p50_us": _round(latency.get("p50")),
        "control_p99_us": _round(latency.get("p99")),
        "control_max_us": _round(latency.get("max")),
        "bridge_overruns": verdict["verdict"].get("bridge_overruns"),
        # a bare Python loop on the same 50 Hz schedule in this process, during the window
        "baseline_late_fraction": _late_share(baseline.result(), rate_hz),
        "wall_s": round(wall, 2),
        # children's CPU (user + sys) from their start to their exit, over the run's wall time
        "cpu_cores_children": round((cpu1.children_user + cpu1.children_system
                                     - cpu0.children_user - cpu0.children_system) / max(wall, 1e-9), 2),
    }
    result["holds"] = holds(result, n)
    return result


class _Baseline:
    """The sleep loop of `loop_lateness_us` on its own thread, `delay` s from now."""

    def __init__(self, rate_hz: float, delay: float, seconds: float):
        import threading

        self.samples: list[float] = []
        self._thread = threading.Thread(target=self._run, args=(rate_hz, delay, seconds), daemon=True)
        self._thread.start()

    def _run(self, rate_hz: float, delay: float, seconds: float) -> None:
        import threading

        from tools.bench.runtime import _sleep_loop_lateness

        time.sleep(delay)
        _sleep_loop_lateness(rate_hz, seconds, self.samples, threading.Event())

    def result(self) -> list[float]:
        self._thread.join(5.0)
        return self.samples


def _late_share(lateness_us: list[float], rate_hz: float) -> Optional[float]:
    """Share of ticks later than the schedule's threshold (a tenth of a period)."""
    if not lateness_us:
        return None
    from runtime.clock import late_threshold

    threshold_us = late_threshold(rate_hz) * 1e6
    return round(sum(1 for x in lateness_us if x > threshold_us) / len(lateness_us), 4)


def holds(result: dict, n: int) -> bool:
    return (result["late_fraction"] is not None and result["late_fraction"] <= LATE_LIMIT
            and result["control_p99_us"] is not None and result["control_p99_us"] < LATENCY_LIMIT_US
            and result["agents_reporting"] == n and result["missing_at_start"] == 0)


def _round(value) -> Optional[float]:
    return None if value is None else round(float(value), 1)


def _wait_collecting(bridge, kind: str, timeout: float, channel, statuses: list) -> tuple[float, dict]:
    """Wait for the bridge's `kind` event, meanwhile stamping every status that arrives."""
    deadline = time.monotonic() + timeout
    while True:
        while (sample := channel.try_recv()) is not None:
            statuses.append((time.monotonic(), sample.payload.to_bytes()))
        for stamped in bridge.drain_events():
            event = stamped[1]
            if event.get("event") == kind:
                return stamped
            if event.get("event") == "eof":
                raise BenchError(f"the bridge exited (status {bridge.popen.wait()}) before a {kind!r} event")
        if time.monotonic() > deadline:
            raise BenchError(f"the bridge sent no {kind!r} event within {timeout:g} s")
        time.sleep(0.01)


def search(hosts: int = 0, steps=(25, 50, 100, 150, 200, 300), resolution: int = 10,
           budget_s: float = 1200.0, **trial_args) -> dict:
    """The largest N that holds: step up until a failure, then bisect. Every trial is kept."""
    began = time.monotonic()
    trials: list[dict] = []

    def run(n: int) -> bool:
        result = trial(n, hosts=hosts, **trial_args)
        trials.append(result)
        return result["holds"]

    best, worst = 0, None
    for n in steps:
        if time.monotonic() - began > budget_s:
            break
        if run(n):
            best = n
        else:
            worst = n
            break
    while worst is not None and worst - best > resolution and time.monotonic() - began < budget_s:
        middle = (best + worst) // 2
        if run(middle):
            best = middle
        else:
            worst = middle
    return {
        "n": best,
        "first_failing_n": worst,
        "searched_up_to": max(steps) if worst is None else worst,
        "rate_hz": RATE_HZ,
        "criteria": {"late_fraction_max": LATE_LIMIT, "control_p99_us_below": LATENCY_LIMIT_US},
        "hosts": hosts or None,
        "trials": trials,
        "search_s": round(time.monotonic() - began, 1),
    }


def max_agents(steps=(25, 50, 100, 150, 200, 300), **args) -> dict:
    """`max_agents_50hz`: one `swarm agent` process per agent."""
    return {"max_agents_50hz": search(hosts=0, steps=steps, **args)}


def max_hosted_agents(hosts: int = 2, steps=(100, 200, 400, 600, 800, 1000), **args) -> dict:
    """`max_hosted_agents_50hz`: the agents in `hosts` `swarm host` processes."""
    return {"max_hosted_agents_50hz": search(hosts=hosts, steps=steps, resolution=50, **args)}


if __name__ == "__main__":
    import argparse

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--hosts", type=int, default=0)
    parser.add_argument("--n", type=int, nargs="*", help="run just these trials")
    args = parser.parse_args()
    if args.n:
        for n in args.n:
            print(json.dumps(trial(n, hosts=args.hosts)), flush=True)
    else:
        out = max_hosted_agents(args.hosts) if args.hosts else max_agents()
        print(json.dumps(out, indent=2))
    sys.exit(0)
