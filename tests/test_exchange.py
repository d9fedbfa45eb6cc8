"""Peer mode's pure parts and its agent (docs/exchange.md), without processes: the config's
one-line errors, the receiver's rules (parents only, newest seq, each neighbour's own
staleness), the geometry against the bridge's sensor, the localisation errors (what
cancels in a difference) and the channel's seeded faults."""

from __future__ import annotations

import math

import numpy as np
import pytest
import yaml

from swarm.agent.peer import PeerAgent
from swarm.agent.testing import FakeAgentBus
from swarm.formation.config import parse_config
from swarm.formation.errors import ConfigError
from swarm.formation.exchange import (
    STALE_TOLERANCE,
    Heard,
    Localiser,
    NeighbourTable,
    PeerChannel,
    peer_links,
    relative_in_frame,
)
from swarm.formation.exchange_config import LocalisationConfig
from swarm.formation.graph import Formation
from swarm.runtime.messages import encode_tick
from swarm.runtime.peer_messages import decode_peer, encode_loc, encode_peer

FOUR = {"name": "four", "d": 1.0, "K": 20.0, "triangles": [[1, 2, 3], [3, 2, 4]]}


def _config(**changes):
    return parse_config({**FOUR, "exchange": "peer", **changes})


class FakePeerBus(FakeAgentBus):
    def __init__(self):
        super().__init__()
        self.heard: list[bytes] = []
        self.broadcasts: list[bytes] = []

    def take_heard(self):
        return self.heard.pop(0) if self.heard else None

    def publish_peer(self, payload: bytes, numbers=None) -> None:
        self.broadcasts.append(payload)


@pytest.mark.parametrize(
    "changes, line",
    [
        ({"exchange": "radio"}, "exchange: Input should be 'sensed' or 'peer'"),
        (
            {"exchange": "sensed", "localisation": {"noise": 0.1}},
            "localisation: only peer mode localises agents; set exchange: peer",
        ),
        (
            {"sensing": {"noise": {"sigma": 0.1}}},
            "sensing: models the relative-position sensor, which peer mode does not have",
        ),
        (
            {"faults": {"links": [{"direction": "peer", "sender": 9, "delay": {"ms": 5}}]}},
            "faults.links[0].sender: no agent 9 in this formation",
        ),
        (
            {"faults": {"links": [{"direction": "peer", "agent": 7, "delay": {"ms": 5}}]}},
            "faults.links[0].agent: no agent 7 in this formation",
        ),
        (
            {"faults": {"links": [{"direction": "cmd", "sender": 2}]}},
            "sender names the sending end of a peer link; set direction: peer",
        ),
        (
            {"exchange": "sensed", "faults": {"links": [{"direction": "peer", "loss": {"p": 1}}]}},
            "faults.links: a direction: peer rule needs exchange: peer",
        ),
        ({"localisation": {"noise": -1.0}}, "localisation.noise"),
        (
            {"exchange": "sensed", "channel": {"range": 3.0}},
            "channel: the radio is between agents, in peer mode; set exchange: peer",
        ),
        ({"channel": {"budget_hz": 20.0}}, "channel.budget_hz: 20 is below rate_hz (50)"),
        ({"channel": {"range": -1.0}}, "channel.range"),
        ({"channel": {"shadowing_db": float("inf")}}, "channel.shadowing_db"),
        ({"channel": {"slots": 0}}, "channel.slots"),
        (
            {"peer_carriage": "direct", "channel": {"range": 2.0}},
            "channel: the radio model sits in the simulated channel",
        ),
        (
            {
                "peer_carriage": "direct",
                "faults": {"links": [{"direction": "peer", "duplicate": 1}]},
            },
            "faults.links: direction: peer rules act in the simulated channel",
        ),
        (
            {"exchange": "sensed", "peer_carriage": "direct"},
            "peer_carriage: only peer mode carries broadcasts; set exchange: peer",
        ),
        ({"peer_carriage": "carrier-pigeon"}, "peer_carriage: Input should be"),
        ({"localisation": {"bias_tau": 0.0}}, "localisation.bias_tau"),
        ({"localisation": {"heading_bias_deg": float("nan")}}, "localisation.heading_bias_deg"),
        # outages on peer links (kind: link)
        (
            {
                "faults": {
                    "outages": [{"kind": "deaf", "sender": 2, "agent": 3, "start": 0, "end": 1}]
                }
            },
            "sender names the sending end of a cut peer link; set kind: link",
        ),
        (
            {
                "faults": {
                    "outages": [{"kind": "link", "sender": 9, "agent": 3, "start": 0, "end": 1}]
                }
            },
            "faults.outages[0].sender: no agent 9 in this formation",
        ),
        (
            {"faults": {"outages": [{"kind": "link", "agent": 3, "start": 2, "end": 1}]}},
            "end must be after start",
        ),
        (
            {"faults": {"outages": [{"kind": "link", "agent": 3, "start": -1, "end": 1}]}},
            "faults.outages[0].start: must be a finite number >= 0",
        ),
        (
            {
                "exchange": "sensed",
                "faults": {"outages": [{"kind": "link", "agent": 3, "start": 0, "end": 1}]},
            },
            "faults.outages: a kind: link outage cuts a peer link; set exchange: peer",
        ),
        (
            {
                "peer_carriage": "direct",
                "faults": {"outages": [{"kind": "link", "agent": 3, "start": 0, "end": 1}]},
            },
            "faults.outages: kind: link outages act in the simulated channel",
        ),
    ],
)
def test_bad_peer_input_is_one_line_each(changes, line):
    with pytest.raises(ConfigError) as raised:
        _config(**changes)
    lines = raised.value.lines
    assert len(lines) == 1 and line in lines[0], lines


def test_a_sensed_config_is_unchanged_by_peer_mode_existing():
    config = parse_config(dict(FOUR))
    assert config.exchange == "sensed" and config.localisation is None
    assert config.faults.link(3, "sense").delay is None


def test_the_receiver_holds_the_newest_broadcast_of_each_parent_and_ignores_the_rest():
    table = NeighbourTable(parents=(2, 3), stale_after=0.2)
    assert STALE_TOLERANCE == 1e-9
    assert table.offer(2, Heard(5, 1.0, 0.0, 0.0), now=1.02)
    assert not table.offer(2, Heard(4, 1.0, 9.0, 9.0), now=1.02)  # an older seq
    assert not table.offer(1, Heard(9, 1.0, 9.0, 9.0), now=1.02)  # not a parent
    assert (table.ignored_old, table.ignored_foreign) == (1, 1)
    assert table.fresh(1.02) is None  # parent 3 never heard: no command
    assert table.offer(3, Heard(6, 1.01, 1.0, 0.0), now=1.02)
    assert [h.seq for h in table.fresh(1.2)] == [5, 6]
    # each neighbour's age on its own: parent 2 goes stale first, parent 3 is still fresh
    assert table.stale(table.held[2], 1.2 + 1e-6) and not table.stale(table.held[3], 1.2 + 1e-6)
    assert table.fresh(1.2 + 1e-6) is None
    # once the held one is stale, an older seq is taken again (a sender that restarted)
    assert table.offer(2, Heard(0, 1.3, 2.0, 0.0), now=1.31)


def test_the_agent_builds_relative_positions_in_its_own_estimated_frame():
    formation = Formation(_config())
    bus = FakePeerBus()
    agent = PeerAgent(formation, 4, bus, lockstep=True)
    bus.on_tick(agent.on_tick)
    heading = 0.7
    bus.deliver_sense(encode_loc(10, 0.2, 1.0, 1.0, heading))
    bus.heard += [
        encode_peer(2, 9, 0.18, 2.0, 1.0),
        encode_peer(3, 9, 0.18, 1.5, 2.0),
        encode_peer(1, 9, 0.18, 9.0, 9.0),  # agent 1 is not a parent of 4: ignored
    ]
    bus.deliver_tick(encode_tick(10, 0.2))
    (broadcast,) = [decode_peer(p) for p in bus.broadcasts]
    assert (broadcast.id, broadcast.seq, broadcast.t, broadcast.p) == (4, 10, 0.2, (1.0, 1.0))
    rel = {
        2: relative_in_frame(1.0, 1.0, heading, 2.0, 1.0),
        3: relative_in_frame(1.0, 1.0, heading, 1.5, 2.0),
    }
    assert bus.cmds[-1].u == agent.law(rel) and bus.cmds[-1].u != (0.0, 0.0)
    assert agent.table.ignored_foreign == 1
    # parent 3 falls silent: its broadcast goes stale on its own and the agent holds still
    bus.deliver_sense(encode_loc(25, 0.5, 1.0, 1.0, heading))
    bus.heard.append(encode_peer(2, 24, 0.48, 2.0, 1.0))
    bus.deliver_tick(encode_tick(25, 0.5))
    assert bus.cmds[-1].u == (0.0, 0.0) and agent.stale_ticks == 1


def test_the_receivers_geometry_is_the_bridge_sensors():
    from swarm.sim_bridge.sensors import Sensors

    config = parse_config(dict(FOUR))
    formation = Formation(config)
    sensors = Sensors(formation, seed=4)
    p = np.random.default_rng(1).normal(size=(4, 2))
    for agent in formation.ids:
        for parent, (dx, dy) in sensors.rel(p, agent).items():
            x, y = relative_in_frame(*p[agent - 1], sensors.angles[agent - 1], *p[parent - 1])
            assert math.isclose(x, dx, abs_tol=1e-15) and math.isclose(y, dy, abs_tol=1e-15)


def test_a_common_bias_cancels_in_a_difference_and_a_per_agent_bias_does_not():
    p = np.zeros((4, 2))
    angles = np.zeros(4)
    common = Localiser(LocalisationConfig(common_bias_sigma=3.0), 4, seed=1, dt=0.02)
    fix, _ = common.fix(p, angles)
    assert np.abs(fix).max() > 0.1  # every agent is off by metres...
    assert np.abs(fix - fix[0]).max() < 1e-12  # ...by the same: differences are exact
    own = Localiser(LocalisationConfig(bias_sigma=3.0, bias_tau=60.0), 4, seed=1, dt=0.02)
    fix, _ = own.fix(p, angles)
    assert np.abs(fix - fix[0]).max() > 0.1
    heading = Localiser(LocalisationConfig(heading_bias_deg=15.0), 4, seed=1, dt=0.02)
    _, h = heading.fix(p, angles)
    assert np.allclose(np.abs(np.rad2deg(h)), 15.0)


def test_the_localisation_errors_are_seeded():
    config = LocalisationConfig(noise=0.1, bias_sigma=0.2, heading_noise_deg=2.0)
    p = np.ones((3, 2))
    a = [Localiser(config, 3, seed=7, dt=0.02).fix(p, np.zeros(3)) for _ in range(2)]
    b = Localiser(config, 3, seed=8, dt=0.02).fix(p, np.zeros(3))
    assert np.array_equal(a[0][0], a[1][0]) and not np.array_equal(a[0][0], b[0])


def test_each_peer_link_has_its_own_seeded_stream_and_records_both_ids():
    data = {"links": [{"direction": "peer", "loss": {"kind": "iid", "p": 0.5}}]}
    config = _config(faults=data)
    formation = Formation(config)
    assert peer_links(formation) == [(1, 2), (1, 3), (2, 3), (2, 4), (3, 4)]

    def fates(seed):
        channel = PeerChannel(config, formation, seed)
        for tick in range(40):
            for sender in formation.ids:
                channel.submit(sender, b"m", tick, tick * 0.02)
        channel.due(10.0)
        return channel

    one, again, other = fates(3), fates(3), fates(4)
    assert one.summary() == again.summary() and one.summary() != other.summary()
    drops = one.take_faults()
    assert drops and all(r["direction"] == "peer" and "from" in r for r in drops)
    assert all((r["from"], r["agent"]) in peer_links(formation) for r in drops)
    ratio = one.summary()["2->4"]["delivery_ratio"]
    assert 0.2 < ratio < 0.8


def test_the_channel_hands_on_in_delivery_order_whether_a_link_is_queued_or_not():
    # links without faults skip the heap while nothing is queued (PeerChannel._now); the
    # order must stay the heap's: by delivery time, ties in submission order
    data = {"links": [{"direction": "peer", "sender": 2, "delay": {"ms": 30}}]}
    config = _config(faults=data)
    channel = PeerChannel(config, Formation(config), 3)
    submitted, out = [], []
    for tick in range(12):
        now = tick * 0.02
        slot = [(sender, (tick, sender), tick) for sender in (1, 2, 3)]
        channel.submit_slot(now, slot)
        for sender, msg, _ in slot:
            delay = 0.03 if sender == 2 else 0.0
            submitted += [(now + delay, msg, r) for r in channel.children.get(sender, ())]
        if tick % 3 != 1:  # some slots wait for a later hand-on
            out += [(d.deliver_at, d.msg, d.receiver) for d in channel.due(now)]
    out += [(d.deliver_at, d.msg, d.receiver) for d in channel.due(10.0)]
    expected = sorted(submitted, key=lambda item: item[0])  # stable: submission order on ties
    assert [(m, r) for _, m, r in out] == [(m, r) for _, m, r in expected]
    assert all(math.isclose(a, b) for (a, _, _), (b, _, _) in zip(out, expected))


def test_the_peer_twin_refuses_what_it_does_not_model_in_one_line():
    from swarm.formation.twin import unsupported

    config = _config(plant={"model": "first_order", "tau": 0.1})
    problem = unsupported(config)
    assert problem and "single-integrator" in problem and "\n" not in problem
    assert unsupported(_config()) is None
    # faults on the localisation and command links, and outages, it models
    faults = {
        "links": [{"direction": "sense", "delay": {"ms": 5}}],
        "outages": [{"agent": 2, "kind": "mute", "start": 0.5, "end": 1.0}],
    }
    assert unsupported(_config(faults=faults)) is None


def test_a_heading_bias_changes_a_peer_run():
    from swarm.formation.twin import run_twin

    clean = run_twin([_config()], 6.0)
    biased = run_twin([_config(localisation={"heading_bias_deg": 15.0})], 6.0)
    assert not np.array_equal(clean.states, biased.states)
    assert clean.verdict(0)["converged"]


def test_the_schema_verb_writes_the_peer_messages(tmp_path):
    from swarm.runtime.schemas import write_schemas

    names = {path.stem for path in write_schemas(tmp_path)}
    assert {"loc", "peer"} <= names
    schema = yaml.safe_load((tmp_path / "peer.json").read_text())
    assert set(schema["required"]) == {"v", "id", "seq", "t", "p"}


def test_the_mirrored_constants_match_the_runtime():
    from swarm.agent import core, peer
    from swarm.formation import exchange_twin

    assert STALE_TOLERANCE == core.STALE_TOLERANCE
    assert exchange_twin.HEARD_SLOTS == peer.HEARD_SLOTS


def test_the_radio_delivery_curve_and_contention():
    from swarm.formation.exchange_config import ChannelConfig

    radio = ChannelConfig(range=10.0, exponent=2.0, shadowing_db=4.0, slots=4)
    assert radio.delivery(10.0) == pytest.approx(0.5)
    assert radio.delivery(5.0) > 0.9 and radio.delivery(20.0) < 0.1
    assert radio.delivery(0.0) == 1.0
    steeper = ChannelConfig(range=10.0, exponent=4.0, shadowing_db=4.0)
    assert steeper.delivery(14.0) < radio.delivery(14.0)
    hard = ChannelConfig(range=10.0, shadowing_db=0.0)
    assert (hard.delivery(9.99), hard.delivery(10.01)) == (1.0, 0.0)
    assert radio.survives_contention(1) == 1.0
    assert radio.survives_contention(3) == pytest.approx(0.75**2)


def test_the_radio_drops_by_range_contention_and_budget_with_their_causes():
    config = _config(channel={"range": 1.0, "shadowing_db": 0.0, "slots": 2, "budget_hz": 50.0})
    formation = Formation(config)
    channel = PeerChannel(config, formation, 1)
    far = [[0.0, 0.0], [0.5, 0.0], [5.0, 0.0], [0.5, 0.5]]  # agent 3 out of every range
    for tick in range(20):
        slot = [(a, b"m", tick) for a in formation.ids]
        channel.submit_slot(tick * 0.02, slot, far)
    causes = {r["cause"] for r in channel.take_faults() if r["kind"] == "drop"}
    assert {"range", "contention"} <= causes
    links = channel.summary()
    assert links["1->3"]["delivery_ratio"] == 0.0 and links["1->3"]["distance"] == 5.0
    # a sender broadcasting faster than its budget loses the excess
    for k in range(10):
        channel.submit_slot(1.0 + k * 0.001, [(1, b"m", 100 + k)], far)
    assert "budget" in {r["cause"] for r in channel.take_faults() if r["kind"] == "drop"}


def _peer_lockstep(config, duration: float):
    """A real `Bridge` in peer mode with real `PeerAgent`s on fake buses, in this process."""
    from swarm.runtime.messages import decode_tick
    from swarm.sim_bridge.bridge import Bridge, BridgeOptions, Limits
    from swarm.sim_bridge.sink import NullRecorder
    from swarm.sim_bridge.testing import FakeBridgeBus, FakeClock

    class States(NullRecorder):
        active = True

        def __init__(self):
            self.samples = []

        def state(self, t, positions):
            self.samples.append(positions.copy())

    formation = Formation(config)
    clock = FakeClock()
    bus = FakeBridgeBus(formation.ids, clock)
    recorder = States()
    options = BridgeOptions(lockstep=True, start_timeout=0.0, limits=Limits(duration=duration))
    bridge = Bridge(formation, bus, options, recorder=recorder, clock=clock)
    agents = {a: PeerAgent(formation, a, FakePeerBus(), lockstep=True) for a in formation.ids}
    bus.on_sense = lambda a, payload: agents[a].bus.deliver_sense(payload)
    bus.on_heard = lambda a, payload: agents[a].bus.heard.append(payload)

    def tick(payload):
        decode_tick(payload)
        for a, agent in agents.items():
            agent.on_tick(payload)
            for broadcast in agent.bus.broadcasts:  # published before the command
                bus.send_broadcast(a, broadcast)
            for cmd in agent.bus.cmd_payloads:
                bus.send_cmd(a, cmd)
            agent.bus.broadcasts.clear()
            agent.bus.cmd_payloads.clear()
            agent.bus.status_payloads.clear()

    bus.on_tick = tick
    for a in formation.ids:
        bus.join(a)
    verdict = bridge.run()
    return verdict, np.array(recorder.samples)


@pytest.mark.parametrize(
    "changes",
    [
        {},
        {
            "faults": {
                "links": [
                    {"direction": "peer", "delay": {"ms": 30, "jitter_ms": 10, "reorder": True}},
                    {"direction": "peer", "sender": 2, "loss": {"kind": "iid", "p": 0.3}},
                    {"direction": "peer", "duplicate": 0.2},
                ]
            },
            "localisation": {"noise": 0.01, "bias_sigma": 0.02, "heading_bias_deg": 10.0},
        },
        {"channel": {"range": 1.02, "exponent": 3.0, "slots": 3, "budget_hz": 50.0}},
    ],
    ids=["clean", "faults-and-errors", "radio"],
)
def test_a_peer_bridge_with_agents_in_this_process_is_the_peer_twins_bit_for_bit(changes):
    from swarm.formation.twin import run_twin

    config = _config(**changes)
    verdict, recorded = _peer_lockstep(config, 1.0)
    twin = run_twin([config], 1.0)
    assert recorded.shape == twin.positions(0).shape == (51, 4, 2)
    assert np.array_equal(recorded, twin.positions(0))
    assert set(verdict["peer"]["links"]) == {"1->2", "1->3", "2->3", "2->4", "3->4"}
    assert verdict["peer"]["broadcasts"] == 4 * 50 and verdict["peer"]["malformed"] == 0


def test_a_lockstep_agent_keeps_a_broadcast_of_this_tick_for_the_next():
    """With nothing between the agents (peer_carriage: direct) a faster parent's broadcast
    of tick k can arrive before its child's tick k: it is for tick k + 1, as in the channel."""
    formation = Formation(_config())
    bus = FakePeerBus()
    agent = PeerAgent(formation, 2, bus, lockstep=True)
    bus.on_tick(agent.on_tick)
    bus.deliver_sense(encode_loc(7, 0.14, 2.0, 0.0, 0.0))
    bus.heard.append(encode_peer(1, 7, 0.14, 0.0, 0.0))  # parent 1's broadcast of tick 7
    bus.deliver_tick(encode_tick(7, 0.14))
    assert bus.cmds[-1].u == (0.0, 0.0) and 1 not in agent.table.held
    bus.deliver_sense(encode_loc(8, 0.16, 2.0, 0.0, 0.0))
    bus.deliver_tick(encode_tick(8, 0.16))
    assert agent.table.held[1].seq == 7 and bus.cmds[-1].u != (0.0, 0.0)


def test_the_fault_flags_go_on_the_peer_links_in_peer_mode():
    from swarm.runtime.run_config import parse_config as parse_run_config
    from swarm.tools.flags.overlay import overlay

    sensed = parse_run_config(dict(FOUR))
    peer = overlay(sensed, exchange="peer", delay_ms=20.0, drop=0.1)
    assert peer.exchange == "peer"
    (rule,) = peer.faults.links
    assert rule.direction == "peer" and rule.delay.ms == 20.0 and rule.loss.p == 0.1
    assert peer.faults.link(3, "sense").delay is None  # the localisation link stays clean
    assert peer.faults.peer_link(2, 3).delay.ms == 20.0
    (rule,) = overlay(sensed, delay_ms=20.0).faults.links
    assert rule.direction == "both"  # sensed: as before
    with pytest.raises(ValueError, match="--exchange: must be sensed or peer"):
        overlay(sensed, exchange="mesh")


def test_the_bridge_drops_a_broadcast_that_speaks_for_another_agent_or_is_malformed():
    from swarm.sim_bridge.bridge import Bridge, BridgeOptions
    from swarm.sim_bridge.testing import FakeBridgeBus, FakeClock

    formation = Formation(_config())
    clock = FakeClock()
    bus = FakeBridgeBus(formation.ids, clock)
    bridge = Bridge(formation, bus, BridgeOptions(lockstep=True), clock=clock)
    bus.send_broadcast(2, encode_peer(3, 0, 0.0, 1.0, 1.0))  # agent 2 speaking for agent 3
    bus.send_broadcast(2, b'{"v":1,"id":2}')
    bus.send_broadcast(99, encode_peer(99, 0, 0.0, 1.0, 1.0))  # not in the formation: foreign
    bus.send_broadcast(2, encode_peer(2, 0, 0.0, 1.0, 1.0))
    bridge.peer.take_broadcasts(0.0)
    assert bridge.peer.malformed == 2 and bridge.peer.broadcasts == 1 and bus.foreign == 1
    # agent 2's one broadcast went to each of its children, 3 and 4, unchanged
    assert sorted(a for a, _ in bus.heard_payloads) == [3, 4]
    assert {p for _, p in bus.heard_payloads} == {encode_peer(2, 0, 0.0, 1.0, 1.0)}


def test_the_scene_draws_each_peer_link_coloured_by_its_delivery_ratio():
    import json as json_

    from swarm.sim_bridge.foxglove_scene import PEER_LINKS, SceneEncoder

    formation = Formation(_config())
    p = np.array([[0.0, 0.0], [1.0, 0.0], [0.5, 0.8], [1.5, 0.8]])
    plain = json_.loads(SceneEncoder(formation)(0.0, p))
    links = [(1, 2, 1.0), (1, 3, 0.95), (2, 3, 0.6), (2, 4, 0.1), (3, 4, None)]
    scene = json_.loads(SceneEncoder(formation)(0.0, p, links=lambda: links))
    extra = scene["entities"][0]["lines"][len(plain["entities"][0]["lines"]) :]
    assert [line["color"] for line in extra] == [colour for _, colour in PEER_LINKS]
    assert [len(line["points"]) for line in extra] == [4, 2, 4]  # 2, 1 and 2 links


def test_the_peer_stage_gives_the_scene_each_links_recent_delivery_ratio():
    config = _config(faults={"links": [{"direction": "peer", "sender": 2, "loss": {"p": 1.0}}]})
    from swarm.sim_bridge.bridge import Bridge, BridgeOptions
    from swarm.sim_bridge.testing import FakeBridgeBus, FakeClock

    formation = Formation(config)
    bus = FakeBridgeBus(formation.ids, FakeClock())
    bridge = Bridge(formation, bus, BridgeOptions(lockstep=True))
    for a in formation.ids:
        bus.send_broadcast(a, encode_peer(a, 0, 0.0, 0.0, 0.0))
    bridge.peer.take_broadcasts(0.0)
    ratios = {(s, r): ratio for s, r, ratio in bridge.peer.scene_links()}
    assert ratios[(1, 2)] == 1.0 and ratios[(2, 3)] == 0.0 and ratios[(2, 4)] == 0.0
    assert all(ratio is None for _, _, ratio in bridge.peer.scene_links())  # nothing new sent
    # the live view keeps its own snapshot of the totals: the recording's ratios stay its own
    from swarm.sim_bridge.live import link_ratios

    totals = {(s, r): (sent, got) for s, r, sent, got in bridge.peer.scene_links.totals()}
    assert totals[(1, 2)] == (1, 1) and totals[(2, 3)] == (1, 0)
    drawn: dict = {}
    live = {(s, r): x for s, r, x in link_ratios(drawn, bridge.peer.scene_links.totals())}
    assert live == {**ratios}
    assert all(x is None for _, _, x in link_ratios(drawn, bridge.peer.scene_links.totals()))


def test_the_live_view_draws_the_peer_links_of_a_bridge_scene_call(monkeypatch):
    """LiveServer.scene takes the links' totals on the bridge's thread; its publisher draws
    them coloured by delivery ratio (in process, the server on a free loopback port)."""
    import json as json_

    from swarm.sim_bridge.foxglove_scene import PEER_LINKS
    from swarm.sim_bridge.live import LiveServer

    class Links:
        def __init__(self):
            self.calls, self.rows = 0, [(1, 2, 10, 10), (2, 4, 10, 3)]

        def __call__(self):  # the recording's: the live view must not call it
            self.calls += 1
            return []

        def totals(self):
            return list(self.rows)

    formation = Formation(_config())
    server = LiveServer(formation, port=0, picture_hz=1e6)
    try:
        logged = []
        monkeypatch.setattr(server, "_log", lambda channel, data, t: logged.append((channel, data)))
        server._closing.set()  # the publisher thread stops: the test drives it
        server._thread.join(2.0)
        links = Links()
        p = np.array([[0.0, 0.0], [1.0, 0.0], [0.5, 0.8], [1.5, 0.8]])
        server.state(0.5, p)
        server.scene(0.5, p, links=links)
        server._wanted = {server._scene}
        server._send_picture()
    finally:
        server._stop_server()
    assert links.calls == 0
    (scene,) = [json_.loads(data) for channel, data in logged if channel is server._scene]
    colours = [line["color"] for line in scene["entities"][0]["lines"]]
    assert PEER_LINKS[0][1] in colours and PEER_LINKS[2][1] in colours  # 100 % and 30 %
    assert PEER_LINKS[1][1] not in colours


def test_the_peer_twin_models_the_loc_and_cmd_links_and_cut_peer_links():
    """Each changes the run, and a cut peer link loses exactly its copies while it lasts
    (tests/test_exchange_network.py checks the twin against real runs bit for bit)."""
    from swarm.formation.exchange import PeerChannel
    from swarm.formation.graph import Formation
    from swarm.formation.twin import run_twin

    clean = run_twin([_config()], 2.0).states
    for faults in (
        {"links": [{"direction": "sense", "loss": {"kind": "iid", "p": 0.3}}]},
        {"links": [{"direction": "cmd", "delay": {"ms": 30}}]},
        {"outages": [{"agent": 3, "kind": "deaf", "start": 0.2, "end": 0.6}]},
        {"outages": [{"kind": "link", "sender": 1, "agent": 3, "start": 0.2, "end": 0.6}]},
    ):
        assert not np.array_equal(run_twin([_config(faults=faults)], 2.0).states, clean), faults
    config = _config(faults={"outages": [{"kind": "link", "agent": 4, "start": 0.1, "end": 0.3}]})
    channel = PeerChannel(config, Formation(config), 0)
    for tick in range(20):
        channel.submit_slot(tick / 50, [(a, b"x", tick) for a in (1, 2, 3, 4)])
        channel.due(tick / 50)
    stats = channel.summary()
    assert stats["2->4"]["dropped"] == stats["3->4"]["dropped"] == 10  # ticks 5..14
    assert stats["1->3"]["dropped"] == 0
    records = channel.take_faults()
    starts = {(r["from"], r["agent"]) for r in records if r.get("phase") == "start"}
    assert starts == {(2, 4), (3, 4)}
    assert {r["cause"] for r in records if r["kind"] == "drop"} == {"outage"}
