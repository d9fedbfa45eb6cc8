"""A wall-clock bridge without faults holds the commands it takes without the fault seam
(`Bridge.takes_direct`, `Bridge._hold_taken`) and counts their latency a run at a time
(`LogHistogram.add_repeated`): the same holds, counts, records and bits as through the
seam, checked against the seam's path on one scripted run (no processes, no network)."""

from __future__ import annotations

import dataclasses
import json
import random

import numpy as np
import pytest

from harness import CONFIGS
from swarm.formation.config import load_config
from swarm.formation.graph import Formation
from swarm.runtime.histogram import LogHistogram
from swarm.runtime.messages import encode_cmd
from swarm.sim_bridge.bridge import Bridge, BridgeOptions, Limits
from swarm.sim_bridge.bridge_bus import Command
from swarm.sim_bridge.testing import FakeBridgeBus, FakeClock


class Calls:
    """Every recorder call, its arrays as bytes, in order."""

    active = True
    deferrable = False

    def __init__(self):
        self.calls: list = []

    def __getattr__(self, name: str):
        if name.startswith("_"):
            raise AttributeError(name)

        def call(*args, **kwargs):
            def plain(value):
                return value.tobytes() if isinstance(value, np.ndarray) else value

            self.calls.append(
                (name, [plain(a) for a in args], {k: plain(v) for k, v in kwargs.items()})
            )
            return False

        return call


def reference_take_commands(driver, t: float) -> None:
    """`WallDriver.take_commands` as it was before `takes_direct`: every command decoded on
    its own and into the fault seam (`submit_cmd`), every latency added on its own."""
    bridge = driver.bridge
    taken = bridge.bus.take_cmds()
    if not taken:
        return
    if bridge.injector.passthrough and len(taken) > 1:
        packets = driver._newest_only(taken, t)  # unchanged by `takes_direct`
    else:
        packets = [(agent, bridge.decode_cmd(agent, payload)) for agent, payload in taken]
    now, measured_at, latency = bridge.clock(), driver._measured_at, driver.control_latency
    scenario = bridge.scenario
    for agent, packet in packets:
        if packet is None:
            continue
        if scenario is not None and scenario.silenced(agent):
            bridge.ledger[agent].cmd_discarded += 1
            continue
        measured = measured_at.get(packet.cmd.sense_seq)
        if measured is not None:
            latency.add(now - measured)
        bridge.submit_cmd(agent, packet, t)


def scripted_run(formation: Formation, seam: bool, recording: bool, seed: int = 3):
    """A wall run stepped by hand: each step some agents send commands (a newest one, older
    ones, repeats, malformed ones, bus-decoded `Command`s), an agent leaves and comes back,
    and the run ends at a control tick at which commands were taken. `seam`: every
    command through the fault seam and each latency added alone, as before `takes_direct`
    (`reference_take_commands`)."""
    clock = FakeClock(100.0)
    bus = FakeBridgeBus(formation.ids)
    recorder = Calls() if recording else None
    bridge = Bridge(
        formation, bus, BridgeOptions(limits=Limits(duration=2.0)), recorder=recorder, clock=clock
    )
    if seam:
        driver = bridge.driver
        driver.take_commands = lambda t: reference_take_commands(driver, t)
    for agent in formation.ids:
        bus.join(agent)
    rng = random.Random(seed)
    seqs = {a: 0 for a in formation.ids}
    steps = 0
    while True:
        tick = bridge.last_tick
        for agent in formation.ids:
            roll = rng.random()
            if roll < 0.25 or tick < 0:
                continue
            seqs[agent] += 1
            seq, answered = seqs[agent], max(0, tick - rng.randrange(3))
            ux, uy = rng.uniform(-1, 1), rng.uniform(-1, 1)
            if roll < 0.3:
                bus.send_cmd(agent, b'{"v":1,"seq":"x"}')  # malformed
            elif roll < 0.4:
                bus.pending.append((agent, Command(seq, 0.1 * seq, (ux, uy), answered)))
            elif roll < 0.45:  # valid, but not as our encoder writes it: no seq hint
                fields = {"sense_seq": answered, "u": [ux, uy], "t": 0.1 * seq, "seq": seq, "v": 1}
                bus.send_cmd(agent, json.dumps(fields).encode())
            else:
                bus.send_cmd(agent, encode_cmd(seq, 0.1 * seq, ux, uy, answered))
            if roll > 0.85:  # an older one after it, and a repeat of it
                bus.send_cmd(agent, encode_cmd(max(0, seq - 2), 0.1, uy, ux, answered))
                bus.send_cmd(agent, encode_cmd(seq, 0.1 * seq, ux, uy, answered))
        if steps == 37:
            bus.leave(2)
        if steps == 45:
            bus.join(2)
        clock.advance(rng.choice([0.001, 0.004, 0.0049, 0.01]))
        steps += 1
        if bridge.plant_step():
            break
    latency = bridge.driver.control_latency
    return {
        "p": bridge.plant.p.tobytes(),
        "u": bridge.plant.u.tobytes(),
        "held_since": bridge.plant.held_since.tobytes(),
        "ledgers": {a: dataclasses.asdict(ledger) for a, ledger in bridge.ledger.items()},
        "links": {
            (a, d): dataclasses.asdict(bridge.injector.counts(a, d))
            for a in formation.ids
            for d in ("sense", "cmd")
        },
        "latency": (latency.counts, latency.count, latency.total, latency.max),
        "senses": list(bus.sense_payloads),
        "records": None if recorder is None else recorder.calls,
        "stopped_by": bridge.stopped_by,
        # taken at the last step, never held: the run stopped at its tick
        "in_flight": len(bridge.taken) + bridge.injector.pending,
    }


def formation_of(name: str) -> Formation:
    if name == "lattice-60":  # more links than the sensors' plain-float path takes
        from swarm.formation.config import parse_config
        from swarm.tools.bench.max_agents import lattice

        return Formation(parse_config(lattice(60, 20.0)))
    return Formation(load_config(CONFIGS / name))


@pytest.mark.parametrize("name", ["triangle.yaml", "paper-fig1.yaml", "lattice-60"])
@pytest.mark.parametrize("recording", [False, True])
def test_wall_commands_held_without_the_seam_are_those_the_seam_hands_on(name, recording):
    formation = formation_of(name)
    direct = scripted_run(formation, seam=False, recording=recording)
    through_seam = scripted_run(formation, seam=True, recording=recording)
    assert direct["stopped_by"] == "duration"
    assert sum(row["cmd_delivered"] for row in direct["ledgers"].values()) > 50
    assert sum(row["cmd_discarded"] for row in direct["ledgers"].values()) > 5
    assert direct["latency"][1] > 50
    assert direct["in_flight"] > 0
    for key in through_seam:
        assert direct[key] == through_seam[key], key


def test_a_latency_added_repeatedly_leaves_the_histogram_as_one_add_at_a_time():
    rng = random.Random(1)
    one, runs = LogHistogram(), LogHistogram()
    for _ in range(200):
        value = rng.choice([rng.uniform(1e-4, 0.05), 0.0, float("nan"), 1e-8])
        times = rng.randrange(1, 9)
        for _ in range(times):
            one.add(value)
        runs.add_repeated(value, times)
    assert (runs.counts, runs.count, runs.max) == (one.counts, one.count, one.max)
    assert runs.total == one.total  # the same sum, rounding included
