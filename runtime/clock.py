"""Time for the processes (DESIGN section 3, "Time").

Wall-clock mode: `FixedRateSchedule` keeps absolute deadlines `start + k * period`.
A tick that starts late is measured (lateness, late ticks); deadlines that passed
entirely during a stall are skipped and counted as overruns, so the loop never
bursts to catch up and never skips silently.

Lockstep mode: the bridge owns virtual time. Tick `k` happens at plant time
`tick_time(k, rate_hz)`; the bridge publishes the measurements, then the tick,
and `TickBarrier` tracks which live agents still owe their answer before time
may advance.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable, Iterable, Optional


@dataclass
class ScheduleStats:
    ticks: int = 0
    overruns: int = 0  # deadlines skipped because a whole period had passed
    late_ticks: int = 0  # ticks that started more than `late_after` after their deadline
    max_lateness: float = 0.0  # s
    total_lateness: float = 0.0  # s, for the mean


def late_threshold(rate_hz: float) -> float:
    """How late (s) a tick may start before it counts as late: a tenth of a period."""
    return 1.0 / rate_hz / 10


class FixedRateSchedule:
    """Absolute deadlines at `rate_hz` from `start` (same clock as the `now` you pass)."""

    def __init__(self, rate_hz: float, start: float, late_after: Optional[float] = None):
        if not (rate_hz > 0 and math.isfinite(rate_hz)):
            raise ValueError(f"rate_hz must be a positive number, got {rate_hz!r}")
        self.rate_hz = float(rate_hz)
        self.period = 1.0 / self.rate_hz
        self.start = float(start)
        self.late_after = late_threshold(self.rate_hz) if late_after is None else float(late_after)
        self.index = 0  # the next deadline is start + index * period (no accumulated drift)
        self.stats = ScheduleStats()

    @property
    def next_deadline(self) -> float:
        return self.start + self.index * self.period

    def begin_tick(self, now: float) -> float:
        """Start the tick of the next deadline at `now` (>= that deadline); return its lateness.

        Deadlines that `now` has also passed are skipped (counted as overruns), so the
        following tick is the first deadline after `now`.
        """
        deadline = self.next_deadline
        lateness = max(0.0, now - deadline)
        missed = int(lateness // self.period)
        stats = self.stats
        stats.ticks += 1
        stats.overruns += missed
        stats.total_lateness += lateness
        if lateness > stats.max_lateness:
            stats.max_lateness = lateness
        if lateness > self.late_after:
            stats.late_ticks += 1
        self.index += missed + 1
        return lateness


def sleep_until(deadline: float, clock: Callable[[], float] = time.monotonic,
                should_stop: Callable[[], bool] = lambda: False, slice_s: float = 0.2) -> bool:
    """Sleep until `clock() >= deadline`, waking every `slice_s` to check `should_stop`.

    Returns False if it stopped early.
    """
    while True:
        if should_stop():
            return False
        remaining = deadline - clock()
        if remaining <= 0:
            return True
        time.sleep(min(remaining, slice_s))


# ---- lockstep -------------------------------------------------------------------------------

def tick_time(tick: int, rate_hz: float) -> float:
    """Plant time of lockstep tick `tick`: computed from the index, so it never drifts."""
    return tick / rate_hz


@dataclass
class TickBarrier:
    """Which agents still owe an answer to the current lockstep tick."""

    tick: int = -1
    expected: set[int] = field(default_factory=set)
    answered: set[int] = field(default_factory=set)
    opened_at: float = 0.0  # wall clock, for the timeout

    def open(self, tick: int, expected: Iterable[int], now: float) -> None:
        self.tick = tick
        self.expected = set(expected)
        self.answered = set()
        self.opened_at = now

    def answer(self, agent: int, tick: int) -> bool:
        """Note agent's answer; True if it answers the current tick (late or early ones do not)."""
        if tick != self.tick:
            return False
        self.answered.add(agent)
        return True

    def forget(self, agent: int) -> None:
        """An agent died: nobody waits for it any more."""
        self.expected.discard(agent)

    @property
    def missing(self) -> set[int]:
        return self.expected - self.answered

    @property
    def complete(self) -> bool:
        return not (self.expected - self.answered)

    def timed_out(self, now: float, timeout: float) -> bool:
        return now - self.opened_at > timeout
