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
pass and the first failure down to `resolution`; then each of those two edges is
tried again until 2 of 3 trials agree (`repeats`, `edge_votes`), and an edge that
flips reopens the bisection.

The floor (`floor_n`, `ratio_to_floor`): the same search over raw echo processes
(`floor_trial`, `tools.bench.echo_floor`) with the same message sizes, rate,
durations and criteria, its trials alternating with the real ones, and which of the
two goes first alternating too. `ratio_range`: the ratio's bracket from the two
searches' edges (each N lies between its last pass and its first failure). The wire's
own floor (`floor_json_n`, `ratio_to_json_floor`): a third search over echoes (or host
stand-ins) in our own messages and codecs (`floor_trial(n, codecs=True)`), the three
taking turns, each going first in turn.

`max_agents_50hz` runs one `swarm agent` process per agent (the contract's key);
`max_hosted_agents_50hz` runs the same trials with the agents in `hosts` processes
of `swarm host`, against a floor of as many host stand-ins (`floor_trial(n, hosts)`).

    python -m swarm.tools.bench.max_agents [--hosts H] [--n N ... [--floor]]
"""

from __future__ import annotations

import json
import math
import sys
import time
from typing import Optional

from swarm.runtime import bridge_events
from swarm.tools.bench.procs import BenchError, Processes, status_spans

RATE_HZ = 50.0
LATE_LIMIT = 0.01  # fraction of ticks
LATENCY_LIMIT_US = 20_000.0  # control p99
JITTER = 0.05  # edge lengths: start near the lattice so the law works but nothing blows up


def lattice(n: int, rate_hz: float = RATE_HZ) -> dict:
    """The hex lattice of `n` agents, starting a little off its shape (seeded)."""
    import numpy as np

    from swarm.formation.lattice import lattice_config, lattice_positions

    config = lattice_config(n, "hex")
    rng = np.random.default_rng(n)
    places = np.array(lattice_positions(n, "hex")) + rng.normal(0.0, JITTER, (n, 2))
    config["initial"] = {
        "positions": {i + 1: [float(x), float(y)] for i, (x, y) in enumerate(places)}
    }
    config["rate_hz"] = rate_hz
    return config


def _status_counts(
    samples: list[tuple[float, bytes]], since: float, until: float
) -> dict[int, tuple]:
    """Per agent: (ticks, late_ticks, overruns) of its first and last status in [since, until]."""
    spans = status_spans(payload for arrived, payload in samples if since <= arrived <= until)
    return {
        agent: tuple((s.ticks, s.late_ticks, s.overruns) for s in span)
        for agent, span in spans.items()
    }


def late_fraction(spans: dict[int, tuple]) -> tuple[Optional[float], int, int]:
    """(late fraction, late ticks, deadlines) summed over every agent's status span."""
    late = deadlines = 0
    for (ticks0, late0, over0), (ticks1, late1, over1) in spans.values():
        overruns = over1 - over0
        late += (late1 - late0) + overruns
        deadlines += (ticks1 - ticks0) + overruns
    return (late / deadlines if deadlines else None), late, deadlines


def trial(
    n: int, hosts: int = 0, settle: float = 2.0, window: float = 4.0, rate_hz: float = RATE_HZ
) -> dict:
    """Run N agents for `settle + window` s; what they and the bridge measured."""
    import os

    import zenoh

    from swarm.runtime.keys import Keys
    from swarm.runtime.run_config import parse_config
    from swarm.tools.bench.echo_floor import cpu_split
    from swarm.tools.bench.load import load_record, snapshot

    before = snapshot()
    config = lattice(n, rate_hz)
    formation_config = parse_config(config)
    ids = list(range(1, n + 1))
    start_timeout = 60.0 + 0.5 * n  # every process imports numpy, pydantic and zenoh first
    statuses: list[tuple[float, bytes]] = []
    with Processes() as procs:
        path = procs.write_config(config, f"lattice-{n}.yaml")
        bridge = procs.bridge(
            path,
            "--duration",
            repr(settle + window),
            "--start-timeout",
            repr(start_timeout),
            "--finish-grace",
            "3",
        )
        observer = procs.observer(formation_config, bridge)
        channel = observer.declare_subscriber(
            Keys(bridge.run).every_status, zenoh.handlers.FifoChannel(1 << 16)
        )
        cpu0 = os.times()
        if hosts:
            from swarm.agent.host import format_ids, split_ids
            from swarm.tools.flags.table import argv

            children = [
                procs.command(
                    argv(
                        "host",
                        path,
                        ids=format_ids(group),
                        run=bridge.run,
                        connect=[bridge.endpoint],
                    )
                )
                for group in split_ids(ids, hosts)
            ]
        else:
            children = list(procs.agents(path, ids, bridge).values())
        started, event = bridge.wait_event(bridge_events.Start, timeout=start_timeout + 30)
        cpu_at_start = cpu_split(bridge.popen, children)
        missing = event.missing or []
        baseline = _Baseline(rate_hz, delay=settle, seconds=window)
        finished, _ = _wait_collecting(
            bridge, bridge_events.Finished, settle + window + 60, channel, statuses
        )
        cpu_at_end = cpu_split(bridge.popen, children)
        procs.stop(children)
        _, verdict = _wait_collecting(bridge, bridge_events.Verdict, 30, channel, statuses)
        cpu1 = os.times()
    load_now = snapshot()
    spans = _status_counts(statuses, started + settle, finished)
    fraction, late, deadlines = late_fraction(spans)
    latency = verdict.verdict.get("control_latency_us") or {}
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
        "bridge_overruns": verdict.verdict.get("bridge_overruns"),
        # a bare Python loop on the same 50 Hz schedule in this process, during the window
        "baseline_late_fraction": _late_share(baseline.result(), rate_hz),
        "wall_s": round(wall, 2),
        # children's CPU (user + sys) from their start to their exit, over the run's wall time
        "cpu_cores_children": round(
            (cpu1.children_user + cpu1.children_system - cpu0.children_user - cpu0.children_system)
            / max(wall, 1e-9),
            2,
        ),
    }
    result.update(where_the_time_goes(verdict.verdict, cpu_at_start, cpu_at_end, wall, n, rate_hz))
    result.update(load_record(before, load_now))
    result["holds"] = holds(result, n)
    return result


def where_the_time_goes(verdict: dict, cpu0, cpu1, wall: float, n: int, rate_hz: float) -> dict:
    """The bridge's and the agents' CPU per agent and control tick, from the run's start
    to its finish, and the zenoh puts a second of the run's measurements and commands
    (the bridge's count of each; statuses, ~1 Hz per agent, left out)."""
    ticks = wall * rate_hz * n  # agent control ticks of the run
    rows = (verdict.get("per_agent") or {}).values()
    puts = sum(row.get("sense_sent") or 0 for row in rows) + sum(
        row.get("sent") or 0 for row in rows
    )
    return {
        "bridge_cpu_us_per_agent_tick": _round((cpu1[0] - cpu0[0]) / ticks * 1e6)
        if ticks
        else None,
        "agents_cpu_us_per_agent_tick": _round((cpu1[1] - cpu0[1]) / ticks * 1e6)
        if ticks
        else None,
        "zenoh_puts_per_s": _round(puts / wall) if wall > 0 else None,
    }


class _Baseline:
    """The sleep loop of `loop_lateness_us` on its own thread, `delay` s from now."""

    def __init__(self, rate_hz: float, delay: float, seconds: float):
        import threading

        self.samples: list[float] = []
        self._thread = threading.Thread(
            target=self._run, args=(rate_hz, delay, seconds), daemon=True
        )
        self._thread.start()

    def _run(self, rate_hz: float, delay: float, seconds: float) -> None:
        import threading

        from swarm.tools.bench.runtime import sleep_loop_lateness

        time.sleep(delay)
        sleep_loop_lateness(rate_hz, seconds, self.samples, threading.Event())

    def result(self) -> list[float]:
        self._thread.join(5.0)
        return self.samples


def _late_share(lateness_us: list[float], rate_hz: float) -> Optional[float]:
    """Share of ticks later than the schedule's threshold (a tenth of a period)."""
    if not lateness_us:
        return None
    from swarm.runtime.clock import late_threshold

    threshold_us = late_threshold(rate_hz) * 1e6
    return round(sum(1 for x in lateness_us if x > threshold_us) / len(lateness_us), 4)


def holds(result: dict, n: int) -> bool:
    return (
        result["late_fraction"] is not None
        and result["late_fraction"] <= LATE_LIMIT
        and result["control_p99_us"] is not None
        and result["control_p99_us"] < LATENCY_LIMIT_US
        and result["agents_reporting"] == n
        and result["missing_at_start"] == 0
    )


def _round(value) -> Optional[float]:
    return None if value is None else round(float(value), 1)


def _wait_collecting(
    bridge, kind: type[bridge_events.Event], timeout: float, channel, statuses: list
) -> tuple[float, bridge_events.Event]:
    """Wait for the bridge's `kind` event, meanwhile stamping every status that arrives."""
    deadline = time.monotonic() + timeout
    while True:
        while (sample := channel.try_recv()) is not None:
            statuses.append((time.monotonic(), sample.payload.to_bytes()))
        for stamped in bridge.drain_events():
            event = stamped[1]
            if isinstance(event, kind):
                return stamped
            if isinstance(event, bridge_events.Ended):
                raise BenchError(
                    f"the bridge exited (status {bridge.popen.wait()}) before a {kind.name!r} event"
                )
        if time.monotonic() > deadline:
            raise BenchError(f"the bridge sent no {kind.name!r} event within {timeout:g} s")
        time.sleep(0.01)


class Bisection:
    """The search for the largest N that holds: step up through `steps` until a trial
    fails, then bisect between the last pass and the first failure down to `resolution`,
    never below `lowest` (a lattice has at least 3 agents).

    `repeats` (odd): once the bisection has closed in, its two edges (the last pass and
    the first failure) are tried again until each has a majority of `repeats` trials
    the same way. A single trial near the edge passes or fails by chance (a 4 s window
    judged on its p99), so one search's N moved by a step or two between runs; the
    majority is as hard to pass as one trial is in expectation, only less noisy. An edge
    that flips reopens the bisection around it. `repeats=1` is the plain search.

        while (n := search.next()) is not None:
            search.record(n, trial(n)["holds"])
    """

    def __init__(self, steps, resolution: int, lowest: int = 3, repeats: int = 1):
        self.steps = list(steps)
        self.resolution = resolution
        self.lowest = lowest
        self.repeats = max(1, repeats)
        self.best = 0
        self.worst: Optional[int] = None
        self.votes: dict[int, list[bool]] = {}  # N -> every trial's holds, in order
        self._step = 0

    def next(self) -> Optional[int]:
        """The next N to try, or None when the search is done."""
        for n, votes in self.votes.items():
            if 2 * sum(votes) == len(votes) and not self.confirmed(n):
                return n  # a tie decides nothing: break it before searching on
        if self.worst is None:
            if self._step < len(self.steps):
                return self.steps[self._step]
            return self._unconfirmed()
        middle = (self.best + self.worst) // 2
        if self.worst - self.best <= self.resolution or middle < self.lowest:
            return self._unconfirmed()
        return middle

    def _unconfirmed(self) -> Optional[int]:
        """The edge still short of a majority of `repeats` trials: the last pass first."""
        for n in (self.best, self.worst):
            if n and not self.confirmed(n):
                return n
        return None

    def confirmed(self, n: int) -> bool:
        votes = self.votes.get(n, [])
        majority = self.repeats // 2 + 1
        passes = sum(votes)
        return passes >= majority or len(votes) - passes >= majority

    def holds(self, n: int) -> bool:
        """N's verdict so far: the majority of its trials (the latest on a tie, which
        `next` breaks at once)."""
        votes = self.votes[n]
        passes = sum(votes)
        return votes[-1] if 2 * passes == len(votes) else 2 * passes > len(votes)

    def record(self, n: int, holds: bool) -> None:
        if self.worst is None and self._step < len(self.steps) and n == self.steps[self._step]:
            self._step += 1
        self.votes.setdefault(n, []).append(bool(holds))
        failing = [m for m in self.votes if not self.holds(m)]
        self.worst = min(failing) if failing else None
        passing = [m for m in self.votes if self.holds(m)]
        passing = [m for m in passing if self.worst is None or m < self.worst]
        self.best = max(passing, default=0)

    @property
    def searched_up_to(self) -> int:
        return max(self.steps) if self.worst is None else self.worst

    def edge_votes(self) -> list[list[int]]:
        """[N, trials that held, trials] of the last pass and the first failure."""
        return [
            [n, sum(self.votes[n]), len(self.votes[n])]
            for n in (self.best, self.worst)
            if n and n in self.votes
        ]


class _Search:
    """One Bisection, its trials and the time they took, within a budget."""

    def __init__(self, run_trial, steps, resolution: int, budget_s: float, repeats: int = 1):
        self.bisection = Bisection(steps, resolution, repeats=repeats)
        self.run_trial = run_trial
        self.budget_s = budget_s
        self.spent = 0.0
        self.trials: list[dict] = []
        self.out_of_time = False

    def pending(self) -> bool:
        """True while the search has a trial to run and the time for it."""
        if self.bisection.next() is None:
            return False
        if self.spent > self.budget_s:
            self.out_of_time = True
            return False
        return True

    def step(self) -> bool:
        """Run the next trial; False when the search is done or out of time."""
        if not self.pending():
            return False
        n = self.bisection.next()
        began = time.monotonic()
        result = self.run_trial(n)
        self.spent += time.monotonic() - began
        self.trials.append(result)
        self.bisection.record(n, result["holds"])
        return True

    def summary(self) -> dict:
        return {
            "n": self.bisection.best,
            "first_failing_n": self.bisection.worst,
            "searched_up_to": self.bisection.searched_up_to,
            "trials": self.trials,
            "search_s": round(self.spent, 1),
            # the edges' trials ([N, held, trials]) and whether the budget cut the search
            "edge_votes": self.bisection.edge_votes(),
            "out_of_time": self.out_of_time,
        }


def _criteria() -> dict:
    return {"late_fraction_max": LATE_LIMIT, "control_p99_us_below": LATENCY_LIMIT_US}


def floor_trial(
    n: int,
    hosts: int = 0,
    settle: float = 2.0,
    window: float = 4.0,
    rate_hz: float = RATE_HZ,
    codecs: bool = False,
) -> dict:
    """A trial of N raw echo processes (`tools.bench.echo_floor`, the wall pattern) on the
    same lattice's message sizes, rate and durations, judged by the same criteria.
    `hosts`: the N agents' stand-ins in that many host stand-ins instead (the floor of
    `max_hosted_agents_50hz`): each a pure-zenoh process answering its agents'
    measurements on their own keys, as they land, in zenoh's batches. `codecs`: the echoes
    (or host stand-ins) and the peer in our own messages and codecs (`tools.bench.echo_floor`).

    A tick is late when it starts more than a tenth of a period after its trigger, the
    measurement's arrival as zenoh's receive thread hands it over. The echo's tick is its
    handler on that very thread, so the late ticks are those that never ran: measurements
    never answered and deadlines the bridge-like peer skipped (`EchoFloor.wall`).
    `late_fraction_from_put` (not a criterion) also counts handlers that ran over a tenth
    of a period after the put.

    The control latency is timed as the bridge times it. The bridge takes commands at its
    plant steps (`plant_hz`), and counts from when it measured the tick to the plant step
    that takes the command, in a `LogHistogram`. So each answer here counts from its
    tick's first put to the next plant step of an ideal bridge (never late) whose steps
    start with that put (`plant_steps_latency`). The raw round trips are kept beside
    (`round_trip_p50_us`, `round_trip_p99_us`): a peer taking each answer as it arrives
    would see those.
    """
    from swarm.runtime.run_config import parse_config
    from swarm.tools.bench.echo_floor import EchoFloor
    from swarm.tools.bench.load import load_record, snapshot
    from swarm.tools.bench.zenoh_floor import percentiles_us

    before = snapshot()
    config = parse_config(lattice(n, rate_hz))
    start_timeout = 60.0 + 0.5 * n
    with EchoFloor(
        config, "wall", start_timeout=start_timeout, hosts=hosts, codecs=codecs
    ) as floor:
        measured = floor.wall(rate_hz, settle, window) if floor.started == n else None
    result: dict = {"n": n, "processes": hosts or n, "missing_at_start": n - floor.started}
    if measured is None:
        result.update(late_fraction=None, control_p99_us=None, agents_reporting=0)
    else:
        trips = measured["round_trips_us"]
        raw = percentiles_us([us * 1e3 for us in trips]) if trips else {}
        latency = plant_steps_latency(measured["since_measured_us"], config.plant_hz)
        deadlines = measured["deadlines"]
        result.update(
            late_fraction=round(measured["late"] / deadlines, 4) if deadlines else None,
            late_fraction_from_put=(
                round(measured["late_from_put"] / deadlines, 4) if deadlines else None
            ),
            late_ticks=measured["late"],
            deadlines=deadlines,
            agents_reporting=measured["agents_reporting"],
            control_p50_us=latency.get("p50"),
            control_p99_us=latency.get("p99"),
            control_max_us=latency.get("max"),
            round_trip_p50_us=raw.get("p50"),
            round_trip_p99_us=raw.get("p99"),
            skipped_deadlines=measured["skipped_deadlines"],
            echo_cpu_us_per_answer=measured["echo_cpu_us_per_answer"],
            peer_cpu_us_per_agent_tick=measured["peer_cpu_us_per_agent_tick"],
        )
    result.update(load_record(before, snapshot()))
    result["holds"] = holds(result, n)
    return result


def plant_steps_latency(since_measured_us: list[float], plant_hz: float) -> dict:
    """p50, p99 and max (µs) of answers that came `since_measured_us` after their tick was
    measured, each taken at the next plant step of a bridge stepping at `plant_hz` from
    that moment, as `sim_bridge.drivers.WallDriver` counts its control latency."""
    from swarm.runtime.histogram import LogHistogram

    if not since_measured_us:
        return {}
    step_us = 1e6 / plant_hz
    histogram = LogHistogram()
    for us in since_measured_us:
        histogram.add(max(1, math.ceil(us / step_us - 1e-9)) * step_us * 1e-6)
    return {k: round(v, 1) for k, v in histogram.summary_us().items() if k != "samples"}


def max_agents(
    steps=(25, 50, 100, 150, 200, 300),
    resolution: int = 10,
    budget_s: float = 1200.0,
    floor: bool = True,
    floor_budget_s: float = 900.0,
    repeats: int = 3,
    json_floor: bool = True,
    **trial_args,
) -> dict:
    """`max_agents_50hz`: one `swarm agent` process per agent; with `floor`, the same search
    over raw echo processes (`floor_trial`), its trials alternating with the real ones, and
    with `json_floor` too, a third over echoes in our own messages and codecs
    (`floor_trial(..., codecs=True)`), with the floor's budget. `repeats`: each search's
    edges are tried until a majority of that many agree (`Bisection`)."""
    searches = (steps, resolution, budget_s, floor, floor_budget_s, trial_args, repeats)
    return {"max_agents_50hz": _paired(0, *searches, json_floor=floor and json_floor)}


def _paired(
    hosts,
    steps,
    resolution,
    budget_s,
    floor,
    floor_budget_s,
    trial_args,
    repeats=1,
    json_floor: bool = False,
) -> dict:
    """The real search and, with `floor`, the floor's (and with `json_floor` the floor's in
    our own messages), their trials taking turns, and which goes first rotating too: the
    load drifts over a search (other work, the page cache, the previous trial's exits),
    and a fixed order would hand one side every first slot. Each side's edges are
    repeated (`repeats`) while the others' trials still interleave, so a drift lands on
    all of them."""
    real = _Search(
        lambda n: trial(n, hosts=hosts, **trial_args), steps, resolution, budget_s, repeats
    )
    echo = _Search(
        lambda n: floor_trial(n, hosts=hosts, **trial_args),
        steps,
        resolution,
        floor_budget_s,
        repeats,
    )
    sides = [real, echo] if floor else [real]
    if json_floor:
        in_messages = _Search(
            lambda n: floor_trial(n, hosts=hosts, codecs=True, **trial_args),
            steps,
            resolution,
            floor_budget_s,
            repeats,
        )
        sides.append(in_messages)
    round_ = 0
    while any([side.step() for side in _turns(sides, round_)]):
        round_ += 1
    summary = real.summary()
    result = {
        **{k: summary[k] for k in ("n", "first_failing_n", "searched_up_to")},
        "rate_hz": RATE_HZ,
        "criteria": _criteria(),
        "hosts": hosts or None,
        "trials": summary["trials"],
        "search_s": summary["search_s"],
        "repeats": real.bisection.repeats,
        "edge_votes": summary["edge_votes"],
    }
    if floor:
        floor_n = echo.bisection.best
        result["floor_n"] = floor_n
        result["ratio_to_floor"] = round(summary["n"] / floor_n, 2) if floor_n else None
        result["ratio_range"] = ratio_range(real.bisection, echo.bisection)
        result["floor"] = echo.summary()
    if json_floor:
        json_n = in_messages.bisection.best
        result["floor_json_n"] = json_n
        result["ratio_to_json_floor"] = round(summary["n"] / json_n, 2) if json_n else None
        result["json_floor"] = in_messages.summary()
    return result


def _turns(sides: list, round_: int) -> list:
    """The order of one round: rotated by one each round (with two sides, reversed)."""
    shift = round_ % len(sides)
    return sides[shift:] + sides[:shift]


def ratio_range(real: Bisection, floor: Bisection) -> Optional[list[float]]:
    """[low, high] of the ratio the two searches' brackets allow: each edge lies between
    its last pass and its first failure, so at a resolution of 10 near N = 100 one ratio
    alone is only known to about ±0.1 (None when a bracket is open)."""
    if not (real.best and floor.best and real.worst and floor.worst):
        return None
    return [round(real.best / floor.worst, 2), round(real.worst / floor.best, 2)]


def max_hosted_agents(
    hosts: int = 2,
    steps=(25, 50, 100, 200, 400, 600, 800, 1000),
    resolution: int = 10,
    budget_s: float = 1200.0,
    floor: bool = True,
    floor_budget_s: float = 600.0,
    repeats: int = 1,
    json_floor: bool = True,
    **trial_args,
) -> dict:
    """`max_hosted_agents_50hz`: the agents in `hosts` `swarm host` processes; with
    `floor`, the same search over as many host stand-ins (`floor_trial(n, hosts)`), and
    with `json_floor` too, a third over host stand-ins in our own messages and codecs."""
    searches = (steps, resolution, budget_s, floor, floor_budget_s, trial_args, repeats)
    result = _paired(hosts, *searches, json_floor=floor and json_floor)
    return {"max_hosted_agents_50hz": result}


if __name__ == "__main__":
    import argparse

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--hosts", type=int, default=0)
    parser.add_argument("--n", type=int, nargs="*", help="run just these trials")
    parser.add_argument("--floor", action="store_true", help="with --n: the floor's trials too")
    args = parser.parse_args()
    if args.n:
        for n in args.n:
            print(json.dumps(trial(n, hosts=args.hosts)), flush=True)
            if args.floor:
                print(json.dumps(floor_trial(n, hosts=args.hosts)), flush=True)
    else:
        out = max_hosted_agents(args.hosts) if args.hosts else max_agents()
        print(json.dumps(out, indent=2))
    from swarm.runtime.exit_codes import EXIT_OK

    sys.exit(EXIT_OK)
