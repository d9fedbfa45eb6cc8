"""A bounded histogram of positive durations, for percentiles of runs of any length.

`LogHistogram` counts values in buckets whose upper edges grow by a factor
`1 + resolution` (1 % by default) from `lowest` up. Its memory is bounded by the
number of buckets between the smallest and the largest value seen (about 2,300
from 1 us to 1e4 s at 1 %), however many values it counts. A percentile is the
upper edge of the bucket the rank falls in, capped at the largest value seen: it
is never below the nearest-rank percentile of the values and at most
`resolution` above it. The count, the maximum and the mean are exact.
"""

from __future__ import annotations

import math
from typing import Optional


class LogHistogram:
    def __init__(self, resolution: float = 0.01, lowest: float = 1e-7):
        if not (resolution > 0 and lowest > 0):
            raise ValueError("LogHistogram: resolution and lowest must be > 0")
        self.lowest = lowest
        self._log_step = math.log1p(resolution)
        self.counts: dict[int, int] = {}  # bucket -> count; bucket b holds (edge(b-1), edge(b)]
        self.count = 0
        self.total = 0.0
        self.max = -math.inf

    def edge(self, bucket: int) -> float:
        return self.lowest * math.exp(bucket * self._log_step)

    def bucket_of(self, value: float) -> int:
        """The bucket whose edge holds `value`."""
        if not value > self.lowest:  # also NaN: counted at the bottom, never lost
            return 0
        bucket = math.ceil(math.log(value / self.lowest) / self._log_step - 1e-12)
        if self.edge(bucket) < value:  # rounding of the log: the edge must hold the value
            bucket += 1
        return bucket

    def add(self, value: float) -> None:
        bucket = self.bucket_of(value)
        self.counts[bucket] = self.counts.get(bucket, 0) + 1
        self.count += 1
        if math.isfinite(value):
            self.total += value
            if value > self.max:
                self.max = value

    def add_repeated(self, value: float, times: int) -> None:
        """`add(value)` `times` times, the bucket found once: a wall-clock bridge's commands
        taken in one plant step share their latency when they answer the same tick. The
        same state, bits included (`total` adds the value once per time, in order)."""
        bucket = self.bucket_of(value)
        self.counts[bucket] = self.counts.get(bucket, 0) + times
        self.count += times
        if math.isfinite(value):
            total = self.total
            for _ in range(times):  # not `value * times`: the sum's rounding stays the same
                total += value
            self.total = total
            if value > self.max:
                self.max = value

    def percentile(self, q: float) -> Optional[float]:
        """The `q`-th percentile (0-100) as described above; None when empty."""
        if self.count == 0:
            return None
        rank = max(1, math.ceil(q / 100 * self.count - 1e-9))
        running = 0
        for bucket in sorted(self.counts):
            running += self.counts[bucket]
            if running >= rank:
                return min(self.edge(bucket), self.max) if self.max > 0 else self.edge(bucket)
        return self.max

    @property
    def mean(self) -> Optional[float]:
        return self.total / self.count if self.count else None

    def summary_us(self) -> dict:
        """p50, p99 and max in microseconds, and the count (the verdict's latency fields)."""
        return {
            "p50": self.percentile(50) * 1e6,
            "p99": self.percentile(99) * 1e6,
            "max": self.max * 1e6,
            "samples": self.count,
        }
