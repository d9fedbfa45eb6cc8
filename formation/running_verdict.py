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

A sample's flipped cliques are kept as a bit mask (bit c: clique c), so that comparing two
samples' is one integer operation rather than numpy calls.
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
        self._wrong_side: Optional[int] = None  # the last sample's flipped cliques, a bit mask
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
        ok = self.last_converged = error <= self.tol and not wrong_side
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
            self.flips += (wrong_side ^ self._wrong_side).bit_count()
        self._wrong_side = wrong_side
        self.last_error = error
        self._keep(index, error)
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
        final_flipped = [
            list(clique) for c, clique in enumerate(formation.cliques) if self._wrong_side >> c & 1
        ]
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


PLAIN_MAX = 48  # edges and cliques up to which a sample is measured on plain floats


class _SampleMetrics:
    """`edge_errors(formation, p).max()` and `flipped(formation, p)` of one sample (n, 2), to
    the bit: the largest error as a float and the flipped cliques as a bit mask (bit c:
    clique c), in the same order of operations as those functions (a 2-vector's norm is
    `sqrt(dx*dx + dy*dy)`, as numpy's reduction over two terms is). It runs at every sample
    of a run, in lockstep on the bridge's loop while the agents compute.

    Up to `PLAIN_MAX` edges and cliques (the paper's formation has 27) on plain floats: a
    dozen numpy calls on arrays that small cost more than the arithmetic, and far more with
    the caches cold, as ten agent processes leave them (40-46 against 87-97 us of the
    bridge's CPU a sample in a live lockstep run: benchmarks/README.md, "The verdict's sample
    on plain floats, and a floor in our own messages"). Larger formations in numpy: one
    gather of every coordinate the edges and cliques use and one subtraction for all their
    differences, then each later step on whole rows."""

    def __init__(self, formation: Formation, plain: Optional[bool] = None):
        """`plain`: force the plain-float path (True) or numpy's (False); None: by size."""
        self.formation = formation
        edges, cliques = formation.edge_index, formation.clique_index
        self._lengths = formation.edge_lengths
        self._e = len(edges)
        if plain is None:
            plain = len(edges) + len(cliques) <= PLAIN_MAX
        self.plain = plain

        def x(column):
            return 2 * column

        def y(column):
            return 2 * column + 1

        a, b = edges[:, 0], edges[:, 1]
        i, j, k = cliques[:, 0], cliques[:, 1], cliques[:, 2]
        # indices into the flat p (x_1, y_1, x_2, ...): each edge's x of a and of b, with its
        # length; each clique's x of i, j and k (the y follows each x)
        self._plain_edges = list(zip(x(a).tolist(), x(b).tolist(), self._lengths.tolist()))
        self._plain_cliques = list(zip(x(i).tolist(), x(j).tolist(), x(k).tolist()))
        # rows of the flat p, minuends then subtrahends: p_a - p_b of every edge, then
        # p_j - p_i and p_k - p_i of every clique (`graph.signed_area`'s a and b)
        minuends = [x(a), y(a), x(j), y(j), x(k), y(k)]
        subtrahends = [x(b), y(b), x(i), y(i), x(i), y(i)]
        self._take = np.concatenate(minuends + subtrahends).astype(np.intp)
        self._half = self._take.size // 2

    def __call__(self, p: np.ndarray) -> tuple[float, int]:
        if not (isinstance(p, np.ndarray) and p.shape == (self.formation.n, 2) and self._e):
            error = float(edge_errors(self.formation, p).max(axis=-1))
            return error, _mask(flipped(self.formation, p))
        if self.plain:
            return self._plain(p.ravel().tolist())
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
        return float(length.max()), _mask(area <= 0.0)

    def _plain(self, q: list) -> tuple[float, int]:
        sqrt = math.sqrt
        worst = 0.0  # every error is >= 0; a NaN one makes the maximum NaN, as numpy's
        for a, b, length in self._plain_edges:
            dx = q[a] - q[b]
            dy = q[a + 1] - q[b + 1]
            error = abs(sqrt(dx * dx + dy * dy) - length) / length
            if error > worst:
                worst = error
            elif error != error:
                worst = math.nan
                break
        wrong, bit = 0, 1
        for i, j, k in self._plain_cliques:
            xi, yi = q[i], q[i + 1]
            if ((q[j] - xi) * (q[k + 1] - yi) - (q[j + 1] - yi) * (q[k] - xi)) * 0.5 <= 0.0:
                wrong |= bit
            bit <<= 1
        return worst, wrong


def _mask(flags: np.ndarray) -> int:
    """Booleans (C,) as a bit mask: bit c set where flags[c]."""
    return int.from_bytes(np.packbits(flags, bitorder="little").tobytes(), "little")
