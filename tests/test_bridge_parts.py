"""The bridge's parts without a network: sensors in rotated frames, plant, watchdog."""

from __future__ import annotations

import numpy as np
import pytest

from harness import CONFIGS
from swarm.formation.config import load_config
from swarm.formation.graph import Formation
from swarm.runtime.messages import decode_sense
from swarm.sim_bridge.plant import Plant
from swarm.sim_bridge.sensors import Sensors, frame_angles


@pytest.fixture(scope="module")
def paper() -> Formation:
    return Formation(load_config(CONFIGS / "paper-fig1.yaml"))


def test_every_agent_measures_its_parents_in_its_own_turned_frame(paper):
    sensors = Sensors(paper, seed=4)
    p = paper.initial_positions()[0]
    for agent in paper.ids:
        rel = sensors.rel(p, agent)
        assert sorted(rel) == sorted(paper.roles[agent].parents)
        for nb, (dx, dy) in rel.items():
            world = p[nb - 1] - p[agent - 1]
            assert np.hypot(dx, dy) == pytest.approx(np.linalg.norm(world), rel=1e-12)  # a rotation
            assert not np.allclose((dx, dy), world, atol=1e-3)  # but not the world vector
            back = sensors.to_world(agent, dx, dy)
            assert back == pytest.approx(
                tuple(world), abs=1e-12
            )  # commands are turned back the same way


def test_frame_rotations_are_fixed_by_the_seed_and_differ_between_seeds():
    assert np.array_equal(frame_angles(10, 1), frame_angles(10, 1))
    assert not np.allclose(frame_angles(10, 1), frame_angles(10, 2))


def test_encoded_measurements_are_valid_sense_messages_and_skip_blown_up_agents(paper):
    sensors = Sensors(paper, seed=0)
    p = paper.initial_positions()[0].copy()
    messages = sensors.encode_all(7, 0.14, p, paper.ids)
    assert sorted(messages) == paper.ids
    sense = decode_sense(messages[6])
    assert (sense.seq, sense.t) == (7, 0.14)
    expected = sensors.rel(p, 6)
    assert sense.rel.keys() == expected.keys()
    assert all(sense.rel[k] == pytest.approx(expected[k]) for k in expected)
    p[2] = np.nan  # agent 3 blew up: it and the agents that measure it get nothing
    broken = sensors.encode_all(8, 0.16, p, paper.ids)
    measuring_3 = {a for a in paper.ids if 3 in paper.roles[a].parents} | {3}
    assert set(broken) == set(paper.ids) - measuring_3


def test_a_small_formation_measured_on_plain_floats_gives_numpys_numbers_bit_for_bit(paper):
    """`encode_all` of a few links computes on Python floats (`_measured`): the same bits as
    `measure`, turned frames included, and the same messages as numpy's path, blown-up
    agents (NaN, infinities, out of range) skipped alike."""
    from swarm.sim_bridge import sensors as module

    plain = Sensors(paper, seed=3)
    assert plain.links <= module.PLAIN_LINKS and plain._links is not None
    rng = np.random.default_rng(30)
    start = paper.initial_positions()[0]
    plant_p = start.copy()
    for trial in range(200):
        p = start + rng.normal(size=start.shape) * 10.0 ** rng.uniform(-8, 8)
        if trial % 50 == 49:
            plain.set_angles(rng.uniform(-np.pi, np.pi, paper.n))  # a turned frame
        bits = [value.hex() for value in plain._measured(p)]
        assert bits == [value.hex() for value in plain.measure(p).tolist()]
        # the plant's array, changed in place between ticks (`_flat`'s memoryview), and one
        # in Fortran order (its tolist)
        plant_p[...] = p
        assert [value.hex() for value in plain._measured(plant_p)] == bits
        assert [value.hex() for value in plain._measured(np.asfortranarray(p))] == bits
    numpy_path = Sensors(paper, seed=3)
    numpy_path.set_angles(plain.angles)
    numpy_path._links = None  # as a formation beyond PLAIN_LINKS computes
    p = start.copy()
    for bad in (None, np.nan, np.inf, -np.inf, 2e9):
        if bad is not None:
            p[4] = bad
        with np.errstate(invalid="ignore"):  # numpy's inf - inf, NaN as the floats' is
            assert plain.encode_all(9, 0.18, p, paper.ids) == numpy_path.encode_all(
                9, 0.18, p, paper.ids
            )
            assert plain.encode_all(9, 0.18, p, paper.ids[:4]) == numpy_path.encode_all(
                9, 0.18, p, paper.ids[:4]
            )
        numbers = plain.numbers_of(9, 0.18, paper.ids)  # NaN included: compared as written
        assert repr(numbers) == repr(numpy_path.numbers_of(9, 0.18, paper.ids))


def test_the_plant_holds_each_command_and_integrates_it():
    plant = Plant(np.zeros((2, 2)))
    plant.hold(0, 1.0, -2.0, t=0.0)
    plant.step(0.01, steps=10)
    assert plant.p[0] == pytest.approx((0.1, -0.2)) and plant.p[1] == pytest.approx((0.0, 0.0))


def test_the_watchdog_zeroes_a_silent_agent_once_and_lets_it_resume():
    plant = Plant(np.zeros((2, 2)))
    plant.hold(0, 1.0, 0.0, t=0.0)
    plant.hold(1, 1.0, 0.0, t=0.0)
    assert list(plant.watchdog(0.4, cmd_timeout=0.5)) == []
    plant.hold(1, 1.0, 0.0, t=0.45)
    assert list(plant.watchdog(0.6, cmd_timeout=0.5)) == [0]
    assert list(plant.watchdog(0.7, cmd_timeout=0.5)) == []  # counted once per silence
    assert plant.u[0] == pytest.approx((0.0, 0.0)) and plant.u[1] == pytest.approx((1.0, 0.0))
    plant.hold(0, 0.5, 0.0, t=0.8)
    assert plant.u[0] == pytest.approx((0.5, 0.0)) and list(plant.watchdog_zeroed) == [1, 0]


def test_the_watchdogs_shortcut_while_every_command_is_fresh_changes_nothing():
    """`Plant.watchdog` returns at once while no agent is silent and no command is older
    than `cmd_timeout`; against the whole computation on random holds, zeros and times."""

    def reference(plant, t, cmd_timeout):  # what watchdog computed before the shortcut
        silent = (t - plant.held_since) > cmd_timeout
        newly = silent & ~plant._silent & np.isfinite(plant.held_since)
        plant._silent = silent
        if silent.any():
            plant.u[silent] = 0.0
        plant.watchdog_zeroed += newly
        return np.flatnonzero(newly)

    rng = np.random.default_rng(4)
    for _ in range(100):
        n = int(rng.integers(1, 6))
        fast, full = Plant(np.zeros((n, 2))), Plant(np.zeros((n, 2)))
        cmd_timeout = float(rng.choice([0.0, 0.01, 0.05, 0.25, np.inf]))
        t = 0.0
        for _ in range(200):
            t += float(rng.choice([0.0, 0.005, 0.005, 0.05, 0.3]))
            for _ in range(int(rng.choice([0, 0, 1, 2, n]))):
                index, ux, uy = int(rng.integers(n)), *rng.normal(size=2)
                held_at = t - float(rng.choice([0.0, 0.0, 0.01]))
                fast.hold(index, ux, uy, held_at)
                full.hold(index, ux, uy, held_at)
            if rng.random() < 0.02:
                index = int(rng.integers(n))
                fast.zero(index)
                full.zero(index)
            assert list(fast.watchdog(t, cmd_timeout)) == list(reference(full, t, cmd_timeout))
            assert (fast.u == full.u).all() and (fast._silent == full._silent).all()
            assert (fast.watchdog_zeroed == full.watchdog_zeroed).all()


def test_each_agents_rows_of_the_measurement_are_its_neighbours_in_order(paper):
    sensors = Sensors(paper, seed=2)
    p = paper.initial_positions()[0]
    rows = sensors.measure(p).reshape(-1, 2)
    assert sensors.links == len(rows) == sum(len(sensors.neighbours[a]) for a in paper.ids)
    for agent in paper.ids:
        first, end = sensors.rows[agent]
        assert rows[first:end].tolist() == [list(v) for v in sensors.rel(p, agent).values()]


def test_a_ticks_holds_at_once_decide_count_and_turn_as_one_hold_at_a_time(paper):
    """`Bridge._hold_all` (one `Plant.hold_rows` for a tick's commands) against `_hold` agent
    by agent: newer, older and equal seqs, a held command timed out, random commands in turned
    frames; the plant's arrays and every ledger the same, bit for bit."""
    from swarm.runtime.messages import Cmd
    from swarm.sim_bridge.bridge import Bridge, BridgeOptions, Packet
    from swarm.sim_bridge.testing import FakeBridgeBus

    rng = np.random.default_rng(3)
    bridges = [Bridge(paper, FakeBridgeBus(paper.ids), BridgeOptions(lockstep=True)) for _ in "ab"]
    timeout = paper.config.cmd_timeout
    for step in range(40):
        t = 0.01 * step + (3 * timeout if step == 20 else 0.0)  # at 20: every held one timed out
        agents = sorted(rng.choice(paper.ids, size=int(rng.integers(2, 11)), replace=False))
        if step % 5 == 4:  # a lockstep tick: every agent answers, each newer (hold_rows' slices)
            agents = list(paper.ids)
        packets = {}
        for agent in agents:
            seq = int(max(0, step + rng.integers(-3, 2)))  # some older than the held one
            seq += 100 * (step % 5 == 4)
            u = tuple(float(v) for v in rng.normal(0.0, 10.0 ** rng.integers(-3, 4), 2))
            cmd = Cmd(v=1, seq=seq, t=t, u=u, sense_seq=seq)
            packets[int(agent)] = Packet(seq, b"", cmd)
        one_by_one, at_once = bridges
        for agent in agents:
            one_by_one._hold(int(agent), packets[int(agent)].cmd, t)
        at_once._hold_all([int(a) for a in agents], packets, t)
        for name in ("u", "held_since", "_silent"):
            assert (
                getattr(one_by_one.plant, name).tobytes() == getattr(at_once.plant, name).tobytes()
            )
        assert one_by_one.plant._fresh_since == at_once.plant._fresh_since
        assert one_by_one.ledger == at_once.ledger
    discarded = sum(ledger.cmd_discarded for ledger in at_once.ledger.values())
    assert discarded and sum(ledger.cmd_delivered for ledger in at_once.ledger.values())
    # the timeout's edge: a command as old as the held one exactly cmd_timeout after it is
    # discarded (`_hold`'s `>`), one a step later is taken
    one_by_one, at_once = (
        Bridge(paper, FakeBridgeBus(paper.ids), BridgeOptions(lockstep=True)) for _ in "ab"
    )
    for t in (0.0, timeout, 2 * timeout + 0.01):
        packets = {
            a: Packet(5, b"", Cmd(v=1, seq=5, t=t, u=(1.0, 2.0), sense_seq=5)) for a in (1, 2)
        }
        for agent in (1, 2):
            one_by_one._hold(agent, packets[agent].cmd, t)
        at_once._hold_all([1, 2], packets, t)
        assert one_by_one.ledger == at_once.ledger
        assert one_by_one.plant.held_since.tobytes() == at_once.plant.held_since.tobytes()
    assert [at_once.ledger[1].cmd_delivered, at_once.ledger[1].cmd_discarded] == [2, 1]


def test_a_ticks_measurements_handed_on_unrecorded_count_and_put_as_recorded_ones(paper):
    """`_hand_on_senses` without a recording (its plain loop) against with one: the same
    puts in the same order, the same ledgers and fault-seam counts."""
    from swarm.sim_bridge.bridge import Bridge, BridgeOptions
    from swarm.sim_bridge.testing import FakeBridgeBus

    class Recording:
        active = True

        def __init__(self):
            self.senses = []

        def sense_raw(self, agent, payload, t, **fields):
            self.senses.append((agent, payload, t))

    recording = Recording()
    plain = Bridge(paper, FakeBridgeBus(paper.ids), BridgeOptions(lockstep=True))
    recorded = Bridge(paper, FakeBridgeBus(paper.ids), BridgeOptions(lockstep=True))
    recorded.recorder = recording
    for tick in range(3):
        agents = paper.ids if tick != 1 else paper.ids[::2]
        encoded = plain.sensors.encode_all(tick, 0.01 * tick, plain.plant.p, agents)
        for bridge in (plain, recorded):
            bridge._hand_on_senses(dict(encoded), 0.01 * tick)
    assert plain.bus.sense_payloads == recorded.bus.sense_payloads
    assert [(a, p) for a, p, _ in recording.senses] == plain.bus.sense_payloads
    assert plain.ledger == recorded.ledger
    assert plain.ledger[1].sense_delivered == plain.ledger[1].sense_sent == 3
    for agent in paper.ids:
        assert plain.injector.counts(agent, "sense") == recorded.injector.counts(agent, "sense")


def test_the_serial_part_bench_times_every_piece_of_a_lockstep_tick():
    """`bridge_cpu --lockstep --serial`, structure only (a few ticks, a little memory
    written): the serial part and each piece it names, finite and positive."""
    import math

    from swarm.tools.bench.bridge_cpu import lockstep_serial_us

    alone = lockstep_serial_us(ticks=20, pieces=False, flush_mb=0.01)
    assert list(alone) == ["serial"] and math.isfinite(alone["serial"]) and alone["serial"] > 0
    pieces = lockstep_serial_us(ticks=20)
    for label in ("serial", "decode_cmd (each)", "hand_on_cmds", "  _hold_all", "encode_all"):
        assert math.isfinite(pieces[label]) and pieces[label] > 0, label
