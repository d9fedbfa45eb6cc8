"""The agent's logic with a fake bus: newest measurement only, stale -> zero, malformed
dropped and counted, lockstep answers, statuses, and its law in its own frame."""

from __future__ import annotations

import sys
import threading
import time
import types

import numpy as np
import pytest

from harness import CONFIGS
from swarm.agent.core import Agent
from swarm.agent.law import make_local_law
from swarm.agent.loop import HANDOVER_SWITCH_S, run_wall
from swarm.agent.testing import FakeAgentBus
from swarm.formation.config import load_config
from swarm.formation.graph import Formation
from swarm.formation.law import distance_law, triangle_law
from swarm.runtime.clock import LATENESS_EDGES_US
from swarm.runtime.messages import encode_sense, encode_tick


@pytest.fixture(scope="module")
def paper() -> Formation:
    return Formation(load_config(CONFIGS / "paper-fig1.yaml"))


def make_agent(formation, agent_id, **kwargs):
    bus = FakeAgentBus()
    return Agent(formation, agent_id, bus, start=0.0, **kwargs), bus


def tick_at(agent, now):
    assert now >= agent.schedule.next_deadline
    agent.tick(now)
    return agent.bus.cmds[-1]


def test_a_triangle_agent_applies_the_layered_law_to_what_it_measures(paper):
    agent, bus = make_agent(paper, 6)  # triangle (3, 5, 6)
    rel = {3: (0.4, 0.9), 5: (-0.7, 0.3)}
    bus.deliver_sense(encode_sense(0, 0.0, rel))
    cmd = tick_at(agent, 0.0)
    role = paper.roles[6]
    expected = triangle_law(
        np.array(rel[3]),
        np.array(rel[5]),
        *role.distances,
        role.area,
        paper.config.K,
        paper.config.kappa,
    )
    assert cmd.u == pytest.approx(tuple(expected), rel=1e-12)
    assert cmd.sense_seq == 0 and agent.received == 1


def test_the_local_law_turns_with_the_frame_so_no_agent_needs_world_coordinates(paper):
    rng = np.random.default_rng(3)
    for agent_id in (2, 6, 10):
        role = paper.roles[agent_id]
        law = make_local_law(role, paper.config.K, paper.config.kappa, paper.config.v_max)
        for _ in range(20):
            world = {nb: rng.normal(size=2) for nb in role.parents}
            angle = rng.uniform(0, 2 * np.pi)
            turn = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
            u_world = np.array(law({nb: tuple(v) for nb, v in world.items()}))
            u_turned = np.array(law({nb: tuple(turn.T @ v) for nb, v in world.items()}))
            assert turn @ u_turned == pytest.approx(u_world, abs=1e-9)
            if role.kind == "distance":
                assert u_world == pytest.approx(
                    distance_law(world[role.parents[0]], role.distances[0]), rel=1e-12
                )


def test_the_leader_commands_zero(paper):
    agent, bus = make_agent(paper, 1)
    bus.deliver_sense(encode_sense(0, 0.0, {}))
    assert tick_at(agent, 0.0).u == (0.0, 0.0)


def test_only_the_newest_measurement_counts_and_an_older_one_is_ignored(paper):
    agent, bus = make_agent(paper, 2)  # distance agent, parent 1
    bus.deliver_sense(encode_sense(5, 0.1, {1: (2.0, 0.0)}))
    tick_at(agent, 0.0)
    bus.deliver_sense(encode_sense(4, 0.08, {1: (3.0, 0.0)}))  # arrives late, older
    cmd = tick_at(agent, 0.02)
    assert cmd.sense_seq == 5 and agent.ignored_old == 1
    assert cmd.u == pytest.approx((3.0 * 2.0, 0.0))  # (|r|^2 - d^2) r with r = (2, 0), d = 1


def test_an_agent_commands_zero_and_counts_while_its_measurement_is_stale(paper):
    agent, bus = make_agent(paper, 2)
    assert paper.config.stale_after == 0.2  # the ticks below are placed around it
    bus.deliver_sense(encode_sense(0, 0.0, {1: (2.0, 0.0)}))
    assert tick_at(agent, 0.0).u != (0.0, 0.0)
    moving = [tick_at(agent, k * 0.02).u for k in range(1, 11)]  # up to 0.2 s: still fresh enough
    assert all(u != (0.0, 0.0) for u in moving) and agent.stale_ticks == 0
    late = [tick_at(agent, k * 0.02).u for k in range(11, 16)]
    assert all(u == (0.0, 0.0) for u in late) and agent.stale_ticks == 5
    bus.deliver_sense(encode_sense(1, 0.3, {1: (2.0, 0.0)}))
    assert tick_at(agent, 16 * 0.02).u != (0.0, 0.0)  # fresh again


def test_before_its_first_measurement_an_agent_commands_zero_and_counts_waiting_not_stale(paper):
    agent, bus = make_agent(paper, 3)
    cmds = [tick_at(agent, k * 0.02) for k in range(3)]
    assert all(c.u == (0.0, 0.0) and c.sense_seq is None for c in cmds)
    assert (agent.waiting_ticks, agent.stale_ticks) == (3, 0)


@pytest.mark.parametrize(
    "payload",
    [
        b"garbage",
        b'{"v":1,"seq":1,"t":0.0,"rel":{"1":[NaN,0]}}',
        b'{"v":9,"seq":1,"t":0.0,"rel":{"1":[1,0]}}',
        b'{"v":1,"seq":1,"t":0.0,"rel":{"7":[1,0]}}',  # lacks the neighbour agent 2 needs
        # agent 1 spelt otherwise than canonically (issue 26): nobody, not agent 1
        b'{"v":1,"seq":5,"t":0.0,"rel":{"01":[1,0]}}',
        b'{"v":1,"seq":5,"t":0.0,"rel":{"+1":[1,0]}}',
        b'{"v":1,"seq":5,"t":0.0,"rel":{" 1":[1,0]}}',
        b'{"v":1,"seq":5,"t":0.0,"rel":{"1.0":[1,0]}}',
        '{"v":1,"seq":5,"t":0.0,"rel":{"\u0661":[1,0]}}'.encode(),  # ARABIC-INDIC DIGIT ONE
        b'{"v":1,"seq":5,"t":0.0,"rel":{"1":[1,0],"0_2":[1,0]}}',
        b'{"v":1,"seq":5,"t":0.0,"rel":{},"unseen":["1"]}',
        b'{"v":1,"seq":5,"t":0.0,"rel":{},"unseen":[1.0]}',
    ],
)
def test_a_malformed_measurement_is_dropped_and_counted_and_the_held_one_kept(paper, payload):
    agent, bus = make_agent(paper, 2)
    bus.deliver_sense(encode_sense(0, 0.0, {1: (2.0, 0.0)}))
    good = tick_at(agent, 0.0)
    bus.deliver_sense(payload)
    cmd = tick_at(agent, 0.02)
    assert agent.malformed == 1 and cmd.sense_seq == 0 and cmd.u == good.u


def test_in_lockstep_an_agent_answers_each_tick_with_its_number_and_ages_by_plant_time(paper):
    agent, bus = make_agent(paper, 2, lockstep=True)
    bus.on_tick(agent.on_tick)
    bus.deliver_sense(encode_sense(10, 0.2, {1: (2.0, 0.0)}))
    bus.deliver_tick(encode_tick(10, 0.2))
    bus.deliver_tick(encode_tick(11, 0.22))  # no new measurement: 0.02 s old, still fresh
    bus.deliver_tick(encode_tick(21, 0.42))  # 0.22 s old: stale
    cmds = bus.cmds
    assert [c.seq for c in cmds] == [10, 11, 21] and [c.t for c in cmds] == [0.2, 0.22, 0.42]
    assert cmds[0].u == cmds[1].u != (0.0, 0.0) and cmds[2].u == (0.0, 0.0)
    assert agent.stale_ticks == 1
    bus.deliver_tick(b"not a tick")
    assert agent.malformed == 1 and len(bus.cmds) == 3


def test_in_lockstep_a_measurement_exactly_stale_after_old_is_fresh_despite_float_sums(paper):
    """Plant times are sums of 5 ms steps: 0.2 s after t = 0.3 s is not exactly 0.5 s."""
    agent, bus = make_agent(paper, 2, lockstep=True)
    bus.on_tick(agent.on_tick)
    taken = sum([0.005] * 60)
    now = sum([0.005] * 100)
    assert now - taken > paper.config.stale_after  # the float sums overshoot 0.2 s
    bus.deliver_sense(encode_sense(60, taken, {1: (2.0, 0.0)}))
    bus.deliver_tick(encode_tick(100, now))
    assert agent.stale_ticks == 0 and bus.cmds[-1].u != (0.0, 0.0)


def test_an_agent_publishes_its_statistics_about_once_a_second_and_a_final_one(paper):
    agent, bus = make_agent(paper, 2)
    bus.deliver_sense(encode_sense(0, 0.0, {1: (2.0, 0.0)}))
    for k in range(120):  # 2.4 s at 50 Hz
        agent.tick(
            k * 0.02 + (0.05 if k == 60 else 0.0)
        )  # one tick 50 ms late: 2 deadlines skipped
    statuses = bus.statuses
    assert [s.ticks for s in statuses] == [2, 52, 102]  # every 50 ticks, at agent 2's own one
    agent.publish_status(final=True)
    final = bus.statuses[-1]
    assert final.final and final.id == 2 and final.ticks == 120 and final.sent == 120
    assert final.late_ticks == 1 and final.max_lateness_us == pytest.approx(50_000)


def test_the_agents_of_a_swarm_publish_their_statistics_at_ticks_of_their_own(paper):
    """Every agent once a second (50 ticks at 50 Hz), each at its own tick of the second: a
    swarm's statuses do not all fall due in one tick, where they lengthened that tick's
    commands for every agent (benchmarks/README.md, "Statuses spread")."""
    due = {}
    for agent_id in paper.roles:
        agent, bus = make_agent(paper, agent_id, lockstep=True)
        bus.on_tick(agent.on_tick)
        for k in range(1, 151):
            bus.deliver_sense(encode_sense(k, k * 0.02, dict.fromkeys(agent.parents, (2.0, 0.0))))
            bus.deliver_tick(encode_tick(k, k * 0.02))
        due[agent_id] = [s.ticks for s in bus.statuses]
    assert all(len(ticks) == 3 for ticks in due.values())
    assert all(b - a == 50 for ticks in due.values() for a, b in zip(ticks, ticks[1:]))
    firsts = [ticks[0] for ticks in due.values()]
    assert sorted(firsts) == sorted(set(firsts)) and all(1 <= t <= 50 for t in firsts)


def test_a_measurement_replaced_unread_is_counted_overwritten_in_the_status(paper):
    agent, bus = make_agent(paper, 2)
    bus.deliver_sense(encode_sense(0, 0.0, {1: (2.0, 0.0)}))
    bus.deliver_sense(encode_sense(1, 0.02, {1: (2.0, 0.0)}))  # before the agent took seq 0
    agent.tick(0.0)
    agent.publish_status(final=True)
    final = bus.statuses[-1]
    assert final.received == 1 and final.overwritten == 1  # arrived: 2, taken: the newer


def run_wall_for(agent: Agent, seconds: float) -> float:
    """Run `agent` on the real clock until a timer stops it after `seconds`; the wall s it took."""
    stop = threading.Event()
    threading.Timer(seconds, stop.set).start()
    began = time.monotonic()
    run_wall([agent], stop)
    return time.monotonic() - began


def test_run_wall_ticks_on_time_without_bursts_and_stops_when_asked(paper):
    """Every deadline of the run is ticked or counted as skipped, each once, until the stop.

    The bounds come from this run's own clock, not a quiet machine's: at load 30 the 0.3 s
    timer fires up to 80 ms late, and the run then rightly covers 19-21 deadlines, not the
    15 of 0.3 s. A command's `t` is its tick's clock reading (the agent's origin is 0 here),
    so each tick names the deadline it served."""
    agent, bus = make_agent(paper, 1)
    start = agent.schedule.start = time.monotonic()
    stop, stopped_at = threading.Event(), []

    def stop_now() -> None:
        stopped_at.append(time.monotonic())
        stop.set()

    threading.Timer(0.3, stop_now).start()
    run_wall([agent], stop)
    returned = time.monotonic()
    assert returned - stopped_at[0] < 0.3  # one period's wait, not a STOP_CHECK more
    period, stats = agent.schedule.period, agent.schedule.stats
    # (+1e-6 periods: a tick exactly on its deadline must not read as the one before)
    served = [int((cmd.t - start) / period + 1e-6) for cmd in bus.cmds]
    assert served == sorted(set(served)), served  # never twice the same deadline: no bursts
    assert stats.ticks == len(served)
    # every deadline up to the last tick, run or skipped (counted as an overrun)
    assert stats.ticks + stats.overruns == served[-1] + 1, (stats.ticks, stats.overruns, served)
    # and it ticked until it was stopped: the deadlines from its start to the stop (less 3
    # periods, the slack the old 12..18 gave a 0.3 s run), none after it returned
    assert (stopped_at[0] - start) / period - 3 <= served[-1] + 1 <= (returned - start) / period + 1
    seqs = [c.seq for c in bus.cmds]
    assert seqs == sorted(set(seqs))


def test_run_wall_stops_on_sigterm_whose_handler_outlasts_the_wait_it_lands_in(paper):
    """The hang of issue 22 (docs/running.md, "Stopping"): SIGTERM lands in the loop's
    timed wait, and its handler (the real one: it sets the stop flag) returns only after
    that wait's end, as under load, where the woken thread first waits for the GIL. With
    queue.SimpleQueue the wait then went on until something was put: the loop never saw
    its flag. Here the handler takes 0.3 s, the wait is at most 0.2 s (STOP_CHECK)."""
    import signal

    from swarm.runtime.messages import encode_sense
    from swarm.runtime.signals import StopFlag, on_stop_signals

    bus = FakeAgentBus()
    agent = Agent(paper, 6, bus, start=None)  # no deadline: the loop waits STOP_CHECK at a time
    stop = StopFlag()

    def slow_stop() -> None:
        stop.set()
        until = time.monotonic() + 0.3
        while time.monotonic() < until:
            pass

    main = threading.get_ident()
    rescued = threading.Event()

    def signal_then_rescue() -> None:
        time.sleep(0.05)
        signal.pthread_kill(main, signal.SIGTERM)
        if not rescued.wait(2.5):  # a measurement wakes a wait that ignored its timeout
            bus.deliver_sense(encode_sense(0, 0.0, {3: (0.4, 0.9), 5: (-0.7, 0.3)}))

    restore = on_stop_signals(slow_stop, [signal.SIGTERM])
    helper = threading.Thread(target=signal_then_rescue)
    try:
        began = time.monotonic()
        helper.start()
        run_wall([agent], stop)
        took = time.monotonic() - began
    finally:
        rescued.set()
        helper.join()
        restore()
    assert stop.is_set() and took < 1.0, f"run_wall returned {took:.2f} s after it began"


def test_an_id_outside_the_formation_is_refused(paper):
    with pytest.raises(ValueError, match="not in formation"):
        Agent(paper, 11, FakeAgentBus())


def test_an_agent_announces_itself_only_after_it_listens_to_the_ticks(paper):
    """The bridge starts ticking when it sees the liveliness token; a tick before the
    subscription would go unanswered."""
    order = []

    class Recording(FakeAgentBus):
        def announce(self):
            order.append("announce")
            super().announce()

    class Session:  # what the driver declares on the process's session
        def declare_subscriber(self, key, callback):
            order.append(f"subscribe {key}")
            return types.SimpleNamespace(undeclare=lambda: order.append("undeclare"))

    from swarm.agent.driver import drive
    from swarm.runtime.keys import Keys

    keys = Keys("r")
    agents = [Agent(paper, agent, Recording(), lockstep=True) for agent in (2, 3)]
    stop = threading.Event()
    stop.set()
    drive(Session(), keys, agents, True, stop)
    assert order == [f"subscribe {keys.clock}", "announce", "announce", "undeclare"]


def wall_agent(formation, agent_id=2):
    """An agent as `swarm agent` makes it: no ticks until its first measurement."""
    bus = FakeAgentBus()
    return Agent(formation, agent_id, bus, start=None), bus


def sense(seq, period=0.02):
    return encode_sense(seq, seq * period, {1: (2.0, 0.0)})


def test_a_wall_clock_agent_ticks_on_each_new_measurement_right_when_it_takes_it(paper):
    agent, bus = wall_agent(paper)
    assert agent.schedule.next_deadline == float("inf")  # nothing to do before a measurement
    t0, period = 100.0, 0.02
    for k in range(5):
        bus.deliver_sense(sense(k), at=t0 + k * period)
        assert agent.sensed(t0 + k * period + 0.00045)
        # the next deadline: when this measurement goes stale (0.2 s), plus half a period
        assert agent.schedule.next_deadline == pytest.approx(t0 + k * period + 0.2 + 0.01)
    cmds = bus.cmds
    assert [c.sense_seq for c in cmds] == [c.seq for c in cmds] == [0, 1, 2, 3, 4]
    assert [c.t for c in cmds] == pytest.approx([k * period + 0.00045 for k in range(5)])
    assert agent.measured_ticks == agent.schedule.stats.ticks == 5
    assert agent.schedule.stats.max_lateness == pytest.approx(0.00045)
    status = agent.status()
    assert status.measured_ticks == 5 and sum(status.lateness_hist) == 5
    assert status.lateness_hist[LATENESS_EDGES_US.index(500)] == 5  # each 450 us after its arrival


def test_a_repeated_or_malformed_measurement_does_not_tick(paper):
    agent, bus = wall_agent(paper)
    bus.deliver_sense(sense(3), at=1.0)
    assert agent.sensed(1.001)
    deadline = agent.schedule.next_deadline
    bus.deliver_sense(sense(3), at=1.02)  # a duplicate
    assert not agent.sensed(1.021)
    bus.deliver_sense(b"garbage", at=1.022)
    assert not agent.sensed(1.023)
    assert not agent.sensed(1.024)  # nothing new at all
    assert len(bus.cmds) == 1 and agent.malformed == 1 and agent.schedule.next_deadline == deadline


def test_measurements_faster_than_a_quarter_period_wait_for_the_earliest_next_tick(paper):
    agent, bus = wall_agent(paper)
    bus.deliver_sense(sense(0), at=1.0)
    agent.sensed(1.0)
    bus.deliver_sense(sense(1), at=1.001)
    assert agent.sensed(1.001) and len(bus.cmds) == 1  # taken, not yet acted on
    assert agent.schedule.next_deadline == pytest.approx(1.0 + 0.25 * 0.02)
    agent.tick(agent.schedule.next_deadline)
    assert [c.sense_seq for c in bus.cmds] == [0, 1] and agent.measured_ticks == 1
    # with nothing new after it, the next tick is where measurement 1 goes stale (its
    # arrival + stale_after + half a period), not a period later to repeat the same command
    assert agent.schedule.next_deadline == pytest.approx(1.001 + 0.2 + 0.01)
    agent.tick(agent.schedule.next_deadline)
    assert bus.cmds[-1].u == (0.0, 0.0) and agent.stale_ticks == 1
    assert agent.schedule.next_deadline == pytest.approx(1.211 + 0.02)  # then at its rate


def test_without_measurements_a_wall_clock_agent_ticks_zero_at_its_rate_once_it_holds_a_stale_one(
    paper,
):
    agent, bus = wall_agent(paper)
    bus.deliver_sense(sense(0), at=5.0)
    agent.sensed(5.0)
    assert bus.cmds[0].u != (0.0, 0.0)
    for k in range(
        5
    ):  # deadlines from stale_after + half a period after the arrival, a period apart
        deadline = agent.schedule.next_deadline
        assert deadline == pytest.approx(5.0 + 0.21 + k * 0.02)
        agent.tick(deadline)
    cmds = bus.cmds
    assert len(cmds) == 6 and all(c.sense_seq == 0 for c in cmds)
    assert all(c.u == (0.0, 0.0) for c in cmds[1:]) and agent.stale_ticks == 5
    bus.deliver_sense(sense(20), at=5.31)  # measurements return: a tick at once, the law again
    assert agent.sensed(5.3101) and bus.cmds[-1].u != (0.0, 0.0) and bus.cmds[-1].sense_seq == 20


def test_a_deadline_tick_late_by_most_of_a_period_skips_the_next_deadline_if_it_is_too_close(
    paper,
):
    """Absolute deadlines keep the rate, but a tick that starts late by more than three
    quarters of a period (a loaded machine's thread got its turn late) would have the next
    deadline less than a quarter period after it: two ticks closer than the protocol allows
    (docs/protocol.md, "Wall-clock timing"; the kit's `throttle` saw two 1-4 ms apart at
    load 4-8). That deadline is skipped instead, counted as an overrun."""
    agent, bus = wall_agent(paper)
    bus.deliver_sense(sense(0), at=5.0)
    agent.sensed(5.0)  # stale deadlines from 5.21, a period (0.02 s) apart
    late = 5.21 + 0.017  # the next deadline, 5.23, is 3 ms after it
    agent.tick(late)
    assert agent.schedule.next_deadline == pytest.approx(5.25)
    agent.tick(agent.schedule.next_deadline)
    stats = agent.schedule.stats
    assert [c.t for c in bus.cmds[1:]] == pytest.approx([late - 5.0, 0.25])
    assert stats.ticks == 3 and stats.overruns == 1  # 5.21 late, 5.23 skipped, 5.25 on time
    # a tick late by less keeps every deadline: 5.21 late by 4 ms, then 5.23 (16 ms later)
    agent, bus = wall_agent(paper)
    bus.deliver_sense(sense(0), at=5.0)
    agent.sensed(5.0)
    agent.tick(5.21 + 0.004)
    assert agent.schedule.next_deadline == pytest.approx(5.23)
    assert agent.schedule.stats.overruns == 0


def test_a_wall_clock_agent_stalled_past_its_deadline_counts_the_skipped_ones_whatever_wakes_it(
    paper,
):
    """A stopped process resumes with a measurement and a passed deadline both waiting;
    either may be served first, and the stall must count the same."""
    counts = []
    for first in ("measurement", "deadline"):
        agent, bus = wall_agent(paper)
        bus.deliver_sense(sense(0), at=1.0)
        agent.sensed(1.0)  # deadline at 1.21
        resumed = 2.2  # stopped for 1.2 s
        bus.deliver_sense(sense(60), at=resumed)
        if first == "measurement":
            agent.sensed(resumed)
        else:
            agent.tick(resumed)
        stats = agent.schedule.stats
        counts.append((stats.overruns, stats.late_ticks))
        assert stats.max_lateness == pytest.approx(resumed - 1.21) and bus.cmds[-1].sense_seq == 60
    assert counts[0] == counts[1] == (int((2.2 - 1.21) / 0.02), 1)


def test_run_wall_ticks_on_measurements_from_another_thread_and_stops_when_asked(paper):
    """Measurements at 50 Hz from a thread, as zenoh's would deliver them: one tick each."""
    agent, bus = wall_agent(paper)
    stop = threading.Event()
    delivered = 25

    def bridge():
        start = time.monotonic()
        for k in range(delivered):
            time.sleep(max(0.0, start + k * 0.02 - time.monotonic()))
            bus.deliver_sense(sense(k), at=time.monotonic())
        time.sleep(0.05)
        stop.set()

    thread = threading.Thread(target=bridge)
    thread.start()
    began = time.monotonic()
    run_wall([agent], stop)
    thread.join()
    assert time.monotonic() - began < 2.0
    used = [c.sense_seq for c in bus.cmds]
    assert used == sorted(used) and used[0] == 0 and used[-1] == delivered - 1
    assert agent.measured_ticks >= delivered - 5  # a loaded machine may merge a few
    assert bus.announced


def test_run_wall_ticks_a_measurement_on_the_thread_that_delivers_it_and_not_once_it_returns(
    paper,
):
    """An echo answers on zenoh's receive thread; so does the agent: no hand-over to the
    loop's thread (two wake-ups a tick, and a tick that waits for the scheduler)."""
    agent, bus = wall_agent(paper)
    publishers = []
    publish = bus.publish_cmd
    bus.publish_cmd = lambda payload, u=None, more=False: (
        publishers.append(threading.get_ident()),
        publish(payload, u, more=more),
    )
    stop = threading.Event()
    delivered = threading.Event()
    loop = threading.Thread(target=run_wall, args=([agent], stop))
    loop.start()
    while not bus.announced:
        time.sleep(0.001)

    def receive(seq):
        bus.deliver_sense(sense(seq), at=time.monotonic())
        delivered.set()

    receiver = threading.Thread(target=receive, args=(0,))
    receiver.start()
    receiver.join()
    assert delivered.wait(1.0) and len(bus.cmds) == 1  # ticked before deliver_sense returned
    assert publishers == [receiver.ident]
    stop.set()
    loop.join(2.0)
    assert not loop.is_alive()
    bus.deliver_sense(sense(1), at=time.monotonic())  # after run_wall: the final status is next
    assert len(bus.cmds) == 1 and agent.ticks == 1


@pytest.mark.parametrize("polled", [False, True])
def test_run_wall_hands_a_hosts_arrivals_over_to_its_own_thread(paper, polled):
    """Several agents (a host): zenoh's receive thread only stores, so it goes on receiving
    the siblings' measurements while the loop ticks. Polled buses: the loop finds them."""
    pair = []
    for agent_id in (2, 3):
        bus = FakeAgentBus(polled=polled)
        pair.append((Agent(paper, agent_id, bus, start=None), bus))
    publishers, switches = [], []
    for _, bus in pair:
        publish = bus.publish_cmd
        bus.publish_cmd = lambda payload, u=None, more=False, publish=publish: (
            publishers.append(threading.get_ident()),
            switches.append(sys.getswitchinterval()),
            publish(payload, u, more=more),
        )
    before = sys.getswitchinterval()
    stop = threading.Event()
    loop = threading.Thread(target=run_wall, args=([agent for agent, _ in pair], stop))
    loop.start()
    while not all(bus.announced for _, bus in pair):
        time.sleep(0.001)
    for _, bus in pair:
        bus.deliver_sense(encode_sense(0, 0.0, {1: (2.0, 0.0), 2: (1.0, 1.0)}), at=time.monotonic())
    # a bound, not a speed: what is checked is the thread the commands left from
    deadline = time.monotonic() + 20.0
    while len(publishers) < 2 and time.monotonic() < deadline:
        time.sleep(0.001)
    stop.set()
    loop.join(20.0)
    # (a busy machine may let the loop tick again before it sees `stop`: count, not length)
    assert len(publishers) >= 2 and set(publishers) == {loop.ident}, publishers
    # the GIL's hand-overs between the two threads are bounded (agent/loop.py), then undone
    assert switches == [pytest.approx(HANDOVER_SWITCH_S)] * len(switches)  # kept in µs
    assert sys.getswitchinterval() == before


def test_run_wall_raises_what_broke_a_tick_on_the_delivering_thread(paper):
    """A bug in a tick must end the process as it did on the loop's own thread, not vanish
    into zenoh's callback."""
    agent, bus = wall_agent(paper)

    def broken(rel):
        raise ZeroDivisionError("a law with a bug")

    agent.law = broken
    stop = threading.Event()
    threading.Timer(0.05, lambda: bus.deliver_sense(sense(0), at=time.monotonic())).start()
    threading.Timer(2.0, stop.set).start()  # the test's own limit
    began = time.monotonic()
    with pytest.raises(ZeroDivisionError, match="a law with a bug"):
        run_wall([agent], stop)
    assert time.monotonic() - began < 1.0


def test_a_wall_clock_agent_with_no_measurement_yet_stops_when_asked_and_sends_nothing(paper):
    bus = FakeAgentBus()
    agent = Agent(paper, 2, bus, start=None)
    bus.deliver_sense(b'{"v":1,"seq":0,"t":0.0,"rel":{"7":[1,0]}}')  # lacks neighbour 1: no start
    assert run_wall_for(agent, 0.2) < 0.5
    assert bus.announced and not agent.started and agent.malformed == 1
    assert bus.cmd_payloads == [] and agent.ticks == 0


def test_a_lockstep_agent_takes_a_restarted_bridges_measurements_whose_clock_starts_again(paper):
    """A new bridge counts seq and plant time from 0: the held measurement (later t, higher
    seq) must neither be used nor keep the new ones out."""
    agent, bus = make_agent(paper, 2, lockstep=True)
    agent.bus.on_tick(agent.on_tick)
    bus.deliver_sense(encode_sense(250, 5.0, {1: (2.0, 0.0)}))
    bus.deliver_tick(encode_tick(250, 5.0))
    assert bus.cmds[-1].sense_seq == 250
    bus.deliver_tick(
        encode_tick(0, 0.0)
    )  # the new bridge's first tick, its measurement not yet there
    assert bus.cmds[-1].u == (0.0, 0.0) and agent.stale_ticks == 1
    bus.deliver_sense(encode_sense(1, 0.02, {1: (0.5, 0.0)}))
    bus.deliver_tick(encode_tick(1, 0.02))
    assert bus.cmds[-1].sense_seq == 1 and bus.cmds[-1].u != (0.0, 0.0)


def test_of_two_measurements_before_a_lockstep_tick_the_agent_keeps_the_higher_seq_in_either_order(
    paper,
):
    class Queued(FakeAgentBus):  # the real lockstep bus holds several measurements between ticks
        def __init__(self):
            super().__init__()
            self.queue = []

        def deliver_sense(self, payload, at=None):
            self.queue.append(payload)

        def take_sense(self):
            return self.queue.pop(0) if self.queue else None

    bus = Queued()
    agent = Agent(paper, 2, bus, lockstep=True, start=0.0)
    bus.on_tick(agent.on_tick)
    for tick, order in ((2, (1, 2)), (4, (4, 3))):
        for seq in order:
            bus.deliver_sense(encode_sense(seq, seq * 0.02, {1: (1.0 + seq, 0.0)}))
        bus.deliver_tick(encode_tick(tick, tick * 0.02))
        assert bus.cmds[-1].sense_seq == tick


def test_a_tick_fanouts_gate_waits_for_the_tick_in_flight_and_lets_none_through_after():
    import threading
    import time

    from swarm.agent.driver import TickGate

    gate, answered, inside = TickGate(), [], threading.Event()

    def slow(tick):  # a tick answered on zenoh's receive thread while the process stops
        inside.set()
        time.sleep(0.2)
        answered.append(tick)

    worker = threading.Thread(target=gate.run, args=(slow, 1))
    worker.start()
    inside.wait(5)
    began = time.monotonic()
    gate.close()  # the buses are undeclared only after this: none is in use any more
    assert answered == [1] and time.monotonic() - began >= 0.1
    gate.run(answered.append, 2)  # a tick after the close is not answered
    assert answered == [1]
    worker.join()
    stuck = TickGate()
    stuck._lock.acquire()  # a callback that never returns: the close still ends
    began = time.monotonic()
    stuck.close(timeout=0.1)
    assert time.monotonic() - began < 1.0
