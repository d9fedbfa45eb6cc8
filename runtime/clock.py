"""Time for the processes (docs/design.md, "Time").

Wall-clock mode: `FixedRateSchedule` keeps absolute deadlines `start + k * period`.
A tick that starts late is measured (lateness, late ticks); deadlines that passed
entirely during a stall are skipped and counted as overruns, so the loop never
bursts to catch up and never skips silently. An agent also ticks on the arrival of
a new measurement (`note_tick` records how long after its trigger it started) and
then moves its deadlines with `rephase`.

Lockstep mode: the bridge owns virtual time. Tick `k` happens at plant time
`tick_time(k, rate_hz)`; the bridge publishes the measurements, then the tick,
and `TickBarrier` tracks which live agents still owe their answer before time
may advance.
"""

from __future__ import annotations

import bisect
import math
import time
from dataclasses import dataclass, field
from typing import Callable, Iterable, Optional

# Upper edges (us) of the lateness histogram in `ScheduleStats.histogram` (and in agent
# statuses); the last bucket holds everything later than the last edge.
LATENESS_EDGES_US = (
    25,
    50,
    75,
    100,
    150,
    200,
    250,
    300,
    400,
    500,
    600,
    700,
    800,
    900,
    1000,
    1250,
    1500,
    1750,
    2000,
    2500,
    3000,
    4000,
    5000,
    7500,
    10000,
    20000,
    50000,
)


@dataclass
class ScheduleStats:
    ticks: int = 0
    # deadlines skipped because a whole period had passed (or, `skip_before`, because a late
    # tick left the next one too close)
    overruns: int = 0
    late_ticks: int = 0  # ticks that started more than `late_after` after their trigger
    max_lateness: float = 0.0  # s
    histogram: list[int] = field(default_factory=lambda: [0] * (len(LATENESS_EDGES_US) + 1))

    def note(self, lateness: float, late_after: float) -> None:
        self.ticks += 1
        if lateness > self.max_lateness:
            self.max_lateness = lateness
        if lateness > late_after:
            self.late_ticks += 1
        self.histogram[bisect.bisect_left(LATENESS_EDGES_US, lateness * 1e6)] += 1


def histogram_percentile(counts: list[int], q: float) -> Optional[float]:
    """The `q`-th percentile (0-100) of a lateness histogram, as the upper edge (us) of the
    bucket it falls in (so never an underestimate); inf past the last edge, None if empty."""
    total = sum(counts)
    if total == 0:
        return None
    rank = q / 100 * total
    running = 0
    for edge, count in zip(LATENESS_EDGES_US + (math.inf,), counts):
        running += count
        if running >= rank and count:
            return float(edge)
    return math.inf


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
        self.stats.overruns += missed
        self.stats.note(lateness, self.late_after)
        self.index += missed + 1
        return lateness

    def skip_before(self, earliest: float) -> None:
        """Skip the deadlines before `earliest`, each counted as an overrun."""
        while self.next_deadline < earliest:
            self.index += 1
            self.stats.overruns += 1

    def note_tick(self, lateness: float) -> None:
        """Count a tick that something other than a deadline triggered, `lateness` s after it."""
        self.stats.note(max(0.0, lateness), self.late_after)

    def rephase(self, start: float) -> None:
        """Put the next deadline at `start` and the following ones a period apart."""
        self.start = float(start)
        self.index = 0


def sleep_until(
    deadline: float,
    clock: Callable[[], float] = time.monotonic,
    should_stop: Callable[[], bool] = lambda: False,
    slice_s: float = 0.2,
) -> bool:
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
