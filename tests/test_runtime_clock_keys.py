"""The fixed-rate schedule, the lockstep barrier and the key expressions."""

from __future__ import annotations

import math

import pytest

from swarm.runtime.clock import (
    LATENESS_EDGES_US,
    FixedRateSchedule,
    TickBarrier,
    histogram_percentile,
    tick_time,
)
from swarm.runtime.keys import Keys, check_run_id, run_id_from_name


def test_a_schedule_on_time_keeps_absolute_deadlines_without_drift():
    schedule = FixedRateSchedule(50.0, start=100.0)
    for k in range(1000):
        assert schedule.next_deadline == 100.0 + k * 0.02
        schedule.begin_tick(schedule.next_deadline + 1e-4)
    assert schedule.stats.ticks == 1000
    assert schedule.stats.overruns == 0 and schedule.stats.late_ticks == 0
    assert schedule.stats.max_lateness == pytest.approx(1e-4)


def test_after_a_stall_the_schedule_skips_and_counts_missed_deadlines_instead_of_bursting():
    schedule = FixedRateSchedule(10.0, start=0.0)  # period 0.1 s
    schedule.begin_tick(0.0)
    lateness = schedule.begin_tick(0.1 + 0.35)  # woke 3.5 periods after the 0.1 s deadline
    assert lateness == pytest.approx(0.35)
    assert schedule.stats.overruns == 3  # 0.2, 0.3 and 0.4 were skipped, and counted
    assert schedule.next_deadline == pytest.approx(0.5)  # the first deadline after now: no burst
    assert schedule.stats.late_ticks == 1
    assert schedule.stats.max_lateness == pytest.approx(0.35)


def test_a_tick_later_than_a_tenth_of_the_period_counts_as_late_but_not_as_overrun():
    schedule = FixedRateSchedule(100.0, start=0.0)
    schedule.begin_tick(0.002)  # 2 ms late at 100 Hz
    assert (schedule.stats.late_ticks, schedule.stats.overruns) == (1, 0)


def test_ticks_on_other_triggers_count_their_lateness_and_rephase_moves_the_deadlines():
    schedule = FixedRateSchedule(50.0, 0.0)
    schedule.note_tick(0.0003)
    schedule.note_tick(0.004)  # later than a tenth of the 20 ms period
    schedule.rephase(7.0)
    assert schedule.next_deadline == 7.0
    schedule.begin_tick(7.0001)
    assert schedule.next_deadline == pytest.approx(7.02)
    stats = schedule.stats
    assert (stats.ticks, stats.late_ticks, stats.overruns) == (3, 1, 0)
    assert stats.max_lateness == pytest.approx(0.004)
    assert sum(stats.histogram) == 3
    assert stats.histogram[LATENESS_EDGES_US.index(300)] == 1  # 300 us: in the bucket up to 300
    assert stats.histogram[LATENESS_EDGES_US.index(4000)] == 1  # 4 ms
    assert stats.histogram[LATENESS_EDGES_US.index(100)] == 1


def test_histogram_percentiles_are_bucket_upper_edges_so_they_never_understate():
    counts = [0] * (len(LATENESS_EDGES_US) + 1)
    counts[LATENESS_EDGES_US.index(100)] = 98  # 98 ticks 50-100 us late
    counts[LATENESS_EDGES_US.index(2000)] = 2  # 2 ticks 1.5-2 ms late
    assert histogram_percentile(counts, 50) == 100.0
    assert histogram_percentile(counts, 98) == 100.0
    assert histogram_percentile(counts, 99) == 2000.0
    assert histogram_percentile(counts, 100) == 2000.0
    counts[-1] = 1  # one past the last edge
    assert histogram_percentile(counts, 100) == math.inf
    assert histogram_percentile([0] * len(counts), 50) is None


def test_lockstep_tick_times_come_from_the_index():
    assert tick_time(0, 50.0) == 0.0
    assert tick_time(150, 50.0) == 3.0


def test_the_barrier_completes_when_every_live_agent_answered_the_current_tick():
    barrier = TickBarrier()
    barrier.open(5, {1, 2, 3}, now=0.0)
    assert not barrier.answer(1, 4)  # an answer to an old tick does not count
    assert barrier.answer(1, 5) and barrier.answer(2, 5)
    assert barrier.missing == {3} and not barrier.complete
    barrier.forget(3)  # agent 3 died
    assert barrier.complete
    assert barrier.timed_out(now=2.5, timeout=2.0) and not barrier.timed_out(now=1.0, timeout=2.0)


def test_keys_live_under_the_run_prefix_and_name_their_agent():
    keys = Keys("paper-1")
    assert keys.sense(3) == "swarm/paper-1/agent/3/sense"
    assert keys.cmd(3) == "swarm/paper-1/agent/3/cmd"
    assert keys.status(3) == "swarm/paper-1/agent/3/status"
    assert keys.clock == "swarm/paper-1/clock" and keys.state == "swarm/paper-1/state"
    assert (
        keys.alive(3) == "swarm/paper-1/alive/3"
        and keys.alive("bridge") == "swarm/paper-1/alive/bridge"
    )
    assert keys.agent_of("swarm/paper-1/agent/12/cmd") == 12
    assert keys.agent_of("swarm/paper-1/alive/4") == 4
    assert keys.agent_of("swarm/other/agent/12/cmd") is None
    assert keys.agent_of("swarm/paper-1/alive/bridge") is None
    assert keys.agent_of("swarm/paper-1/agent/0/cmd") is None
    assert keys.agent_of("swarm/paper-1/agent/1000000/cmd") == 1_000_000


@pytest.mark.parametrize(
    "chunk",
    [
        "03",
        "003",
        "\u0663",
        "\uff13",
        "+3",
        " 3",
        "3 ",
        "-1",
        "1e0",
        "0x3",
        "1000001",
        "9" * 5001,
        "*",
    ],
)
def test_an_agent_id_spelled_otherwise_than_canonically_is_nobody(chunk):
    """ASCII digits, no leading zero, at most 1,000,000: one spelling per id (issue 26)."""
    keys = Keys("paper-1")
    assert keys.agent_of(f"swarm/paper-1/agent/{chunk}/cmd") is None
    assert keys.agent_of(f"swarm/paper-1/alive/{chunk}") is None


@pytest.mark.parametrize("bad", ["", "a/b", "a*", "run$1", "x" * 101, "with space"])
def test_a_run_id_that_would_break_key_expressions_is_refused(bad):
    with pytest.raises(ValueError):
        check_run_id(bad)


def test_a_config_name_becomes_a_valid_run_id():
    assert run_id_from_name("paper fig/1") == "paper-fig-1"
    assert check_run_id(run_id_from_name("***")) == "run"


def test_a_stop_flag_set_by_signals_ends_a_wait_and_restores_the_handlers():
    import os
    import signal
    import threading

    from swarm.runtime.signals import StopFlag, on_stop_signals

    flag = StopFlag()
    before = signal.getsignal(signal.SIGTERM)
    restore = on_stop_signals(flag.set, [signal.SIGTERM])
    try:
        assert not flag.wait(0.05)
        threading.Timer(
            0.1, lambda: [os.kill(os.getpid(), signal.SIGTERM) for _ in range(50)]
        ).start()
        assert flag.wait(5.0)
    finally:
        restore()
    assert signal.getsignal(signal.SIGTERM) is before
