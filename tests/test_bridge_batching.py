"""The bridge's intake of commands in batches, without a network (a fake bus)."""

from __future__ import annotations

import pytest

from swarm.formation.config import load_config, with_overrides
from swarm.formation.graph import Formation
from swarm.runtime.messages import encode_cmd
from swarm.sim_bridge.bridge import Bridge, BridgeOptions
from swarm.sim_bridge.testing import FakeBridgeBus
from swarm.tools.bench.settings import PAPER


def wall_bridge(config):
    bus = FakeBridgeBus()
    bridge = Bridge(Formation(config), bus, BridgeOptions())
    bridge.alive = set(bridge.ids)
    bridge.options.limits.duration = 1e9
    return bridge, bus


def test_of_several_commands_in_one_batch_only_an_agents_last_reaches_the_plant():
    bridge, bus = wall_bridge(load_config(PAPER))
    bridge.plant_step()  # tick 0: measurements go out
    bus.pending = [
        (3, encode_cmd(0, 0.0, 1.0, 0.0, 0)),
        (4, encode_cmd(0, 0.0, 0.5, 0.0, 0)),
        (3, encode_cmd(1, 0.02, 0.0, 2.0, 0)),
    ]
    bridge.plant_step()
    ledger = bridge.ledger[3]
    assert (ledger.cmd_received, ledger.cmd_delivered, ledger.cmd_discarded) == (2, 1, 1)
    assert ledger.held_seq == 1
    ux, uy = bridge.sensors.to_world(3, 0.0, 2.0)
    assert tuple(bridge.plant.u[2]) == pytest.approx((ux, uy))
    assert bridge.ledger[4].cmd_delivered == 1 and bridge.ledger[4].cmd_discarded == 0
    # the bridge timed each applied command from its measurement's tick
    latency = bridge.driver.control_latency
    assert latency.count == 2 and latency.percentile(0) >= 0.0


def test_with_faults_configured_every_command_goes_through_the_fault_seam():
    def lossy(p):
        link = {"agent": "*", "direction": "cmd", "loss": {"kind": "iid", "p": p}}
        return with_overrides(load_config(PAPER), faults={"links": [link]})

    # a loss of 0 loses nothing and draws nothing (a sweep's --drop 0): no fault seam
    assert wall_bridge(lossy(0.0))[0].injector.passthrough
    # a loss that this seed's first draws never reach: the seam, and nothing lost
    bridge, bus = wall_bridge(lossy(1e-9))
    assert not bridge.injector.passthrough
    bridge.plant_step()
    bus.pending = [(3, encode_cmd(0, 0.0, 1.0, 0.0, 0)), (3, encode_cmd(1, 0.02, 0.0, 2.0, 0))]
    bridge.plant_step()
    ledger = bridge.ledger[3]
    assert (ledger.cmd_received, ledger.cmd_delivered, ledger.cmd_discarded) == (2, 2, 0)


class ListRecorder:
    """Stands in for sim_bridge.recorder.Recorder: keeps what the bridge records."""

    def __init__(self):
        self.cmds: list[tuple[int, bytes]] = []

    def cmd_raw(self, agent, payload, t, **delivery):
        self.cmds.append((agent, payload))

    def __getattr__(self, name):  # sense_raw, state, scene, fault, event, status, maybe_flush
        return lambda *args, **kwargs: None


def test_a_recording_run_still_records_every_valid_superseded_command_and_counts_malformed_ones():
    bus = FakeBridgeBus()
    recorder = ListRecorder()
    bridge = Bridge(Formation(load_config(PAPER)), bus, BridgeOptions(), recorder=recorder)
    bridge.alive = set(bridge.ids)
    bridge.options.limits.duration = 1e9
    bridge.plant_step()
    first, second = encode_cmd(0, 0.0, 1.0, 0.0, 0), encode_cmd(1, 0.02, 0.0, 2.0, 0)
    bus.pending = [(3, b"not json"), (3, first), (3, second)]
    bridge.plant_step()
    ledger = bridge.ledger[3]
    assert (
        ledger.cmd_received,
        ledger.cmd_malformed,
        ledger.cmd_discarded,
        ledger.cmd_delivered,
    ) == (3, 1, 1, 1)
    assert recorder.cmds == [(3, first), (3, second)]
