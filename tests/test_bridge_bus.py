"""The bridge's zenoh bus in lockstep (`sim_bridge.bridge_bus.ZenohBridgeBus.wait_cmds`): the bridge
waits for as many commands as the tick still owes, in one wake-up, and takes no more."""

from __future__ import annotations

import time

import pytest

import harness
from swarm.runtime.keys import Keys
from swarm.runtime.run_config import TransportConfig
from swarm.runtime.session import open_session, zenoh_config


@pytest.fixture
def bus_and_agents():
    import zenoh

    from swarm.sim_bridge.bridge_bus import ZenohBridgeBus

    endpoint = harness.free_endpoint()
    keys = Keys("wait-cmds")
    bridge = open_session(zenoh_config(TransportConfig(), "bridge", listen=[endpoint]))
    client = open_session(zenoh_config(TransportConfig(), "agent", connect=[endpoint]))
    bus = ZenohBridgeBus(bridge, keys, [1, 2, 3], lockstep=True)
    publishers = {
        a: client.declare_publisher(keys.cmd(a), congestion_control=zenoh.CongestionControl.BLOCK)
        for a in (1, 2, 3, 9, "bridge")  # "bridge": the key of the bus's own alarm
    }
    time.sleep(0.3)  # the client's declarations reach the bridge
    try:
        yield bus, publishers
    finally:
        bus.close()
        client.close()
        bridge.close()


@pytest.mark.network
@pytest.mark.timeout(60)
def test_wait_cmds_returns_once_the_count_is_in_and_leaves_the_rest_waiting(bus_and_agents):
    bus, publishers = bus_and_agents
    for agent in (2, 9, 1, 3):  # 9 is not in the formation: dropped, counted foreign
        publishers[agent].put(b"cmd of %d" % agent)
    started = time.monotonic()
    first = bus.wait_cmds(2, timeout=5.0)
    assert time.monotonic() - started < 4.0  # woken by the arrivals, not by the timeout
    assert first == [(2, b"cmd of 2"), (1, b"cmd of 1")]
    assert bus.wait_cmds(5, timeout=0.5) == [(3, b"cmd of 3")]  # what came, once it times out
    assert bus.wait_cmds(1, timeout=0.1) == []
    assert bus.foreign == 1


@pytest.mark.network
@pytest.mark.timeout(60)
def test_a_wait_with_nothing_coming_ends_on_its_alarm_and_a_stale_alarm_ends_none(
    bus_and_agents,
):
    bus, publishers = bus_and_agents
    started = time.monotonic()
    assert bus.wait_cmds(1, timeout=0.2) == []  # woken by the alarm: nothing else comes
    waited = time.monotonic() - started
    assert 0.2 <= waited < 2.0
    bus._alarm._publisher.put(bus._alarm._word)  # an alarm of a wait that is over, as may linger
    started = time.monotonic()
    assert bus.wait_cmds(1, timeout=0.3) == []
    assert time.monotonic() - started >= 0.3  # the stale one did not end this wait early
    bus._alarm._publisher.put(bus._alarm._word)
    publishers[2].put(b"cmd of 2")
    time.sleep(0.2)
    assert bus.take_cmds() == [(2, b"cmd of 2")]  # alarms are nobody's commands
    assert bus.foreign == 0
    publishers["bridge"].put(b"not the alarm's word")  # from another process: foreign
    time.sleep(0.2)
    assert bus.take_cmds() == []
    assert bus.foreign == 1
