"""The bridge's logic with a fake bus and a fake wall clock: lockstep ticks answered by real
`Agent`s in this process, an agent's death and rejoin, malformed and foreign messages, and
the verdict. No processes, no network (sim_bridge/testing.py)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from harness import CONFIGS
from swarm.agent.core import Agent
from swarm.agent.testing import FakeAgentBus
from swarm.formation.config import load_config
from swarm.formation.graph import Formation
from swarm.formation.twin import run_twin
from swarm.runtime.messages import Status, decode_tick, encode_cmd, encode_status
from swarm.sim_bridge import ledger as ledgers
from swarm.sim_bridge.bridge import FINAL_AFTER_TOKEN, Bridge, BridgeOptions, Limits
from swarm.sim_bridge.sink import NullRecorder
from swarm.sim_bridge.testing import FakeBridgeBus, FakeClock

TRIANGLE = CONFIGS / "triangle.yaml"


@pytest.fixture(scope="module")
def triangle() -> Formation:
    return Formation(load_config(TRIANGLE))


class States(NullRecorder):
    """Keeps what the bridge records on `/state` and `/events`, and nothing else."""

    active = True

    def __init__(self):
        self.samples: list[tuple[float, np.ndarray]] = []
        self.events: list[dict] = []

    def event(self, record, t):
        self.events.append(record)

    def state(self, t, positions):
        self.samples.append((t, positions.copy()))

    @property
    def positions(self) -> np.ndarray:
        return np.array([p for _, p in self.samples])


class Agents:
    """Real agents on fake buses, wired to the bridge's fake bus: each gets its measurements
    and answers every tick the moment the bridge publishes it, unless `silent` says not."""

    def __init__(self, formation: Formation, bus: FakeBridgeBus):
        self.bus = bus
        self.agents = {
            a: Agent(formation, a, FakeAgentBus(), lockstep=True, start=None) for a in formation.ids
        }
        self.silent = lambda agent, tick: False
        self.first = lambda tick: None  # an agent whose answer arrives before the others'
        self.at_tick = {}  # tick -> what the network does first
        bus.on_sense = lambda agent, payload: self.agents[agent].bus.deliver_sense(payload)
        bus.on_tick = self._tick
        for agent in self.agents:
            bus.join(agent)

    def _tick(self, payload: bytes) -> None:
        tick = decode_tick(payload).tick
        if tick in self.at_tick:
            self.at_tick[tick]()
        first = self.first(tick)
        for agent_id in sorted(self.agents, key=lambda agent: agent != first):
            agent = self.agents[agent_id]
            if self.silent(agent_id, tick):
                agent.bus.take_sense()  # its measurement is lost on the way
                continue
            agent.on_tick(payload)
            for cmd in agent.bus.cmd_payloads:
                self.bus.send_cmd(agent_id, cmd)
            for status in agent.bus.status_payloads:
                self.bus.send_status(agent_id, status)
            agent.bus.cmd_payloads.clear()
            agent.bus.status_payloads.clear()


def lockstep(formation: Formation, duration: float, bus_type=FakeBridgeBus, **options):
    clock = FakeClock()
    bus = bus_type(formation.ids, clock)
    events = []
    recorder = States()
    bridge = Bridge(
        formation,
        bus,
        BridgeOptions(
            lockstep=True, start_timeout=0.0, limits=Limits(duration=duration), **options
        ),
        recorder=recorder,
        report=lambda event: events.append(event.to_dict()),  # as on the line
        clock=clock,
    )
    return bridge, bus, Agents(formation, bus), recorder, events


def test_a_lockstep_run_with_agents_in_this_process_is_the_twins_bit_for_bit(triangle):
    bridge, bus, _, recorded, _ = lockstep(triangle, 0.5, state_every=0.0)
    verdict = bridge.run()
    twin = run_twin([triangle.config], 0.5)
    assert len(recorded.samples) == 26
    assert np.array_equal(recorded.positions, twin.positions(0))
    assert bus.ticks == list(range(25))  # tick 25 ends the run before it is published
    assert (verdict["mode"], verdict["stopped_by"], verdict["realtime"]) == (
        "lockstep",
        "duration",
        None,
    )
    assert "tick_exchange_us" in verdict and "control_latency_us" not in verdict
    for row in verdict["per_agent"].values():
        assert (row["alive"], row["delivered"], row["sense_delivered"], row["joins"]) == (
            True,
            25,
            25,
            1,
        )
    # the wire's /state: valid JSON, the plant's positions
    state = bus.states[-1]
    assert state.positions[3] == tuple(bridge.plant.p[2])


def test_an_agent_silent_past_the_timeout_is_declared_dead_zeroed_and_rejoins_when_it_answers(
    triangle,
):
    bridge, bus, agents, recorded, events = lockstep(triangle, 1.0, lockstep_timeout=0.5)
    agents.silent = lambda agent, tick: agent == 3 and 10 <= tick < 20
    agents.first = lambda tick: 3  # its answer comes while the tick is still open
    verdict = bridge.run()
    died = [e for e in events if e["event"] == "died"]
    assert died == [{"event": "died", "t": pytest.approx(0.2), "agent": 3, "reason": "no answer"}]
    # the same event as recorded on /events: its kind after its time
    assert [list(e) for e in recorded.events if e["kind"] == "died"] == [
        ["t", "kind", "agent", "reason"]
    ]
    assert [e["kind"] for e in recorded.events] == ["joined"] * 3 + [
        "start",
        "died",
        "joined",
        "stop",
    ]
    assert [e["t"] for e in events if e["event"] == "joined" and e["agent"] == 3] == [
        0.0,
        pytest.approx(0.4),
    ]
    # dead from tick 10 to its answer at 20: its command zeroed, it stood still
    held = recorded.positions[10:21, 2]
    assert (held == held[0]).all() and not (recorded.positions[21:, 2] == held[0]).all()
    assert len(bus.senses(3)) == 50 - 10  # not measured while dead (ticks 11..20)
    row = verdict["per_agent"]["3"]
    assert (row["deaths"], row["joins"], row["alive"], row["delivered"]) == (1, 2, True, 40)
    assert verdict["agents_alive"] == 3
    # the bridge waited out the timeout on its own (fake) clock, not in real time
    assert bridge.clock() >= 0.5


def test_a_dead_agent_whose_answers_come_after_the_tick_closed_rejoins_at_the_next_tick(
    triangle,
):
    bridge, bus, agents, recorded, events = lockstep(triangle, 1.0, lockstep_timeout=0.5)
    agents.silent = lambda agent, tick: agent == 3 and 10 <= tick < 20
    # agent 3 answers last: once it is dead, the tick it answers has closed without it
    verdict = bridge.run()
    assert [e["t"] for e in events if e["event"] == "joined" and e["agent"] == 3] == [
        0.0,
        pytest.approx(0.42),  # its answer to tick 20 arrives while tick 21 is open
    ]
    row = verdict["per_agent"]["3"]
    assert (row["deaths"], row["joins"], row["alive"]) == (1, 2, True)
    assert not (recorded.positions[23:, 2] == recorded.positions[21, 2]).all()  # it moves again
    assert verdict["agents_alive"] == 3


def test_a_liveliness_death_and_return_are_counted_and_the_tick_does_not_wait_for_the_dead(
    triangle,
):
    bridge, bus, agents, _, events = lockstep(triangle, 0.6)
    agents.at_tick = {10: lambda: bus.leave(2), 15: lambda: bus.join(2)}
    agents.silent = lambda agent, tick: agent == 2 and 10 <= tick < 15
    verdict = bridge.run()
    assert [(e["agent"], e["reason"]) for e in events if e["event"] == "died"] == [
        (2, "liveliness")
    ]
    assert bridge.clock() == 0.0  # no tick waited: the dead are not waited for
    row = verdict["per_agent"]["2"]
    assert (row["deaths"], row["joins"], row["alive"]) == (1, 2, True)


class LeavingWithTheLast(FakeBridgeBus):
    """Once `leaving` is set, that agent's token goes while the tick's last command is taken:
    after its own answer was taken in the tick's first wait (agents 1 and 2 of three)."""

    leaving = None

    def wait_cmds(self, count, timeout):
        out = super().wait_cmds(count, timeout)
        if out and not self.pending and self.leaving is not None:
            self.leave(self.leaving)
            self.leaving = None
        return out


def test_an_agent_that_dies_after_its_answer_was_taken_stays_zeroed(triangle):
    """Its command is held as it is taken and zeroed by its death, as on the wall clock; it
    is not held again once the tick is in (the dead moved on it until the watchdog's
    `cmd_timeout`, 25 ticks here, before)."""
    bridge, bus, agents, recorded, events = lockstep(triangle, 0.6, LeavingWithTheLast)
    agents.at_tick = {5: lambda: setattr(bus, "leaving", 2)}
    agents.silent = lambda agent, tick: agent == 2 and tick > 5
    bridge.run()
    assert [(e["agent"], e["reason"]) for e in events if e["event"] == "died"] == [
        (2, "liveliness")
    ]
    positions = recorded.positions[:, 1]
    assert not (positions[5] == positions[4]).all()  # it moved up to its last tick
    assert (positions[6:] == positions[5]).all()  # and not after it: zeroed at once
    assert not (recorded.positions[6:, 2] == recorded.positions[5, 2]).all()  # the others go on


class LeavingAtTheEnd(FakeBridgeBus):
    """At the end of a run, every agent's token goes at once; the final statuses of those in
    `on_time` come with it, the others' `late` polls of the bridge later (or never, if None),
    as when zenoh's control-priority undeclaration overtakes the status put before it. Each
    poll of the statuses moves the clock by 10 ms."""

    def __init__(self, formation, clock, agents, late):
        super().__init__(formation.ids, clock)
        self.agents, self.late, self.polls = agents, late, 0
        self.bridge = None

    def take_statuses(self):
        if self.bridge.alive_at_end is not None:
            self.polls += 1
            self.clock.advance(0.01)
            for agent_id, agent in self.agents.agents.items():
                if self.polls == 1:
                    self.leave(agent_id)
                if self.polls == (1 if agent_id != 2 else self.late):
                    self.send_status(agent_id, encode_status(agent.status(final=True)))
        return super().take_statuses()


@pytest.mark.parametrize("late", [5, None])
def test_a_final_status_that_comes_just_after_its_token_went_is_still_taken(triangle, late):
    clock = FakeClock()
    bus = LeavingAtTheEnd(triangle, clock, None, late)
    bridge = Bridge(
        triangle,
        bus,
        BridgeOptions(
            lockstep=True, start_timeout=0.0, limits=Limits(duration=0.2), finish_grace=3.0
        ),
        clock=clock,
    )
    bus.agents, bus.bridge = Agents(triangle, bus), bridge
    bridge.run()
    finals = {a for a in triangle.ids if bridge.ledger[a].status and bridge.ledger[a].status.final}
    ended = bus.polls * 0.01
    if late is not None:
        assert finals == {1, 2, 3} and ended == pytest.approx(late * 0.01)
    else:  # waited for a little after its token went, not for the whole grace
        assert finals == {1, 3} and FINAL_AFTER_TOKEN <= ended <= FINAL_AFTER_TOKEN + 0.02


def test_malformed_and_foreign_messages_are_counted_and_dropped_and_the_run_goes_on(triangle):
    bridge, bus, agents, _, _ = lockstep(triangle, 0.2)
    wrong_id = Status(
        v=1,
        id=1,
        t=0.0,
        mode="lockstep",
        ticks=1,
        overruns=0,
        late_ticks=0,
        max_lateness_us=0.0,
        stale_ticks=0,
        waiting_ticks=0,
        malformed=4,
        received=1,
        sent=1,
        final=False,
    )

    def noise():
        bus.send_cmd(2, b"not json")
        bus.send_cmd(2, b'{"v":1,"seq":3,"t":0.0,"u":[NaN,0],"sense_seq":3}')
        bus.send_cmd(3, encode_cmd(2, 0.1, 1.0, 0.0, 2))  # answers a tick that has passed
        bus.send_cmd(99, encode_cmd(5, 0.1, 1.0, 0.0, 5))  # not in the formation
        bus.send_cmd("x", encode_cmd(5, 0.1, 1.0, 0.0, 5))  # no id at all
        bus.send_status(2, encode_status(wrong_id))  # 2 reporting as 1
        bus.send_status(3, b"{}")
        bus.send_status(7, encode_status(wrong_id))
        bus.join(12)

    agents.at_tick = {5: noise}
    verdict = bridge.run()
    ledgers = bridge.ledger
    assert (ledgers[2].cmd_malformed, ledgers[2].status_malformed) == (2, 1)
    assert (ledgers[3].cmd_discarded, ledgers[3].status_malformed) == (1, 1)
    assert verdict["foreign_messages"] == 4
    assert verdict["per_agent"]["2"]["malformed"] == 3  # 2 commands, 1 status (none of its own)
    assert verdict["per_agent"]["3"]["superseded"] == 1
    assert all(row["delivered"] == 10 for row in verdict["per_agent"].values())
    assert verdict["stopped_by"] == "duration"


def test_in_wall_mode_a_malformed_command_is_counted_and_a_valid_one_is_held(triangle):
    bus = FakeBridgeBus(triangle.ids)
    bridge = Bridge(triangle, bus, BridgeOptions(limits=Limits(duration=1e9)))
    bridge.plant_step()
    bus.send_cmd(2, b"\xff\xfe")
    bus.send_cmd(3, encode_cmd(0, 0.0, 0.5, 0.0, 0))
    bridge.plant_step()
    assert bridge.ledger[2].cmd_malformed == 1 and bridge.ledger[2].cmd_delivered == 0
    assert bridge.ledger[3].cmd_delivered == 1
    assert np.hypot(*bridge.plant.u[2]) == pytest.approx(0.5)


def test_the_verdict_says_converged_with_exit_0_and_counts_each_agents_messages(triangle):
    bridge, _, _, _, _ = lockstep(triangle, 30.0)
    bridge.options.limits.until_converged = True
    bridge.options.limits.hold = 0.2
    verdict = bridge.run()
    assert (verdict["converged"], verdict["exit_status"], verdict["stopped_by"]) == (
        True,
        0,
        "converged",
    )
    assert verdict["agents"] == verdict["agents_alive"] == 3
    assert verdict["per_agent"]["1"]["sent"] is not None  # from the agents' statuses
    json.dumps(verdict, allow_nan=False)


@pytest.mark.parametrize("until_converged", [False, True])
def test_a_lockstep_verdict_is_that_of_every_recorded_sample(triangle, until_converged):
    # a duration run's verdict takes each sample once the tick is out; an --until-converged
    # run's at once, since it decides the stop: the same samples either way
    from swarm.formation.verdict import verdict_from_states

    bridge, _, _, recorded, _ = lockstep(triangle, 8.0)
    bridge.options.limits.until_converged = until_converged
    verdict = bridge.run()
    times = np.array([t for t, _ in recorded.samples])
    expected = verdict_from_states(triangle, times, recorded.positions)
    assert verdict["samples"] == len(recorded.samples) == expected["samples"]
    for key in ("converged", "convergence_time", "final_max_edge_error", "flips", "duration"):
        assert verdict[key] == expected[key], key
    assert verdict["stopped_by"] == ("converged" if until_converged else "duration")


def test_a_run_that_ends_before_converging_exits_3(triangle):
    verdict = lockstep(triangle, 0.1)[0].run()
    assert (verdict["converged"], verdict["exit_status"]) == (False, 3)


def test_the_per_agent_table_adds_up_the_ledger_and_the_agents_own_status():
    ledger = ledgers.Ledger(
        cmd_delivered=7,
        cmd_dropped=2,
        cmd_discarded=3,
        cmd_malformed=1,
        status_malformed=1,
        sense_sent=10,
        sense_delivered=9,
        sense_dropped=1,
        joins=2,
        deaths=1,
    )
    ledger.status = Status(
        v=1,
        id=1,
        t=1.0,
        mode="wall",
        ticks=12,
        overruns=1,
        late_ticks=2,
        max_lateness_us=80.0,
        stale_ticks=3,
        waiting_ticks=0,
        malformed=5,
        received=9,
        sent=12,
        final=True,
    )
    table = ledgers.per_agent({1: ledger, 2: ledgers.Ledger()}, alive={1}, watchdog_zeroed=[4, 0])
    assert table["1"] == {
        "alive": True,
        "overruns": 1,
        "late_ticks": 2,
        "max_lateness_us": 80.0,
        "stale_ticks": 3,
        "sent": 12,
        "delivered": 7,
        "dropped": 5,
        "lost": 2,
        "superseded": 3,
        "malformed": 7,
        "sense_sent": 10,
        "sense_delivered": 9,
        "sense_dropped": 1,
        "watchdog": 4,
        "joins": 2,
        "deaths": 1,
    }
    assert table["2"]["alive"] is False and table["2"]["sent"] is None


def test_the_bridge_publishes_null_for_a_position_that_is_not_finite(triangle):
    bus = FakeBridgeBus(triangle.ids)
    bridge = Bridge(triangle, bus, BridgeOptions(limits=Limits(duration=1e9)))
    bridge.plant.p[1, 0] = np.inf
    bridge.plant_step()
    record = json.loads(bus.state_payloads[-1], parse_constant=lambda c: pytest.fail(c))
    assert record["positions"]["2"][0] is None


def test_the_null_recorder_takes_every_call_the_recorder_takes_and_keeps_nothing():
    import inspect

    from swarm.sim_bridge.live import Tee
    from swarm.sim_bridge.recorder import Recorder

    for name in Tee.CALLS:
        ours, theirs = getattr(NullRecorder, name), getattr(Recorder, name)
        assert (
            list(inspect.signature(ours).parameters)[:3]
            == list(inspect.signature(theirs).parameters)[:3]
        ), name
    assert (NullRecorder.active, Recorder.active) == (False, True)
    assert Tee(None, NullRecorder()).active is False


def _restarting(triangle):
    """Wall mode, agent 2 restarted from t = 0.1 to 0.2: the steps before 0.3 s, the old
    process's token still standing."""
    from swarm.formation.config import parse_config
    from swarm.runtime import bridge_events as ev

    raw = triangle.config.model_dump(exclude_none=True)
    raw["scenario"] = [{"kind": "restart", "at": 0.1, "duration": 0.1, "agent": 2}]
    formation = Formation(parse_config(raw))
    clock, events = FakeClock(), []
    bus = FakeBridgeBus(formation.ids, clock)
    bridge = Bridge(
        formation,
        bus,
        BridgeOptions(limits=Limits(duration=1e9)),
        report=events.append,
        clock=clock,
    )
    for agent in formation.ids:
        bus.join(agent)
    started = lambda: [e for e in events if isinstance(e, ev.AgentStart)]  # noqa: E731
    steps = round(0.3 * formation.config.plant_hz)
    for _ in range(steps):
        bridge.plant_step()
        clock.advance(1 / formation.config.plant_hz)
    return bridge, bus, clock, started


def test_in_wall_mode_a_restart_starts_the_new_process_only_once_the_old_token_went(triangle):
    """zenoh hears one token per key: a replacement's token declared while the old one still
    stands would never be heard (counted dead all run). So the bridge holds the start back
    until it has seen the old token go, then the new one joins."""
    from swarm.sim_bridge.scenario_events import KILL_WAIT

    bridge, bus, clock, started = _restarting(triangle)
    assert started() == [] and 2 not in bridge.alive  # past 0.2 s, the old token stands
    bus.leave(2)  # the old process's token goes, late
    bridge.plant_step()
    (start,) = started()
    assert start.agent == 2 and start.t == pytest.approx(0.3)
    bus.join(2)  # the replacement's token
    bridge.plant_step()
    assert 2 in bridge.alive and bridge.ledger[2].joins == 2

    bridge, bus, clock, started = _restarting(triangle)
    clock.advance(KILL_WAIT)  # an old token that never goes holds the start back no longer
    bridge.plant_step()
    assert [e.agent for e in started()] == [2]


def test_commands_a_bus_decoded_itself_run_as_their_json_does(triangle):
    """A bus that hands `Command`s (the ROS 2 face's Twists, sim_bridge/ros2_bus.py) rather
    than JSON gives the same run, bit for bit, records the same JSON and counts what would
    not decode as malformed."""
    from swarm.runtime.messages import decode_cmd
    from swarm.sim_bridge.ros2_bus import NOT_A_CMD, command_of

    runs = []
    for decoded in (False, True):
        bridge, bus, _, recorded, _ = lockstep(triangle, 0.3, state_every=0.0)
        payloads = []
        if decoded:
            send = bus.send_cmd

            def send_decoded(agent, payload, send=send):
                cmd = decode_cmd(payload)
                send(agent, command_of(cmd.seq, cmd.t, *cmd.u, cmd.sense_seq))
                if agent == 2 and cmd.seq == 5:  # and a Twist whose JSON would not decode
                    send(agent, command_of(cmd.seq, cmd.t, float("nan"), 0.0, cmd.sense_seq))

            bus.send_cmd = send_decoded
        recorded.cmd_raw = lambda agent, payload, t, out=payloads, **_: out.append(
            (agent, payload, t)
        )
        verdict = bridge.run()
        runs.append((recorded.positions, payloads, verdict["per_agent"]))
    (json_positions, json_cmds, json_rows), (positions, cmds, rows) = runs
    assert command_of(1, 0.02, 1e10, 0.0, None) == NOT_A_CMD
    assert cmds == json_cmds and len(cmds) == 45
    assert np.array_equal(positions, json_positions)
    assert (rows["2"].pop("malformed"), json_rows["2"].pop("malformed")) == (1, 0)
    assert rows == json_rows  # the same answers held, the same counts otherwise


def test_a_lockstep_run_records_while_its_agents_compute_and_writes_the_same_messages(
    triangle, tmp_path, monkeypatch
):
    """sink.DeferredRecorder: a lockstep run's records are made once the next tick is out;
    the file holds the very messages, in the same order, of a run that records at once."""
    from mcap.reader import make_reader

    from swarm.sim_bridge.recorder import Recorder

    def run(path, defer: bool) -> list:
        clock = FakeClock()
        bus = FakeBridgeBus(triangle.ids, clock)
        options = BridgeOptions(lockstep=True, start_timeout=0.0, limits=Limits(duration=0.2))
        recorder = Recorder(path, {"run": "deferred", "mode": "lockstep"}, triangle)
        bridge = Bridge(triangle, bus, options, recorder=recorder, clock=clock)
        assert bridge._defers_recording()
        if not defer:
            monkeypatch.setattr(bridge, "_defers_recording", lambda: False)
        Agents(triangle, bus)
        recorder.close(bridge.run())
        assert bridge.recorder is recorder
        with open(path, "rb") as handle:
            return [
                (channel.topic, message.log_time, bytes(message.data))
                for _, channel, message in make_reader(handle).iter_messages(log_time_order=False)
            ]

    deferred, direct = run(tmp_path / "deferred.mcap", True), run(tmp_path / "direct.mcap", False)
    assert sum(topic == "/state" for topic, _, _ in direct) == 11
    assert deferred == direct
