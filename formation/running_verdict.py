"""The verdict of a run, computed as the run goes, in memory that does not grow with it.

`RunningVerdict.add(t, p)` takes one sample (plant time, positions (n, 2)), and
`result()` gives the dict `formation.verdict.verdict_from_states` gives for all the
samples at once, with the same numbers:

- convergence: the time of the first sample of the current unbroken run of
  converged samples (the convergence time once the run ends);
- flips: the previous sample's flipped cliques, compared with each new one;
- the final error and flipped cliques: those of the last sample;
- `steady_error` (the last quarter of the samples): the tail is kept, and samples
  that can no longer fall in it are dropped. Exact while the tail holds at most
  `tail_capacity` samples (4 x `tail_capacity` samples in all: with the default,
  some 22 minutes of a 50 Hz run). Beyond that the tail is thinned to every 2nd,
  4th, ... sample, so memory stays bounded and the median and p95 are those of an
  evenly spaced subsample of the tail (`steady_error["stride"]` says which).
  The tail lives in a ring of float64 allocated, and written, once: as a list of Python
  floats it took 32 bytes a sample and grew the process for those 22 minutes.
"""

from __future__ import annotations

import math
from typing import Optional

import numpy as np

from swarm.formation import bodies, leader, scenario
from swarm.formation.graph import Formation
from swarm.formation.metrics import EDGE_TOL, edge_errors, flipped
from swarm.formation.verdict import finite_or_none, steady_of_tail

TAIL_CAPACITY = 16384  # samples of the steady-error tail kept exactly


class RunningVerdict:
    def __init__(
        self, formation: Formation, tol: float = EDGE_TOL, tail_capacity: int = TAIL_CAPACITY
    ):
        if tail_capacity < 2:
            raise ValueError("RunningVerdict: tail_capacity must be at least 2")
        self.formation = formation
        self.tol = float(tol)
        self.tail_capacity = tail_capacity
        self.samples = 0
        self.first_t: Optional[float] = None
        self.last_t: Optional[float] = None
        self.converged_since: Optional[float] = None  # first sample of the converged run so far
        self.flips = 0
        self.last_error = math.nan
        self.last_converged = False  # the latest sample's (`metrics.is_converged`)
        self._wrong_side: Optional[np.ndarray] = None  # (C,) of the last sample
        # max edge errors of samples first, first + stride, ...: `_count` of them in the ring
        # from `_head` on (filled now, so that the pages are resident from the start)
        self._ring = np.full(tail_capacity + 1, np.nan)
        self._head = 0
        self._count = 0
        self._first = 0
        self._stride = 1
        self._sample_metrics = _SampleMetrics(formation)
        self._bodies = bodies.monitor_for(formation)  # None: agents are points
        self._phases = leader.phases_for(formation)  # None: the leader stays
        self._aftermath = scenario.aftermath_for(formation)  # None: no scenario

    def add(self, t: float, p: np.ndarray) -> None:
        """One sample: plant time `t`, positions (n, 2) in the world frame."""
        error, wrong_side = self._sample_metrics(p)
        ok = self.last_converged = bool(error <= self.tol) and not wrong_side.any()
        index = self.samples
        self.samples += 1
        if self.first_t is None:
            self.first_t = t
        self.last_t = t
        if not ok:
            self.converged_since = None
        elif self.converged_since is None:
            self.converged_since = t
        if self._wrong_side is not None:
            self.flips += int(np.count_nonzero(wrong_side != self._wrong_side))
        self._wrong_side = wrong_side
        self.last_error = error
        self._keep(index, float(error))
        if self._bodies is not None:
            self._bodies.add(t, p)
        if self._phases is not None:
            self._phases.add(t, p, error, ok)
        if self._aftermath is not None:
            self._aftermath.add(t, error, ok)

    def _keep(self, index: int, error: float) -> None:
        ring = self._ring
        if not self._count:
            self._first = index
        if (index - self._first) % self._stride == 0:
            ring[(self._head + self._count) % ring.size] = error
            self._count += 1
        start = self.samples - max(1, self.samples // 4)  # the first sample of the tail
        while self._count and self._first < start:
            self._head = (self._head + 1) % ring.size
            self._count -= 1
            self._first += self._stride
        if self._count > self.tail_capacity:
            kept = self._tail()[::2]
            ring[: kept.size] = kept
            self._head, self._count = 0, kept.size
            self._stride *= 2

    def _tail(self) -> np.ndarray:
        """The tail's errors in order (a copy)."""
        return np.take(self._ring, np.arange(self._head, self._head + self._count), mode="wrap")

    def result(self) -> dict:
        """The verdict so far (needs at least one sample)."""
        if self.samples == 0:
            raise ValueError("verdict: need at least one sample")
        formation = self.formation
        final_flipped = [list(formation.cliques[c]) for c in np.flatnonzero(self._wrong_side)]
        steady = steady_of_tail(self._tail())
        if self._stride > 1:
            steady["stride"] = self._stride
        verdict = {
            "converged": self.converged_since is not None,
            "convergence_time": self.converged_since,
            "final_max_edge_error": finite_or_none(self.last_error),
            "flipped_cliques": final_flipped,
            "flips": self.flips,
            "duration": float(self.last_t - self.first_t),
            "samples": self.samples,
            "edge_tol": self.tol,
            "steady_error": steady,
        }
        if self._phases is not None:
            verdict["leader"] = self._phases.result()
        if self._aftermath is not None:
            verdict["events"] = self._aftermath.result()
        return bodies.apply(verdict, self._bodies)


class _SampleMetrics:
    """`edge_errors(formation, p).max()` and `flipped(formation, p)` of one sample (n, 2), to
    the bit, in fewer numpy calls (it runs at every sample of a run): one gather of every
    coordinate the edges and cliques use and one subtraction for all their differences,
    then each later step of those functions on whole rows, in the same order of operations
    (a 2-vector's norm is `sqrt(dx*dx + dy*dy)`, as numpy's reduction over two terms is)."""

    def __init__(self, formation: Formation):
        self.formation = formation
        edges, cliques = formation.edge_index, formation.clique_index
        self._lengths = formation.edge_lengths
        self._e = len(edges)

        def x(column):
            return 2 * column

        def y(column):
            return 2 * column + 1

        a, b = edges[:, 0], edges[:, 1]
        i, j, k = cliques[:, 0], cliques[:, 1], cliques[:, 2]
        # rows of the flat p, minuends then subtrahends: p_a - p_b of every edge, then
        # p_j - p_i and p_k - p_i of every clique (`graph.signed_area`'s a and b)
        minuends = [x(a), y(a), x(j), y(j), x(k), y(k)]
        subtrahends = [x(b), y(b), x(i), y(i), x(i), y(i)]
        self._take = np.concatenate(minuends + subtrahends).astype(np.intp)
        self._half = self._take.size // 2

    def __call__(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if not (isinstance(p, np.ndarray) and p.shape == (self.formation.n, 2) and self._e):
            return edge_errors(self.formation, p).max(axis=-1), flipped(self.formation, p)
        e = self._e
        q = p.ravel().take(self._take)
        d = q[: self._half] - q[self._half :]
        edge = d[: 2 * e].reshape(2, e)  # dx, dy
        edge = edge * edge
        length = np.sqrt(edge[0] + edge[1])
        length -= self._lengths
        np.abs(length, out=length)
        length /= self._lengths
        ax, ay, bx, by = d[2 * e :].reshape(4, -1)
        area = ax * by
        area -= ay * bx
        area *= 0.5
        return length.max(), area <= 0.0
