"""Benchmarks of the networked runtime, each against a baseline measured in the same run.

- `control_rtt_us`: one real `swarm agent --lockstep` process; this process plays the
  bridge with the bridge's own bus (`ZenohBridgeBus`, lockstep mode) and times each
  measurement from its publish to the arrival of the command computed from it (the
  agent answers the tick that follows the measurement). Interleaved in blocks with
  two floors, same transport settings: the stand-in of this same exchange
  (`tools.bench.echo_floor`, one echo process: a measurement of the real size and a
  tick out, a command back, answered on zenoh's receive thread), which `ratio_p50`
  and `ratio_p99` compare with; and the zenoh ping-pong (`tools.bench.zenoh_floor`,
  one 64-byte message each way), `ratio_p50_pingpong`.
- `loop_lateness_us`: the paper formation at 100 Hz, 10 real agent processes and a
  real bridge in wall-clock mode. Each agent stamps every measurement as zenoh hands
  it over and counts, per tick, how long after its trigger (that arrival, or a
  deadline) the tick started, in a histogram it publishes in its statuses
  (`lateness_hist`, buckets `runtime.clock.LATENESS_EDGES_US`); the window's ticks
  are the difference between each agent's first and last status in it. Percentiles
  are bucket upper edges, so they never understate. Baseline: a bare Python loop on
  an absolute-deadline schedule, in this process, at the same time.
- `max_agents_50hz`: see `tools.bench.max_agents`.
- `lockstep_rtf`: the paper formation at 100 Hz in lockstep, plant seconds per wall
  second between the bridge's "start" and "finished" events; with and without
  recording. Floors, alternating with the runs without recording in `rounds`: the
  stand-in of the same exchange with the same N (`floor_rtf`, `ratio_to_floor`), and
  of a cheaper one, one message a tick carrying every measurement
  (`floor_batched_rtf`), both as ticks per wall second over `rate_hz`
  (`tools.bench.echo_floor`). Also one ping-pong round trip per tick
  (`rtf_bound_from_floor`), a bound no lockstep runtime can pass. Each round also runs
  the agents in `HOSTED` `swarm host` processes (`hosted_rtf`) and the stand-in of that
  exchange, as many host processes answering each tick in one pass
  (`floor_hosted_rtf`, `ratio_hosted_to_floor`).

- `lockstep_peer_rtf`: the paper formation at 100 Hz in lockstep peer mode, ticks per wall
  second, against the stand-in of the same exchange (`tools.bench.echo_floor` patterns
  `peer`, `peer_direct`), alternating in rounds, for the simulated channel and for direct
  carriage (docs/exchange.md "Speed").

    python -m swarm.tools.bench.runtime control_rtt|loop_lateness|lockstep_rtf|lockstep_peer_rtf
"""

from __future__ import annotations

import json
import math
import os
import secrets
import sys
import threading
import time
from typing import Optional

from swarm.runtime import bridge_events
from swarm.runtime.clock import LATENESS_EDGES_US, histogram_percentile
from swarm.tools.bench.procs import BenchError, Processes, status_spans
from swarm.tools.bench.settings import paper_config

CONTROL_AGENT = 3  # a triangle agent: its law needs two neighbours, the common case
# lockstep_rtf's hosted side: the paper formation's ten agents in one `swarm host`, the
# fastest way to run it in lockstep (benchmarks/README.md, "A host's pass in one write")
HOSTED = 1


def _percentiles(values_us, keys=(50, 99)) -> dict:
    import numpy as np

    values = np.asarray(values_us, dtype=float)
    if values.size == 0:
        return {f"p{k}": None for k in keys} | {"max": None, "samples": 0}
    out = {f"p{k}": round(float(np.percentile(values, k)), 1) for k in keys}
    out["max"] = round(float(values.max()), 1)
    out["samples"] = int(values.size)
    return out


# ---- control_rtt_us -------------------------------------------------------------------------


class ControlPeer:
    """This process as the bridge (real bridge bus, lockstep) and one real lockstep agent."""

    def __init__(self, procs: Processes, config, agent: int = CONTROL_AGENT):
        from swarm.formation.graph import Formation
        from swarm.runtime.keys import Keys
        from swarm.runtime.messages import SenseEncoder
        from swarm.runtime.session import (
            LOOPBACK_ANY_PORT,
            bound_endpoints,
            loopback_first,
            open_session,
            zenoh_config,
        )
        from swarm.sim_bridge.bridge_bus import ZenohBridgeBus
        from swarm.sim_bridge.sensors import Sensors

        formation = Formation(config)
        self.agent = agent
        self.run = f"bench-control-{secrets.token_hex(3)}"
        self.session = open_session(
            zenoh_config(config.transport, "bridge", listen=[LOOPBACK_ANY_PORT])
        )
        procs.sessions.append(self.session)
        endpoint = loopback_first(bound_endpoints(self.session))
        self.bus = ZenohBridgeBus(self.session, Keys(self.run), [agent], lockstep=True)
        sensors = Sensors(formation, config.seed)
        self.encoder = SenseEncoder(sensors.neighbours[agent])
        # a realistic measurement: the agent and its parents at their target places
        target = formation.target
        flat = sensors.measure(target)
        lo, hi = sensors.rows[agent]
        self.values = flat[2 * lo : 2 * hi].tolist()
        path = procs.write_config(config, "control.yaml")
        procs.command(
            [
                "agent",
                path,
                "--id",
                str(agent),
                "--run",
                self.run,
                "--connect",
                endpoint,
                "--lockstep",
            ]
        )
        deadline = time.monotonic() + 30.0
        while (agent, True) not in self.bus.take_liveliness():
            if time.monotonic() > deadline:
                raise BenchError("control_rtt: the agent did not come up within 30 s")
            time.sleep(0.01)
        self.tick = 0
        self.round_trips(200)  # warm-up

    def round_trips(self, n: int) -> list[int]:
        from swarm.runtime.messages import decode_cmd, encode_tick

        bus, clock = self.bus, time.perf_counter_ns
        out = []
        for _ in range(n):
            tick = self.tick
            self.tick += 1
            t = tick * 0.01
            sense = self.encoder.encode(tick, t, self.values)
            tick_payload = encode_tick(tick, t)
            start = clock()
            bus.publish_sense(self.agent, sense)
            bus.publish_tick(tick_payload)
            while True:
                items = bus.wait_cmds(1, 2.0)
                end = clock()
                if not items:
                    raise BenchError(f"control_rtt: no command for tick {tick} within 2 s")
                cmd = decode_cmd(items[0][1])
                if cmd.seq == tick:
                    break
            if cmd.sense_seq != tick:
                raise BenchError(
                    f"control_rtt: the command of tick {tick} used measurement {cmd.sense_seq}"
                )
            out.append(end - start)
        return out


def control_rtt(rounds: int = 3000, blocks: int = 6) -> dict:
    """`control_rtt_us` with `ratio_p50` to the stand-in of the same exchange,
    `ratio_p50_json` to that stand-in in our own messages and codecs (the tick and the
    measurement decoded, the command `encode_cmd`'s: what the wire alone costs), and
    `ratio_p50_pingpong` to the ping-pong, all measured in the same run (interleaved)."""
    from swarm.tools.bench.echo_floor import EchoFloor
    from swarm.tools.bench.zenoh_floor import FloorPeer, percentiles_us

    config = paper_config()
    per_block = max(1, rounds // blocks)
    control_ns: list[int] = []
    floor_ns: list[int] = []
    exchange_ns: list[int] = []
    json_ns: list[int] = []
    with (
        Processes() as procs,
        FloorPeer(config.transport) as floor,
        EchoFloor(config, "lockstep", ids=[CONTROL_AGENT]) as exchange,
        EchoFloor(config, "lockstep", ids=[CONTROL_AGENT], codecs=True) as in_messages,
    ):
        peer = ControlPeer(procs, config)
        exchange.round_trips(200)  # warm-up, as the agent had
        in_messages.round_trips(200)
        for _ in range(blocks):
            floor_ns += floor.round_trips(per_block)
            exchange_ns += exchange.round_trips(per_block)
            json_ns += in_messages.round_trips(per_block)
            control_ns += peer.round_trips(per_block)
        floor_cpu = floor.cpu_per_round_trip_us()
    control = percentiles_us(control_ns)
    base = percentiles_us(floor_ns)
    same = percentiles_us(exchange_ns)
    wire = percentiles_us(json_ns)
    control["ratio_p50"] = round(control["p50"] / same["p50"], 2)
    control["ratio_p99"] = round(control["p99"] / same["p99"], 2)
    control["ratio_p50_json"] = round(control["p50"] / wire["p50"], 2)
    control["ratio_p99_json"] = round(control["p99"] / wire["p99"], 2)
    control["ratio_p50_pingpong"] = round(control["p50"] / base["p50"], 2)
    control["ratio_p99_pingpong"] = round(control["p99"] / base["p99"], 2)
    control["floor"] = base | {"cpu_us_per_round_trip": floor_cpu}
    control["floor_exchange"] = same
    control["floor_exchange_json"] = wire
    control["lowlatency"] = config.transport.lowlatency
    control["zenoh_runtime"] = os.environ.get("ZENOH_RUNTIME")
    return {"control_rtt_us": control}


# ---- loop_lateness_us ------------------------------------------------------------------------


def sleep_loop_lateness(
    rate_hz: float, seconds: float, out: list[float], stop: threading.Event
) -> None:
    """The baseline: a bare loop on the agents' own absolute-deadline schedule."""
    from swarm.runtime.clock import FixedRateSchedule, sleep_until

    schedule = FixedRateSchedule(rate_hz, time.monotonic())
    end = time.monotonic() + seconds
    while not stop.is_set() and time.monotonic() < end:
        if not sleep_until(schedule.next_deadline, time.monotonic, stop.is_set):
            return
        out.append(schedule.begin_tick(time.monotonic()) * 1e6)


def _window_histogram(payloads: list[bytes]) -> tuple[list[int], int, int, int]:
    """(lateness histogram, ticks, late ticks, measured ticks) between each agent's first
    and last status among `payloads`, summed over the agents."""
    counts = [0] * (len(LATENESS_EDGES_US) + 1)
    ticks = late = measured = 0
    for begin, end in status_spans(payloads).values():
        if not len(begin.lateness_hist) == len(end.lateness_hist) == len(counts):
            continue
        counts = [c + b - a for c, a, b in zip(counts, begin.lateness_hist, end.lateness_hist)]
        ticks += end.ticks - begin.ticks
        late += end.late_ticks - begin.late_ticks
        measured += end.measured_ticks - begin.measured_ticks
    return counts, ticks, late, measured


def _drain(subscriber) -> list:
    out = []
    while True:
        sample = subscriber.try_recv()
        if sample is None:
            return out
        out.append(sample)


def loop_lateness(
    agents: int = 10, rate_hz: float = 100.0, seconds: float = 6.0, settle: float = 1.5
) -> dict:
    import zenoh

    from swarm.formation.config import with_overrides
    from swarm.runtime.keys import Keys

    base = paper_config()
    config = with_overrides(base, rate_hz=rate_hz, plant_hz=max(base.plant_hz, 2 * rate_hz))
    ids = list(range(1, min(agents, len(config.triangles) + 2) + 1))
    baseline: list[float] = []
    with Processes() as procs:
        path = procs.write_config(config)
        bridge = procs.bridge(
            path, "--duration", repr(seconds + settle + 60), "--start-timeout", "60"
        )
        observer = procs.observer(config, bridge)
        keys = Keys(bridge.run)
        statuses = observer.declare_subscriber(
            keys.every_status, zenoh.handlers.FifoChannel(1 << 14)
        )
        procs.agents(path, ids, bridge)
        bridge.wait_event(bridge_events.Start, timeout=60)
        time.sleep(settle)
        _drain(statuses)
        stop = threading.Event()
        base_thread = threading.Thread(
            target=sleep_loop_lateness, args=(rate_hz, seconds, baseline, stop), daemon=True
        )
        base_thread.start()
        time.sleep(seconds)
        stop.set()
        base_thread.join(2.0)
        window = [s.payload.to_bytes() for s in _drain(statuses)]
    counts, ticks, late, measured = _window_histogram(window)

    def edge(q: float):  # None: past the last bucket edge (see `histogram`)
        value = histogram_percentile(counts, q)
        return value if value is not None and math.isfinite(value) else None

    result = {"p50": edge(50), "p99": edge(99), "max": edge(100)}
    result["samples"] = sum(counts)
    result["late_fraction"] = round(late / ticks, 4) if ticks else None
    result["measured_fraction"] = (
        round(measured / ticks, 4) if ticks else None
    )  # ticks started by an arrival
    result["histogram_edges_us"] = list(LATENESS_EDGES_US)
    result["histogram"] = counts
    result["agents"] = len(ids)
    result["rate_hz"] = rate_hz
    result["seconds"] = seconds
    result["expected_ticks"] = int(len(ids) * rate_hz * seconds)
    result["statuses_seen"] = len(window)
    result["baseline_sleep_loop"] = _percentiles(baseline)
    return {"loop_lateness_us": result}


# ---- lockstep_rtf ----------------------------------------------------------------------------


def _lockstep_run(config, seconds: float, record: bool, ros2: bool = False, hosts: int = 0) -> dict:
    """One lockstep run of `config`: a bridge and one agent process per agent (as `swarm up`
    starts them), over the JSON protocol or, with `ros2`, the ROS 2 face (docs/ros2.md).
    `hosts`: the agents in that many `swarm host` processes instead (`swarm up --hosts`)."""
    from swarm.tools.bench.echo_floor import _per, cpu_split

    face = ("--ros2",) if ros2 else ()
    with Processes() as procs:
        path = procs.write_config(config)
        args = [
            "--lockstep",
            "--duration",
            repr(seconds),
            "--start-timeout",
            "60",
            "--finish-grace",
            "2",
        ]
        if record:
            args += ["--record", str(procs.directory / "run.mcap")]
        bridge = procs.bridge(path, *args, *face)
        ids = list(range(1, len(config.triangles) + 3))
        if hosts:
            agents = _hosts(procs, path, ids, bridge, hosts, ros2)
        else:
            agents = procs.agents(path, ids, bridge, "--lockstep", *face)
        started, _ = bridge.wait_event(bridge_events.Start, timeout=90)
        cpu_at_start = cpu_split(bridge.popen, agents.values())
        finished, event = bridge.wait_event(bridge_events.Finished, timeout=seconds * 50 + 60)
        cpu_at_end = cpu_split(bridge.popen, agents.values())
        # Stopped as `swarm up` stops them: their final statuses come at once, and the
        # bridge's verdict does not wait out the whole --finish-grace for agents still running.
        procs.stop(agents.values())
        _, verdict = bridge.wait_event(bridge_events.Verdict, timeout=30)
    wall = finished - started
    plant = float(event.t or seconds)
    ticks = plant * config.rate_hz
    return {
        "rtf": round(plant / wall, 2),
        "plant_s": round(plant, 3),
        "wall_s": round(wall, 3),
        "converged": verdict.verdict.get("converged"),
        # where the time goes, against the floor's peer and echoes (`EchoFloor.lockstep`)
        "bridge_cpu_us_per_tick": _per(cpu_at_end[0] - cpu_at_start[0], ticks),
        "agent_cpu_us_per_answer": _per(cpu_at_end[1] - cpu_at_start[1], ticks * len(ids)),
    }


def _hosts(procs, path: str, ids: list[int], bridge, hosts: int, ros2: bool) -> dict:
    """`hosts` lockstep `swarm host` processes of the agents `ids`, as `swarm up --hosts`."""
    from swarm.agent.host import format_ids, split_ids
    from swarm.tools.flags.table import argv

    started = {}
    for group in split_ids(ids, hosts):
        line = argv(
            "host",
            path,
            ids=format_ids(group),
            run=bridge.run,
            connect=[bridge.endpoint],
            lockstep=True,
            ros2=ros2,
        )
        started[group[0]] = procs.command(line)
    return started


def _floor_lockstep(
    config, pattern: str, seconds: float, codecs: bool = False, hosts: int = 0
) -> dict:
    from swarm.tools.bench.echo_floor import EchoFloor

    with EchoFloor(config, pattern, codecs=codecs, hosts=hosts) as floor:
        return floor.lockstep(seconds)


def _pooled_rtf(runs: list[dict], rate_hz: float) -> float:
    """Ticks per wall second over all `runs` of a stand-in, as plant seconds per wall second."""
    return round(sum(r["ticks"] for r in runs) / sum(r["wall_s"] for r in runs) / rate_hz, 2)


def lockstep_rtf(
    seconds: float = 20.0,
    rate_hz: float = 100.0,
    recording: bool = True,
    rounds: int = 3,
    floor_seconds: float = 4.0,
    hosts: int = HOSTED,
    formation=None,
) -> dict:
    """`lockstep_rtf`, alternating in `rounds` with three stand-ins of `tools.bench.echo_floor`
    (every round runs all of them, the real run first in one round and last in the next).
    `hosts`: each round also runs the agents in that many `swarm host` processes, and the
    stand-in of that exchange (`EchoFloor(..., hosts=hosts)`); 0: not. `formation`: a config
    of another formation than the paper's (a test's, for fewer processes)."""
    from swarm.formation.config import with_overrides
    from swarm.tools.bench.load import load_record, snapshot
    from swarm.tools.bench.zenoh_floor import FloorPeer, percentiles_us

    base = formation or paper_config()
    config = with_overrides(base, rate_hz=rate_hz, plant_hz=max(base.plant_hz, 2 * rate_hz))
    plains, naive, batched, wire, per_round = [], [], [], [], []
    hosted, hosted_floor, hosted_wire = [], [], []
    for index in range(max(1, rounds)):
        before = snapshot()
        measure = [
            lambda: plains.append(_lockstep_run(config, seconds, record=False)),
            lambda: naive.append(_floor_lockstep(config, "lockstep", floor_seconds)),
            lambda: batched.append(_floor_lockstep(config, "batched", floor_seconds)),
            lambda: wire.append(_floor_lockstep(config, "lockstep", floor_seconds, codecs=True)),
        ]
        if hosts:
            measure += [
                lambda: hosted.append(_lockstep_run(config, seconds, record=False, hosts=hosts)),
                lambda: hosted_floor.append(
                    _floor_lockstep(config, "lockstep", floor_seconds, hosts=hosts)
                ),
                lambda: hosted_wire.append(
                    _floor_lockstep(config, "lockstep", floor_seconds, codecs=True, hosts=hosts)
                ),
            ]
        for step in measure if index % 2 == 0 else reversed(measure):
            step()
        floor_round = _pooled_rtf(naive[-1:], rate_hz)
        per_round.append(
            {
                "rtf": plains[-1]["rtf"],
                "floor_rtf": floor_round,
                "ratio": round(plains[-1]["rtf"] / floor_round, 2),
                "floor_batched_rtf": _pooled_rtf(batched[-1:], rate_hz),
                "floor_json_rtf": _pooled_rtf(wire[-1:], rate_hz),
                **_hosted_round(hosted, hosted_floor, hosted_wire, rate_hz),
                **load_record(before, snapshot()),
            }
        )
    recorded = (
        _lockstep_run(config, seconds, record=True) if recording else {"rtf": None, "wall_s": None}
    )
    with FloorPeer(config.transport) as floor:
        floor_p50 = percentiles_us(floor.round_trips(1000))["p50"]
    plant = sum(r["plant_s"] for r in plains) / len(plains)
    wall = sum(r["wall_s"] for r in plains) / len(plains)
    rtf = round(plant / wall, 2)
    floor_rtf = _pooled_rtf(naive, rate_hz)
    floor_batched_rtf = _pooled_rtf(batched, rate_hz)
    floor_json_rtf = _pooled_rtf(wire, rate_hz)
    return {
        "lockstep_rtf": {
            "rtf": rtf,
            "rtf_recording": recorded["rtf"],
            "plant_s": round(plant, 3),
            "wall_s": round(wall, 3),
            "wall_s_recording": recorded["wall_s"],
            "rate_hz": rate_hz,
            "agents": len(config.triangles) + 2,
            "floor_p50_us": floor_p50,
            # one round trip per tick at the floor, nothing else: the bound for any lockstep runtime
            "rtf_bound_from_floor": round(1e6 / rate_hz / floor_p50, 1),
            # the stand-in of this very exchange (N measurements and a tick out, N commands back)
            "floor_rtf": floor_rtf,
            "ratio_to_floor": round(rtf / floor_rtf, 2),
            # the rounds' own ratios, lowest and highest: how far one round moves the figure
            "ratio_range": [min(r["ratio"] for r in per_round), max(r["ratio"] for r in per_round)],
            # the stand-in of a cheaper exchange: one message a tick carrying every measurement
            "floor_batched_rtf": floor_batched_rtf,
            "ratio_to_batched_floor": round(rtf / floor_batched_rtf, 2),
            "floor_echo_cpu_us_per_answer": _mean(r["echo_cpu_us_per_answer"] for r in naive),
            # the same split for the real runs (/proc, 10 ms resolution, over their windows)
            "bridge_cpu_us_per_tick": _mean(r["bridge_cpu_us_per_tick"] for r in plains),
            "agent_cpu_us_per_answer": _mean(r["agent_cpu_us_per_answer"] for r in plains),
            "floor_peer_cpu_us_per_tick": _mean(r["peer_cpu_us_per_tick"] for r in naive),
            "floor_batched_echo_cpu_us_per_answer": _mean(
                r["echo_cpu_us_per_answer"] for r in batched
            ),
            # the stand-in of this exchange in our own messages and codecs, nothing else: what
            # the wire alone costs, the floor of any Python runtime that speaks it
            "floor_json_rtf": floor_json_rtf,
            "ratio_to_json_floor": round(rtf / floor_json_rtf, 2),
            "floor_json_echo_cpu_us_per_answer": _mean(r["echo_cpu_us_per_answer"] for r in wire),
            "floor_json_peer_cpu_us_per_tick": _mean(r["peer_cpu_us_per_tick"] for r in wire),
            **_hosted_figures(hosts, hosted, hosted_floor, hosted_wire, rate_hz),
            "floor_seconds": floor_seconds,
            "rounds": per_round,
        }
    }


def _hosted_round(hosted: list[dict], floor: list[dict], wire: list[dict], rate_hz: float) -> dict:
    if not hosted:
        return {}
    return {
        "hosted_rtf": hosted[-1]["rtf"],
        "floor_hosted_rtf": _pooled_rtf(floor[-1:], rate_hz),
        "floor_json_hosted_rtf": _pooled_rtf(wire[-1:], rate_hz),
    }


def _hosted_figures(
    hosts: int, hosted: list[dict], floor: list[dict], wire: list[dict], rate_hz: float
) -> dict:
    """The agents in `hosts` `swarm host` processes against the stand-in of that exchange:
    as many host processes, on the same keys, each answering every tick of its agents in
    one pass, one put an agent and nothing else (`echo_floor._host_lockstep`); and against
    the same stand-ins in our own messages and codecs (`wire`: the tick and each newest
    measurement decoded, each answer `encode_cmd`'s), the floor of any Python host that
    speaks this wire."""
    if not hosted:
        return {}
    rtf = round(sum(r["plant_s"] for r in hosted) / sum(r["wall_s"] for r in hosted), 2)
    floor_rtf = _pooled_rtf(floor, rate_hz)
    json_rtf = _pooled_rtf(wire, rate_hz)
    return {
        "hosts": hosts,
        "hosted_rtf": rtf,
        "floor_hosted_rtf": floor_rtf,
        "ratio_hosted_to_floor": round(rtf / floor_rtf, 2),
        "hosted_bridge_cpu_us_per_tick": _mean(r["bridge_cpu_us_per_tick"] for r in hosted),
        "hosted_agent_cpu_us_per_answer": _mean(r["agent_cpu_us_per_answer"] for r in hosted),
        "floor_hosted_peer_cpu_us_per_tick": _mean(r["peer_cpu_us_per_tick"] for r in floor),
        "floor_hosted_echo_cpu_us_per_answer": _mean(r["echo_cpu_us_per_answer"] for r in floor),
        "floor_json_hosted_rtf": json_rtf,
        "ratio_hosted_to_json_floor": round(rtf / json_rtf, 2),
        "floor_json_hosted_peer_cpu_us_per_tick": _mean(r["peer_cpu_us_per_tick"] for r in wire),
        "floor_json_hosted_echo_cpu_us_per_answer": _mean(
            r["echo_cpu_us_per_answer"] for r in wire
        ),
    }


# ---- lockstep_peer_rtf -----------------------------------------------------------------------


def _peer_run(config, seconds: float) -> dict:
    """One lockstep peer run of `config` (the bridge and one `swarm agent` per agent, their
    command lines written by `tools.flags.table.argv`): ticks per wall second between the
    bridge's "start" and "finished" events, and the CPU of each side between them."""
    from swarm.tools.bench.echo_floor import _per, cpu_split
    from swarm.tools.flags.table import argv

    with Processes() as procs:
        path = procs.write_config(config)
        bridge_line = argv(
            "bridge", path, lockstep=True, duration=seconds, start_timeout=60.0, finish_grace=2.0
        )
        bridge = procs.bridge(path, *bridge_line[2:])  # procs writes `bridge PATH --jsonl`
        agents = [
            procs.command(
                argv(
                    "agent",
                    path,
                    agent_id=agent,
                    run=bridge.run,
                    connect=[bridge.endpoint],
                    lockstep=True,
                )
            )
            for agent in range(1, len(config.triangles) + 3)
        ]
        started, _ = bridge.wait_event(bridge_events.Start, timeout=90)
        cpu_at_start = cpu_split(bridge.popen, agents)
        finished, event = bridge.wait_event(bridge_events.Finished, timeout=seconds * 50 + 60)
        cpu_at_end = cpu_split(bridge.popen, agents)
        _, verdict = bridge.wait_event(bridge_events.Verdict, timeout=30)
    wall = finished - started
    plant = float(event.t or seconds)
    ticks = plant * config.rate_hz
    peer = verdict.verdict.get("peer") or {}
    return {
        "ticks_per_s": round(ticks / wall, 1),
        "ticks": int(round(ticks)),
        "wall_s": round(wall, 3),
        "broadcasts": peer.get("broadcasts"),
        "converged": verdict.verdict.get("converged"),
        # where the time goes, against the stand-ins' peer and echoes (`EchoFloor.lockstep`)
        "bridge_cpu_us_per_tick": _per(cpu_at_end[0] - cpu_at_start[0], ticks),
        "agent_cpu_us_per_answer": _per(cpu_at_end[1] - cpu_at_start[1], ticks * len(agents)),
    }


def _pooled(runs: list[dict]) -> float:
    return round(sum(r["ticks"] for r in runs) / sum(r["wall_s"] for r in runs), 1)


def lockstep_peer_rtf(
    seconds: float = 10.0,
    rate_hz: float = 100.0,
    rounds: int = 3,
    floor_seconds: float = 4.0,
    formation=None,
) -> dict:
    """`lockstep_peer_rtf`: the paper formation in lockstep peer mode (docs/exchange.md), in
    ticks per wall second, against the pure-zenoh stand-in of the same exchange
    (`tools.bench.echo_floor` patterns `peer` and `peer_direct`: the localisation out, the
    agents' broadcasts, the commands back, and with the simulated channel the broadcasts
    handed on to the children), and against the same stand-in in our own messages and
    codecs (`ratio_to_json_floor`), alternating in `rounds` (the real run first in one
    round, last in the next); for each carriage, the simulated channel (the default, the
    figure judged) and direct. `formation`: a config of another formation than the
    paper's (a test's, for fewer processes)."""
    from swarm.formation.config import with_overrides
    from swarm.runtime.run_config import parse_config
    from swarm.tools.bench.load import load_record, snapshot

    base = formation or paper_config()
    timed = with_overrides(base, rate_hz=rate_hz, plant_hz=max(base.plant_hz, 2 * rate_hz))
    out: dict = {}
    for carriage, pattern in (("simulated", "peer"), ("direct", "peer_direct")):
        config = parse_config({**timed.model_dump(), "exchange": "peer", "peer_carriage": carriage})
        runs, floors, wire, per_round = [], [], [], []
        for index in range(max(1, rounds)):
            before = snapshot()
            measure = [  # (where to, what, its arguments)
                (runs, _peer_run, (config, seconds), {}),
                (floors, _floor_lockstep, (config, pattern, floor_seconds), {}),
                (wire, _floor_lockstep, (config, pattern, floor_seconds), {"codecs": True}),
            ]
            for into, run, args, kwargs in measure if index % 2 == 0 else measure[::-1]:
                into.append(run(*args, **kwargs))
            per_round.append(
                {
                    "ticks_per_s": runs[-1]["ticks_per_s"],
                    "floor_ticks_per_s": floors[-1]["ticks_per_s"],
                    "floor_json_ticks_per_s": wire[-1]["ticks_per_s"],
                    **load_record(before, snapshot()),
                }
            )
        ticks, floor, json_floor = _pooled(runs), _pooled(floors), _pooled(wire)
        out[carriage] = {
            "ticks_per_s": ticks,
            "floor_ticks_per_s": floor,
            "ratio_to_floor": round(ticks / floor, 2),
            "floor_json_ticks_per_s": json_floor,
            "ratio_to_json_floor": round(ticks / json_floor, 2),
            "rtf": round(ticks / rate_hz, 2),
            "broadcasts_per_run": [r["broadcasts"] for r in runs],
            # CPU µs: ours, the opaque stand-ins' and those in our messages, side by side
            "bridge_cpu_us_per_tick": _mean(r["bridge_cpu_us_per_tick"] for r in runs),
            "agent_cpu_us_per_answer": _mean(r["agent_cpu_us_per_answer"] for r in runs),
            "floor_peer_cpu_us_per_tick": _mean(r["peer_cpu_us_per_tick"] for r in floors),
            "floor_echo_cpu_us_per_answer": _mean(r["echo_cpu_us_per_answer"] for r in floors),
            "floor_json_peer_cpu_us_per_tick": _mean(r["peer_cpu_us_per_tick"] for r in wire),
            "floor_json_echo_cpu_us_per_answer": _mean(r["echo_cpu_us_per_answer"] for r in wire),
            "rounds": per_round,
        }
    main = out["simulated"]
    return {
        "lockstep_peer_rtf": {
            "ticks_per_s": main["ticks_per_s"],
            "floor_ticks_per_s": main["floor_ticks_per_s"],
            "ratio_to_floor": main["ratio_to_floor"],
            "floor_json_ticks_per_s": main["floor_json_ticks_per_s"],
            "ratio_to_json_floor": main["ratio_to_json_floor"],
            "goal_ratio": 0.8,
            "rate_hz": rate_hz,
            "agents": len(timed.triangles) + 2,
            "plant_s": seconds,
            "floor_seconds": floor_seconds,
            **out,
        }
    }


def _mean(values) -> Optional[float]:
    values = [v for v in values if v is not None]
    return round(sum(values) / len(values), 1) if values else None


# ---- command line ----------------------------------------------------------------------------

BENCHES = {
    "control_rtt": control_rtt,
    "loop_lateness": loop_lateness,
    "lockstep_rtf": lockstep_rtf,
    "lockstep_peer_rtf": lockstep_peer_rtf,
}


def main(argv: list[str]) -> None:
    names = argv or list(BENCHES)
    for name in names:
        if name not in BENCHES:
            raise SystemExit(f"unknown benchmark {name!r} (known: {', '.join(BENCHES)})")
        print(json.dumps(BENCHES[name](), indent=2), flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
