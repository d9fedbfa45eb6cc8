"""A host's pass (agent/batch.py): every due agent's law in one vectorised pass, each agent
keeping its own state, schedule and statistics, and commands equal to a lone agent's, bit
for bit. No processes, no network: real `Agent`s on fake buses, a real lockstep `Bridge`
on its fake bus."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest

from harness import CONFIGS
from swarm.agent.batch import VECTORISED_FROM, LawBatch, batchable
from swarm.agent.core import Agent
from swarm.agent.driver import TickFanout
from swarm.agent.law import agent_law
from swarm.agent.testing import FakeAgentBus
from swarm.formation.graph import Formation
from swarm.runtime.keys import Keys
from swarm.runtime.messages import decode_tick, encode_sense
from swarm.runtime.run_config import load_config, parse_config
from swarm.sim_bridge.bridge import Bridge, BridgeOptions, Limits
from swarm.sim_bridge.sink import NullRecorder
from swarm.sim_bridge.testing import FakeBridgeBus, FakeClock


class _Session:  # what TickFanout declares on a session, and nothing else
    def declare_subscriber(self, key, callback):
        return self

    def undeclare(self):
        pass


def _lattice(v_max=None, law="hierarchical"):
    from swarm.tools.bench.max_agents import lattice

    config = lattice(30)
    config.update(v_max=v_max, law=law)
    return Formation(parse_config(config))


@pytest.mark.parametrize("v_max", [None, 0.3])
@pytest.mark.parametrize("law", ["hierarchical", "distance_only"])
def test_the_pass_computes_each_agents_own_law_to_the_bit(v_max, law):
    formation = _lattice(v_max, law)
    agents = [Agent(formation, a, FakeAgentBus(), start=None) for a in formation.ids]
    batch = LawBatch(agents)
    rng = random.Random(7)
    for round_ in range(40):
        # even rounds: numpy's pass over all 30; odd ones: 30 are below VECTORISED_FROM
        batch.vectorised_from = VECTORISED_FROM if round_ % 2 else 1
        scale = (
            10.0 ** rng.uniform(-3, 3) if round_ else 1e9
        )  # round 0: the largest a message holds
        senses = {}
        for agent in agents:
            rel = {
                p: (rng.uniform(-scale, scale), rng.uniform(-scale, scale)) for p in agent.parents
            }
            agent.sense = senses[agent.id] = _sense(rel)
            batch.add(agent, round_, 0.02 * round_, True)
        commands = batch._commands(batch.pending)
        batch.pending = []
        for agent, got in zip(agents, commands):
            want = agent_law(formation.config, agent.role)(senses[agent.id].rel)
            assert [_bits(x) for x in got] == [_bits(x) for x in want], agent.id


def _sense(rel):
    from swarm.runtime.messages import decode_sense

    return decode_sense(
        encode_sense(1, 0.0, {p: (float(x), float(y)) for p, (x, y) in rel.items()})
    )


def _bits(x: float):
    return "nan" if math.isnan(x) else float(x).hex()


def _lockstep(formation, hosted: bool):
    """A lockstep run of a real bridge, its agents answering each tick in this process
    (`hosted`: through one TickFanout's pass); every command payload, and the states."""
    clock = FakeClock()
    bus = FakeBridgeBus(formation.ids, clock)
    agents = {
        a: Agent(formation, a, FakeAgentBus(), lockstep=True, start=None) for a in formation.ids
    }
    fanout = TickFanout(_Session(), Keys("run"), list(agents.values())) if hosted else None
    sent = []

    def on_tick(payload):
        if fanout is not None:
            fanout.deliver(payload)
        else:
            for agent in agents.values():
                agent.on_tick(payload)
        # a pass's commands all but the last with `more`, so that they leave in one batch;
        # a lone agent's each alone
        flags = [more for agent in agents.values() for more in agent.bus.cmd_more]
        n = len(agents)
        assert flags == ([True] * (n - 1) + [False] if fanout is not None else [False] * n)
        for agent_id, agent in agents.items():
            for cmd in agent.bus.cmd_payloads:
                sent.append((agent_id, cmd))
                bus.send_cmd(agent_id, cmd)
            agent.bus.cmd_payloads.clear()
            agent.bus.cmd_more.clear()
        assert decode_tick(payload)

    bus.on_sense = lambda agent, payload: agents[agent].bus.deliver_sense(payload)
    bus.on_tick = on_tick
    for agent in agents:
        bus.join(agent)
    options = BridgeOptions(lockstep=True, start_timeout=0.0, limits=Limits(duration=1.0))
    bridge = Bridge(formation, bus, options, recorder=NullRecorder(), clock=clock)
    bridge.run()
    return sent, bridge.plant.p.copy(), [a.status() for a in agents.values()]


@pytest.mark.parametrize("name", ["paper-fig1.yaml", "paper-fig1-saturated.yaml"])
def test_hosted_agents_in_one_pass_command_what_lone_agents_command_bit_for_bit(name):
    formation = Formation(load_config(CONFIGS / name))
    lone, lone_p, lone_status = _lockstep(formation, hosted=False)
    hosted, hosted_p, hosted_status = _lockstep(formation, hosted=True)
    assert len(lone) == 50 * formation.n
    assert hosted == lone  # every command's bytes, in the same order
    assert np.array_equal(hosted_p, lone_p)
    assert hosted_status == lone_status


def test_a_wall_clock_pass_keeps_each_agents_schedule_staleness_and_lateness():
    formation = _lattice()
    lone = [Agent(formation, a, FakeAgentBus(), start=None) for a in formation.ids]
    hosted = [Agent(formation, a, FakeAgentBus(), start=None) for a in formation.ids]
    assert batchable(hosted) and not batchable(hosted[:1])
    batch = LawBatch(hosted)
    rng = random.Random(3)
    for k in range(60):
        now = 0.02 * k
        for lone_agent, hosted_agent in zip(lone, hosted):
            if k > 20 and lone_agent.id % 5 == 0:  # these go stale: deadline ticks, zero
                continue
            rel = {p: (rng.uniform(-2, 2), rng.uniform(-2, 2)) for p in lone_agent.parents}
            payload = encode_sense(k, now, rel)
            arrived = now - rng.uniform(0, 0.004)  # each its own arrival
            lone_agent.bus.deliver_sense(payload, at=arrived)
            hosted_agent.bus.deliver_sense(payload, at=arrived)
        start = now + 0.001  # the pass's start: every lone agent ticks at it too
        sent = [len(a.bus.cmd_payloads) for a in hosted]
        for lone_agent, hosted_agent in zip(lone, hosted):
            lone_agent.sensed(start)
            hosted_agent.sensed(start, batch)
            for agent in (lone_agent, hosted_agent):
                if agent.schedule.next_deadline <= start:
                    agent.tick(start, batch if agent is hosted_agent else None)
        assert batch.pending and sent == [len(a.bus.cmd_payloads) for a in hosted]
        batch.flush()
    for lone_agent, hosted_agent in zip(lone, hosted):
        assert hosted_agent.bus.cmd_payloads == lone_agent.bus.cmd_payloads
        assert hosted_agent.bus.status_payloads == lone_agent.bus.status_payloads
        assert hosted_agent.status() == lone_agent.status()
    stale = next(a for a in hosted if a.id % 5 == 0)
    assert stale.stale_ticks > 0 and stale.schedule.stats.overruns == 0
    # lateness from each agent's own arrival to the pass's start (at most 5 ms here);
    # the stale ones' deadline ticks come only at the passes, up to a period late
    fresh = [a for a in hosted if a.id % 5]
    assert max(a.schedule.stats.max_lateness for a in fresh) <= 0.005 + 1e-9


def test_a_polled_host_puts_each_groups_commands_before_polling_the_next_then_the_statuses(
    monkeypatch,
):
    """A sweep over a polled host's rings (agent/loop.py): `POLL_CHUNK` rings at a time,
    each group's commands put before the next group is polled, all but its last with `more`
    (`AgentBus.publish_cmd`); the statuses that fell due
    go out after every command of the sweep, and are the statuses a lone agent sends."""
    import threading
    import time

    from swarm.agent import loop

    monkeypatch.setattr(loop, "POLL_CHUNK", 8)
    formation = _lattice()  # 30 agents: groups of 8, 8, 8 and 6
    hosted = [Agent(formation, a, FakeAgentBus(polled=True), start=None) for a in formation.ids]
    lone = [Agent(formation, a, FakeAgentBus(), start=None) for a in formation.ids]
    puts = []
    for agent in hosted + lone:
        agent.status_every = 1  # a status every tick, so that this one tick owes one
    for agent in hosted:
        bus = agent.bus
        poll, publish_cmd, publish_status = bus.poll, bus.publish_cmd, bus.publish_status
        bus.poll = lambda now, poll=poll, a=agent.id: poll(now) and not puts.append(("poll", a))
        bus.publish_cmd = lambda p, u=None, more=False, f=publish_cmd, a=agent.id: (
            puts.append(("cmd", a, more)),
            f(p, u, more=more),
        )
        bus.publish_status = lambda p, final=False, f=publish_status, a=agent.id: (
            puts.append(("status", a)),
            f(p, final),
        )
    rng = random.Random(5)
    for host_agent, lone_agent in zip(hosted, lone):
        payload = encode_sense(
            0, 0.0, {p: (rng.uniform(-2, 2), rng.uniform(-2, 2)) for p in host_agent.parents}
        )
        host_agent.bus.deliver_sense(payload)
        lone_agent.bus.deliver_sense(payload, at=0.0)
    stop = threading.Event()
    runner = threading.Thread(target=loop.run_wall, args=(hosted, stop))
    runner.start()
    deadline = time.monotonic() + 20.0
    while sum(1 for kind, *_ in puts if kind == "status") < 30 and time.monotonic() < deadline:
        time.sleep(0.001)
    stop.set()
    runner.join(20.0)
    ids = list(formation.ids)
    want = []
    for start in range(0, 30, 8):
        want += [("poll", a) for a in ids[start : start + 8]]
        group = ids[start : start + 8]
        # all but the group's last with `more`: the last takes the group's commands along
        want += [("cmd", a, a != group[-1]) for a in group]
    want += [("status", a) for a in ids]
    assert puts == want
    for host_agent, lone_agent in zip(hosted, lone):
        lone_agent.sensed(0.0)
        assert _without_lateness(host_agent.bus.status_payloads) == _without_lateness(
            lone_agent.bus.status_payloads
        )


def _without_lateness(payloads):
    """Statuses, but for their time and lateness (a real clock's here, against 0)."""
    import json

    out = []
    for payload in payloads:
        status = json.loads(payload)
        for key in ("late_ticks", "max_lateness_us", "lateness_hist", "t"):
            status.pop(key)
        out.append(status)
    return out
