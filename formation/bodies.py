"""Bodies in the verdict: separations, collisions and time inside the safety margin.

`BodyMonitor.add(t, p)` takes the verdict's samples one by one (memory does not grow with
the run). Between two samples each agent is taken to move in a straight line, and every
pair's closest approach on that motion is found in closed form, so two bodies that pass
through each other between samples are seen (a continuous test, not a sampled one). The
gap of a pair is the distance between their edges: centres' distance minus the radii;
negative is an overlap.

- `min_separation`: the smallest gap, its time and pair;
- `collisions`: each start of an overlap of two bodies (a pair that overlaps in an interval
  and did not in the one before), with the first one's time (when the gap reached 0) and
  every pair that collided;
- `time_within_margin`: how long any pair's gap was below `body.margin`;
- with `obstacles:`: the same for each agent against each obstacle (disc or polygon),
  agents without a body being points.

A collided run is not converged: `apply` sets `converged` false with `reason: collided`.
The bridge's running verdict and `verdict_from_states` (analyze, the twin) both feed this
one class with the same samples, so their numbers agree.
"""

from __future__ import annotations

import math
from typing import Optional

import numpy as np

COLLIDED = "collided"


def monitor_for(formation) -> Optional[BodyMonitor]:
    """A monitor if the config gives bodies or obstacles, else None (no verdict block)."""
    config = formation.config
    body = getattr(config, "body", None)
    obstacles = getattr(config, "obstacles", None) or []
    if body is None and not obstacles:
        return None
    return BodyMonitor(formation, body, obstacles)


def radii_of(formation, body) -> np.ndarray:
    if body is None:
        return np.zeros(formation.n)
    return np.array([body.radius_of(a) for a in formation.ids], dtype=float)


class _Contacts:
    """Collisions of one kind (pairs of agents, or agent-obstacle pairs) as the run goes."""

    def __init__(self, size: int):
        self.touching = np.zeros(size, dtype=bool)  # overlapping at the previous sample
        self.count = 0
        self.first_t: Optional[float] = None
        self.pairs: set[tuple[int, int]] = set()

    def update(self, now: np.ndarray, at_end: np.ndarray, entry_t: np.ndarray, names) -> None:
        """`now`: overlapping somewhere in the interval; `at_end`: at its last sample. An
        overlap that goes on from the previous sample is not a new collision."""
        onset = now & ~self.touching
        self.touching = at_end
        if not onset.any():
            return
        hits = np.flatnonzero(onset)
        self.count += len(hits)
        first = float(entry_t[hits].min())
        if self.first_t is None or first < self.first_t:
            self.first_t = first
        self.pairs.update(names(h) for h in hits.tolist())

    def result(self) -> dict:
        return {
            "count": self.count,
            "first_t": self.first_t,
            "pairs": [list(p) for p in sorted(self.pairs)],
        }


class BodyMonitor:
    def __init__(self, formation, body, obstacles):
        self.ids = formation.ids
        self.radii = radii_of(formation, body)
        self.margin = 0.0 if body is None else float(body.margin)
        self.has_bodies = body is not None
        n = formation.n
        self.a, self.b = np.triu_indices(n, k=1)
        self.reach = self.radii[self.a] + self.radii[self.b]
        self.discs = [
            (np.asarray(o.disc.centre, float), o.disc.radius, k)
            for k, o in enumerate(obstacles)
            if o.disc is not None
        ]
        self.polygons = [
            (np.asarray(o.polygon, float), k)
            for k, o in enumerate(obstacles)
            if o.polygon is not None
        ]
        self.obstacles = len(obstacles)
        self.pair_contacts = _Contacts(len(self.a))
        self.obstacle_contacts = _Contacts(n * len(obstacles))
        self.min_gap = math.inf
        self.min_gap_t: Optional[float] = None
        self.min_pair: Optional[tuple[int, int]] = None
        self.min_clearance = math.inf
        self.min_clearance_t: Optional[float] = None
        self.min_clearance_of: Optional[tuple[int, int]] = None
        self.time_within_margin = 0.0
        self._t: Optional[float] = None
        self._p: Optional[np.ndarray] = None

    def add(self, t: float, p: np.ndarray) -> None:
        p = np.array(p, dtype=float, copy=True)
        if not np.isfinite(p).all():
            self._t, self._p = t, None  # a blown-up plant: no geometry to judge
            return
        t0, p0 = (t, p) if self._p is None else (self._t, self._p)
        self._pairs(t0, t, p0, p)
        if self.obstacles:
            self._obstacles(t0, t, p0, p)
        self._t, self._p = t, p

    # ---- agents against agents ------------------------------------------------------------

    def _pairs(self, t0: float, t1: float, p0: np.ndarray, p1: np.ndarray) -> None:
        if not len(self.a):
            return
        r0 = p0[self.a] - p0[self.b]
        dr = (p1[self.a] - p1[self.b]) - r0
        s, distance = closest_approach(r0, dr)
        gap = distance - self.reach
        k = int(np.argmin(gap))
        if gap[k] < self.min_gap:
            self.min_gap = float(gap[k])
            self.min_gap_t = t0 + float(s[k]) * (t1 - t0)
            self.min_pair = (self.ids[self.a[k]], self.ids[self.b[k]])
        if self.has_bodies:
            entry = t0 + entry_fraction(r0, dr, self.reach) * (t1 - t0)
            end = r0 + dr
            at_end = np.hypot(end[:, 0], end[:, 1]) < self.reach
            self.pair_contacts.update(
                gap < 0.0, at_end, entry, lambda h: (self.ids[self.a[h]], self.ids[self.b[h]])
            )
            if t1 > t0:
                self.time_within_margin += (t1 - t0) * within_fraction(
                    r0, dr, self.reach + self.margin
                )

    # ---- agents against obstacles -----------------------------------------------------------

    def _obstacles(self, t0: float, t1: float, p0: np.ndarray, p1: np.ndarray) -> None:
        n = len(self.ids)
        gap = np.full((n, self.obstacles), math.inf)
        end_gap = np.full((n, self.obstacles), math.inf)
        closest = np.zeros((n, self.obstacles))  # fraction of the interval: closest approach
        entry = np.zeros((n, self.obstacles))  # ... and first contact
        for centre, radius, k in self.discs:
            r0 = p0 - centre
            dr = p1 - p0
            closest[:, k], distance = closest_approach(r0, dr)
            gap[:, k] = distance - radius - self.radii
            end_gap[:, k] = np.hypot(*(p1 - centre).T) - radius - self.radii
            entry[:, k] = entry_fraction(r0, dr, radius + self.radii)
        for vertices, k in self.polygons:
            closest[:, k], distance = polygon_approach(p0, p1, vertices)
            gap[:, k] = distance - self.radii
            end_gap[:, k] = polygon_approach(p1, p1, vertices)[1] - self.radii
            entry[:, k] = polygon_entry(p0, p1, vertices, self.radii)
        flat = gap.ravel()
        h = int(np.argmin(flat))
        if flat[h] < self.min_clearance:
            agent, k = divmod(h, self.obstacles)
            self.min_clearance = float(flat[h])
            self.min_clearance_t = t0 + float(closest.ravel()[h]) * (t1 - t0)
            self.min_clearance_of = (self.ids[agent], k)
        self.obstacle_contacts.update(
            flat < 0.0,
            end_gap.ravel() < 0.0,
            t0 + entry.ravel() * (t1 - t0),
            lambda h: (self.ids[h // self.obstacles], h % self.obstacles),
        )

    # ---- the verdict --------------------------------------------------------------------------

    @property
    def collided(self) -> bool:
        return self.pair_contacts.count > 0 or self.obstacle_contacts.count > 0

    def result(self) -> dict:
        block = {
            "min_separation": None
            if self.min_pair is None
            else {"gap": self.min_gap, "t": self.min_gap_t, "pair": list(self.min_pair)},
            "collisions": self.pair_contacts.result(),
            "margin": self.margin,
            "time_within_margin": self.time_within_margin,
        }
        if self.obstacles:
            block["obstacle_collisions"] = self.obstacle_contacts.result()
            block["min_obstacle_clearance"] = (
                None
                if self.min_clearance_of is None
                else {
                    "gap": self.min_clearance,
                    "t": self.min_clearance_t,
                    "agent": self.min_clearance_of[0],
                    "obstacle": self.min_clearance_of[1],
                }
            )
        return block


def apply(verdict: dict, monitor: Optional[BodyMonitor]) -> dict:
    """Add the `bodies` block to a verdict; a collision makes it not converged."""
    if monitor is None:
        return verdict
    verdict["bodies"] = monitor.result()
    if monitor.collided:
        verdict["converged"] = False
        verdict["reason"] = COLLIDED
    return verdict


# ---- geometry (vectorised over rows) ----------------------------------------------------------


def closest_approach(r0: np.ndarray, dr: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For relative positions r0 + s dr, s in [0, 1] (rows): the s of the smallest |r| and
    that distance."""
    dd = np.einsum("ij,ij->i", dr, dr)
    with np.errstate(invalid="ignore", divide="ignore"):
        s = np.where(dd > 0.0, -np.einsum("ij,ij->i", r0, dr) / dd, 0.0)
    s = np.clip(s, 0.0, 1.0)
    closest = r0 + s[:, None] * dr
    return s, np.hypot(closest[:, 0], closest[:, 1])


def _roots(r0: np.ndarray, dr: np.ndarray, reach) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where |r0 + s dr| = reach: (s_in, s_out, real), s unclipped."""
    a = np.einsum("ij,ij->i", dr, dr)
    b = 2.0 * np.einsum("ij,ij->i", r0, dr)
    c = np.einsum("ij,ij->i", r0, r0) - np.square(reach)
    disc = b * b - 4.0 * a * c
    real = (disc >= 0.0) & (a > 0.0)
    root = np.sqrt(np.where(real, disc, 0.0))
    with np.errstate(invalid="ignore", divide="ignore"):
        s_in = np.where(real, (-b - root) / (2.0 * np.where(a > 0.0, a, 1.0)), 0.0)
        s_out = np.where(real, (-b + root) / (2.0 * np.where(a > 0.0, a, 1.0)), 0.0)
    return s_in, s_out, real


def entry_fraction(r0: np.ndarray, dr: np.ndarray, reach) -> np.ndarray:
    """The s in [0, 1] at which |r0 + s dr| first drops to `reach` (0 if already inside)."""
    s_in, _, real = _roots(r0, dr, reach)
    return np.where(real, np.clip(s_in, 0.0, 1.0), 0.0)


def within_fraction(r0: np.ndarray, dr: np.ndarray, reach) -> float:
    """The share of s in [0, 1] during which some row has |r0 + s dr| < reach."""
    inside_now = np.einsum("ij,ij->i", r0, r0) < np.square(reach)
    s_in, s_out, real = _roots(r0, dr, reach)
    moving = np.einsum("ij,ij->i", dr, dr) > 0.0
    lo = np.where(moving, np.clip(s_in, 0.0, 1.0), 0.0)
    hi = np.where(moving, np.clip(s_out, 0.0, 1.0), np.where(inside_now, 1.0, 0.0))
    keep = np.where(moving, real & (hi > lo), inside_now)
    if not keep.any():
        return 0.0
    spans = sorted(zip(lo[keep].tolist(), hi[keep].tolist()))
    total, start, end = 0.0, spans[0][0], spans[0][1]
    for a, b in spans[1:]:
        if a > end:
            total += end - start
            start, end = a, b
        else:
            end = max(end, b)
    return total + end - start


def polygon_approach(p0: np.ndarray, p1: np.ndarray, vertices: np.ndarray):
    """Each agent's motion p0 -> p1 (rows) against a polygon: (s of the closest approach,
    signed distance: negative inside, the depth to the boundary)."""
    edges_a = vertices
    edges_b = np.roll(vertices, -1, axis=0)
    best = np.full(len(p0), math.inf)
    best_s = np.zeros(len(p0))
    for a, b in zip(edges_a, edges_b):
        s, distance = _segment_distance(p0, p1, a, b)
        closer = (distance < best) | ((distance == best) & (s < best_s))  # the first crossing
        best = np.where(closer, distance, best)
        best_s = np.where(closer, s, best_s)
    inside = _inside(p0, vertices) | _inside(p1, vertices)
    depth0 = _boundary_distance(p0, edges_a, edges_b)
    depth1 = _boundary_distance(p1, edges_a, edges_b)
    inside0, inside1 = _inside(p0, vertices), _inside(p1, vertices)
    depth = np.maximum(np.where(inside0, depth0, 0.0), np.where(inside1, depth1, 0.0))
    signed = np.where(inside, -depth, best)
    return np.where(inside0, 0.0, best_s), signed


def polygon_entry(p0, p1, vertices: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """The fraction of each motion p0 -> p1 at which a disc of radius `radii` first touches
    the polygon (0 if it starts touching; 1 if it never does): the first entry into any
    edge's capsule (its band of half-width r, or a disc of radius r at a vertex)."""
    touching = (polygon_approach(p0, p0, vertices)[1] - radii) < 0.0
    first = np.ones(len(p0))
    dp = p1 - p0
    for a, b in zip(vertices, np.roll(vertices, -1, axis=0)):
        first = np.minimum(first, _band_entry(p0, dp, a, b, radii))
        moving_in = entry_fraction(p0 - a, dp, radii)
        _, _, real = _roots(p0 - a, dp, radii)
        first = np.where(real & (moving_in < first), moving_in, first)
    return np.where(touching, 0.0, first)


def _band_entry(p0, dp, a, b, radii) -> np.ndarray:
    """Where each motion first comes within `radii` of the line a-b, between a and b."""
    edge = b - a
    length = math.hypot(*edge)
    tangent = edge / length
    normal = np.array([-tangent[1], tangent[0]])
    offset = (p0 - a) @ normal
    rate = dp @ normal
    out = np.ones(len(p0))
    for side in (1.0, -1.0):
        with np.errstate(invalid="ignore", divide="ignore"):
            s = np.where(rate != 0.0, (side * radii - offset) / rate, -1.0)
        along = (p0 + s[:, None] * dp - a) @ tangent
        ok = (rate != 0.0) & (s >= 0.0) & (s <= 1.0) & (along >= 0.0) & (along <= length)
        out = np.where(ok & (s < out), s, out)
    return out


def _boundary_distance(q: np.ndarray, edges_a, edges_b) -> np.ndarray:
    out = np.full(len(q), math.inf)
    for a, b in zip(edges_a, edges_b):
        _, distance = _segment_distance(q, q, a, b)
        out = np.minimum(out, distance)
    return out


def _segment_distance(p0, p1, a, b):
    """Distance between each moving segment p0 -> p1 and the fixed segment a -> b, and the
    fraction along p0 -> p1 where it is reached."""
    crossing_s, crosses = _crossing(p0, p1, a, b)
    candidates = []
    for s in (np.zeros(len(p0)), np.ones(len(p0))):
        q = p0 + s[:, None] * (p1 - p0)
        candidates.append((s, _point_segment(q, a, b)))
    for end in (a, b):
        s, distance = closest_approach(p0 - end, p1 - p0)
        candidates.append((s, distance))
    s_best, d_best = candidates[0]
    for s, distance in candidates[1:]:
        closer = distance < d_best
        s_best = np.where(closer, s, s_best)
        d_best = np.where(closer, distance, d_best)
    return np.where(crosses, crossing_s, s_best), np.where(crosses, 0.0, d_best)


def _point_segment(q: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ab = b - a
    length = float(ab @ ab)
    s = np.clip(((q - a) @ ab) / length, 0.0, 1.0) if length > 0 else np.zeros(len(q))
    closest = a + s[:, None] * ab
    return np.hypot(*(q - closest).T)


def _crossing(p0, p1, a, b):
    """Where each segment p0 -> p1 properly crosses a -> b: (fraction along it, crosses)."""
    d = p1 - p0
    e = b - a
    denominator = d[:, 0] * e[1] - d[:, 1] * e[0]
    w = a - p0
    with np.errstate(invalid="ignore", divide="ignore"):
        s = (w[:, 0] * e[1] - w[:, 1] * e[0]) / denominator
        u = (w[:, 0] * d[:, 1] - w[:, 1] * d[:, 0]) / denominator
    crosses = (denominator != 0.0) & (s >= 0) & (s <= 1) & (u >= 0) & (u <= 1)
    return np.where(crosses, s, 0.0), crosses


def _inside(q: np.ndarray, vertices: np.ndarray) -> np.ndarray:
    """Even-odd rule."""
    x, y = q[:, 0], q[:, 1]
    inside = np.zeros(len(q), dtype=bool)
    for (xa, ya), (xb, yb) in zip(vertices, np.roll(vertices, -1, axis=0)):
        straddles = (ya > y) != (yb > y)
        with np.errstate(invalid="ignore", divide="ignore"):
            x_cross = xa + (y - ya) * (xb - xa) / (yb - ya)
        inside ^= straddles & (x < x_cross)
    return inside


def batch_collisions(formation, times: np.ndarray, trajectory: np.ndarray) -> dict:
    """The offline simulator's count: for a trajectory (T, B, n, 2) on the grid `times`,
    whether each of the B runs passed through a collision of two bodies (on the straight
    motion between grid times, as `BodyMonitor`), its first time, and each run's smallest
    gap. Obstacles go through one `BodyMonitor` per run."""
    config = formation.config
    steps, runs = trajectory.shape[:2]
    monitor = BodyMonitor(formation, config.body, config.obstacles)
    collided = np.zeros(runs, dtype=bool)
    first = np.full(runs, math.nan)
    min_gap = np.full(runs, math.inf)
    if config.body is not None and len(monitor.a):
        a, b, reach = monitor.a, monitor.b, np.tile(monitor.reach, runs)
        rel = trajectory[:, :, a] - trajectory[:, :, b]  # (T, B, P, 2)
        pairs = len(a)
        for step in range(steps):
            r0 = rel[max(step - 1, 0)].reshape(-1, 2)
            dr = rel[step].reshape(-1, 2) - r0
            _, distance = closest_approach(r0, dr)
            gap = (distance - reach).reshape(runs, pairs)
            min_gap = np.minimum(min_gap, gap.min(axis=1))
            hit = (gap < 0.0).any(axis=1) & ~collided
            if hit.any():
                t0 = times[max(step - 1, 0)]
                entry = t0 + entry_fraction(r0, dr, reach).reshape(runs, pairs) * (times[step] - t0)
                entry = np.where(gap < 0.0, entry, math.inf).min(axis=1)
                first = np.where(hit, entry, first)
                collided |= hit
    if config.obstacles:
        for run in range(runs):
            single = BodyMonitor(formation, config.body, config.obstacles)
            for t, p in zip(times.tolist(), trajectory[:, run]):
                single.add(t, p)
            if single.obstacle_contacts.count:
                collided[run] = True
                first[run] = np.fmin(first[run], single.obstacle_contacts.first_t)
    return {"collided": collided, "first_t": first, "min_gap": min_gap}


def separated_starts(formation, samples: int, seed, tries: tuple = (4, 16, 64, 256)):
    """`samples` starts from the config's `initial:` in which no two bodies overlap and no
    body touches an obstacle: the first such of one seeded stream of draws (a longer
    stream if too few are found), so the same seed gives the same starts. None if even the
    longest stream has too few."""
    config = formation.config
    if config.initial.positions is not None:
        return formation.initial_positions(samples, seed)
    for factor in tries:
        draws = formation.initial_positions(samples * factor + 16, seed)
        keep = [b for b in range(len(draws)) if _clear(formation, draws[b])]
        if len(keep) >= samples:
            return draws[keep[:samples]]
    return None


def _clear(formation, p: np.ndarray) -> bool:
    monitor = BodyMonitor(formation, formation.config.body, formation.config.obstacles)
    monitor.add(0.0, p)
    return not monitor.collided
