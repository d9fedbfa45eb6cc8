"""Certified gains: every equilibrium of a new agent whose two parents are pinned.

For triangle (i, j, k) of the Henneberg sequence, pin p_i and p_j at their target
positions and let agent k descend

    V(p) = 1/4 (|p - p_i|^2 - d_ki^2)^2 + 1/4 (|p - p_j|^2 - d_kj^2)^2 + K/2 (Z(p) - Z*)^2.

Pinned frame: p_i = (-a, 0), p_j = (a, 0), a = |p_i - p_j| / 2, so Z = a y. In units
of a (x -> x / a, V -> V / a^4, Hessian -> Hessian / a^2) the gradient is

    f = 2 x r^2 + A x - B,   g = 2 y r^2 + C y - D,   r^2 = x^2 + y^2,
    A = 6 - s,  B = delta,  C = 2 - s + K,  D = K y*,
    s = (d_ki^2 + d_kj^2) / a^2,  delta = (d_ki^2 - d_kj^2) / a^2,  y* = Z* / a^2,

and the correct point is (delta / 4, y*). A shape is the triple (s, delta, y*); K is
dimensionless, so the thresholds depend on the triangle's shape only.

Finding every equilibrium (why none is missed). With z = x + i y and w = conj(z),
f + i g = E1 := (2 z^2 + beta) w + alpha z - gamma and f - i g = E2 := 2 z w^2 + alpha w
+ beta z - conj(gamma), with alpha = (A + C)/2, beta = (A - C)/2 = (4 - K)/2,
gamma = B + i D. Every real equilibrium gives a common root (z, w) of E1 and E2, so z is a
root of their resultant in w, the quintic

    P(z) = 4b z^5 - 4c' z^4 + 4b^2 z^3 - (4b c' + 2a c) z^2 + (b^3 - a^2 b + 2c^2) z
           + (a b c - b^2 c'),   (a, b, c, c' = alpha, beta, gamma, conj(gamma)).

All five roots come from a companion matrix; each is polished by real Newton on (f, g),
kept when its residual is at rounding level, and de-duplicated. Independent checks:
a proven radius (`bound_radius`) outside which no equilibrium lies, and a dense-start
Newton search inside it (`cross_check`).

Thresholds. `K_unique`: above it the correct point is the only equilibrium. `K_safe`:
above it the correct point is the only stable one (a degenerate wrong equilibrium counts
as possibly stable). Both properties are evaluated on a fine log grid of K, every change
is bracketed and refined by bisection, and every interval where a property holds is
reported. As K -> infinity the equilibria tend to the real roots of the cubic
f(x, y*) = 0 (the area term pins y to y*); that limit decides the top of the grid.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from swarm.formation.errors import FormationError
from swarm.formation.graph import Formation

K_MIN = 1e-3
K_MAX = 1e4
K_CEILING = 1e8  # the grid is extended up to here while it disagrees with the K -> inf limit
K_FLOOR = 1e-9  # and down to here while a property already holds at its bottom
PER_DECADE = 200  # grid points per decade of K: steps of 1.2 %
RESIDUAL_TOL = 1e-10  # relative to the size of the terms of the gradient
DUPLICATE_TOL = 1e-7  # relative to max(1, |p|), in units of a
EIGEN_TOL = 1e-9  # relative to the size of the Hessian's terms
CORRECT_TOL = 1e-6

KINDS = ("stable", "saddle", "unstable", "degenerate")


class SolverError(FormationError):
    """The numerics failed a self-check (e.g. lost the correct point); never silently ignored."""


# --------------------------------------------------------------------------- shapes


@dataclass(frozen=True)
class PinnedTriangle:
    """Agent k of triangle (i, j, k) with i and j pinned at their target positions."""

    triangle: tuple[int, int, int]
    half_base: float  # a
    d_ki: float
    d_kj: float
    area: float  # Z*
    origin: tuple[float, float] = (0.0, 0.0)  # world position of the base midpoint
    axis: tuple[float, float] = (1.0, 0.0)  # world unit vector from p_i to p_j

    @classmethod
    def from_apex(
        cls, x: float, y: float, half_base: float = 1.0, triangle: tuple[int, int, int] = (1, 2, 3)
    ) -> PinnedTriangle:
        """The triangle with p_i = (-a, 0), p_j = (a, 0) and target apex a (x, y), y > 0.

        (x, y) is in units of a = half_base, like the axes of `threshold_map`.
        """
        if not y > 0:
            raise ValueError("the apex must lie above the base (positive signed area)")
        a = half_base
        return cls(
            triangle, a, a * float(np.hypot(x + 1, y)), a * float(np.hypot(x - 1, y)), a * a * y
        )

    @property
    def shape(self) -> tuple[float, float, float]:
        """(s, delta, y*) in units of a."""
        a2 = self.half_base**2
        return (
            (self.d_ki**2 + self.d_kj**2) / a2,
            (self.d_ki**2 - self.d_kj**2) / a2,
            self.area / a2,
        )

    @property
    def apex(self) -> np.ndarray:
        """The correct position of agent k in the pinned frame (units of length)."""
        _, delta, ystar = self.shape
        return self.half_base * np.array([delta / 4.0, ystar])

    def to_world(self, position) -> np.ndarray:
        """A pinned-frame position in the config's target frame."""
        x, y = position
        ux, uy = self.axis
        return np.array([self.origin[0] + x * ux - y * uy, self.origin[1] + x * uy + y * ux])


def pinned_triangles(formation: Formation) -> list[PinnedTriangle]:
    """One pinned problem per triangle of the Henneberg sequence, in order."""
    found = []
    for i, j, k in formation.triangles:
        role = formation.roles[k]
        p_i, p_j = formation.target[i - 1], formation.target[j - 1]
        base = p_j - p_i
        length = float(np.linalg.norm(base))
        if formation.equilateral:
            length = formation.config.d
        axis = base / np.linalg.norm(base)
        origin = (p_i + p_j) / 2.0
        found.append(
            PinnedTriangle(
                (i, j, k),
                length / 2.0,
                role.distances[0],
                role.distances[1],
                role.area,
                (float(origin[0]), float(origin[1])),
                (float(axis[0]), float(axis[1])),
            )
        )
    return found


# --------------------------------------------------------------------------- the solver


def _coefficients(s, delta, ystar, K):
    """A, B, C, D of the normalised gradient, broadcast over arrays."""
    A = 6.0 - s
    B = delta
    C = 2.0 - s + K
    D = K * ystar
    return A, B, C, D


def _quintic(A, B, C, D) -> np.ndarray:
    """Coefficients (N, 6), highest power first, of the resultant P(z)."""
    a = (A + C) / 2.0
    b = (A - C) / 2.0
    c = B + 1j * D
    cc = np.conj(c)
    return np.stack(
        [
            4 * b + 0j,
            -4 * cc,
            4 * b * b + 0j,
            -4 * b * cc - 2 * a * c,
            b**3 - a * a * b + 2 * c * c,
            a * b * c - b * b * cc,
        ],
        axis=-1,
    )


def _roots(coefficients: np.ndarray) -> np.ndarray:
    """All roots (N, 5) of each quintic, NaN where the degree drops."""
    n = coefficients.shape[0]
    roots = np.full((n, 5), np.nan + 0j)
    size = np.abs(coefficients).max(axis=1)
    full = np.abs(coefficients[:, 0]) > 1e-13 * size
    if full.any():
        c = coefficients[full]
        companion = np.zeros((c.shape[0], 5, 5), dtype=complex)
        companion[:, 0, :] = -c[:, 1:] / c[:, :1]
        companion[:, np.arange(1, 5), np.arange(4)] = 1.0
        roots[full] = np.linalg.eigvals(companion)
    for row in np.flatnonzero(~full):  # K within rounding of 4: degree drops
        r = np.roots(coefficients[row])
        roots[row, : r.size] = r
    return roots


def _gradient(x, y, A, B, C, D):
    r2 = x * x + y * y
    return 2 * x * r2 + A * x - B, 2 * y * r2 + C * y - D


def _hessian(x, y, A, C):
    return 6 * x * x + 2 * y * y + A, 4 * x * y, 2 * x * x + 6 * y * y + C


def _newton(x, y, A, B, C, D, iterations: int, max_step: float | np.ndarray = np.inf):
    """Real Newton on (f, g) = 0, elementwise; steps capped at max_step."""
    with np.errstate(all="ignore"):
        for _ in range(iterations):
            f, g = _gradient(x, y, A, B, C, D)
            h11, h12, h22 = _hessian(x, y, A, C)
            det = h11 * h22 - h12 * h12
            dx = (h22 * f - h12 * g) / det
            dy = (h11 * g - h12 * f) / det
            good = np.isfinite(dx) & np.isfinite(dy)
            dx = np.where(good, dx, 0.0)
            dy = np.where(good, dy, 0.0)
            length = np.hypot(dx, dy)
            shrink = np.minimum(1.0, max_step / np.maximum(length, 1e-300))
            x = x - shrink * dx
            y = y - shrink * dy
    return x, y


def _residual_ok(x, y, A, B, C, D):
    # Per component: f does not depend on K, so a large K must not loosen the test on f
    # (at large K, x is the soft direction).
    f, g = _gradient(x, y, A, B, C, D)
    rho = np.maximum(1.0, np.hypot(x, y))
    size_f = 2 * rho**3 + np.abs(A) * rho + np.abs(B)
    size_g = 2 * rho**3 + np.abs(C) * rho + np.abs(D)
    with np.errstate(invalid="ignore"):
        return (
            np.isfinite(x)
            & np.isfinite(y)
            & (np.abs(f) <= RESIDUAL_TOL * size_f)
            & (np.abs(g) <= RESIDUAL_TOL * size_g)
        )


def _dedupe(x, y, valid):
    """Drop later copies of the same point along the last axis."""
    dist = np.hypot(x[..., :, None] - x[..., None, :], y[..., :, None] - y[..., None, :])
    rho = np.maximum(1.0, np.hypot(x, y))
    same = dist <= DUPLICATE_TOL * rho[..., None, :]
    m = x.shape[-1]
    earlier = np.tril(np.ones((m, m), dtype=bool), -1)  # [j, i]: i < j
    duplicate = (same & earlier & valid[..., None, :]).any(axis=-1)
    return valid & ~duplicate


def _eigenvalues(x, y, A, C):
    h11, h12, h22 = _hessian(x, y, A, C)
    mean = (h11 + h22) / 2
    radius = np.hypot((h11 - h22) / 2, h12)
    return mean - radius, mean + radius


def _kind_codes(low, high, A, C, x, y):
    """0 stable, 1 saddle, 2 unstable, 3 degenerate (indices into KINDS)."""
    tol = EIGEN_TOL * (6 * (x * x + y * y) + np.abs(A) + np.abs(C) + 1.0)
    code = np.full(low.shape, 3)
    code = np.where(low > tol, 0, code)
    code = np.where((low < -tol) & (high > tol), 1, code)
    code = np.where(high < -tol, 2, code)
    return code


@dataclass
class _Batch:
    """Equilibria of N problems in units of a; slots (N, 5), `valid` marks real ones."""

    x: np.ndarray
    y: np.ndarray
    valid: np.ndarray
    low: np.ndarray
    high: np.ndarray
    kind: np.ndarray
    correct: np.ndarray  # (N, 5) slot is the correct point

    @property
    def count(self) -> np.ndarray:
        return self.valid.sum(axis=1)

    @property
    def unique(self) -> np.ndarray:
        return (self.count == 1) & self.correct.any(axis=1)

    @property
    def safe(self) -> np.ndarray:
        wrong = self.valid & ~self.correct
        possibly_stable = wrong & ((self.kind == 0) | (self.kind == 3))
        return self.correct.any(axis=1) & ~possibly_stable.any(axis=1)


def _solve(s, delta, ystar, K) -> _Batch:
    """Every real equilibrium of N problems (arrays broadcast to shape (N,))."""
    s, delta, ystar, K = (np.atleast_1d(np.asarray(v, dtype=float)) for v in (s, delta, ystar, K))
    s, delta, ystar, K = (v.ravel() for v in np.broadcast_arrays(s, delta, ystar, K))
    A, B, C, D = (v[:, None] for v in _coefficients(s, delta, ystar, K))
    z = _roots(_quintic(A[:, 0], B[:, 0], C[:, 0], D[:, 0]))
    x, y = _newton(z.real, z.imag, A, B, C, D, iterations=12)
    valid = _residual_ok(x, y, A, B, C, D)
    valid = _dedupe(x, y, valid)
    low, high = _eigenvalues(x, y, A, C)
    kind = _kind_codes(low, high, A, C, x, y)
    xs, ys = delta[:, None] / 4.0, ystar[:, None]
    near = np.hypot(x - xs, y - ys) <= CORRECT_TOL * np.maximum(1.0, np.hypot(xs, ys))
    correct = valid & near
    return _Batch(x, y, valid, low, high, kind, correct)


# --------------------------------------------------------------------------- one gain


@dataclass(frozen=True)
class Equilibrium:
    position: tuple[float, float]  # pinned frame, p_i = (-a, 0), p_j = (a, 0)
    world: tuple[float, float]  # the config's target frame
    kind: str  # stable | saddle | unstable | degenerate
    eigenvalues: tuple[float, float]  # of the Hessian of V, ascending
    correct: bool

    def as_dict(self) -> dict:
        return {
            "position": list(self.position),
            "world": list(self.world),
            "kind": self.kind,
            "eigenvalues": list(self.eigenvalues),
            "correct": self.correct,
        }


def equilibria(triangle: PinnedTriangle, K: float) -> list[Equilibrium]:
    """Every equilibrium of agent k at gain K: the correct point first, then by kind."""
    s, delta, ystar = triangle.shape
    batch = _solve(s, delta, ystar, K)
    a = triangle.half_base
    found = []
    for slot in np.flatnonzero(batch.valid[0]):
        x, y = (v if abs(v) > 1e-13 else 0.0 for v in (batch.x[0, slot], batch.y[0, slot]))
        position = (float(a * x), float(a * y))
        world = triangle.to_world(position)
        found.append(
            Equilibrium(
                position,
                (float(world[0]), float(world[1])),
                KINDS[batch.kind[0, slot]],
                (float(a * a * batch.low[0, slot]), float(a * a * batch.high[0, slot])),
                bool(batch.correct[0, slot]),
            )
        )
    if not any(e.correct for e in found):
        raise SolverError(
            f"triangle {triangle.triangle}: the solver lost the correct point at K = {K}"
        )
    return sorted(found, key=lambda e: (not e.correct, KINDS.index(e.kind), e.position))


def bound_radius(triangle: PinnedTriangle, K: float) -> float:
    """A proven radius (about the base midpoint) outside which no equilibrium lies.

    At an equilibrium 0 = x f + y g = 2 r^4 + A x^2 + C0 y^2 - B x + K (y^2 - y* y) with
    C0 = C - K. With m = min(A, C0): A x^2 + C0 y^2 >= m r^2 and -B x >= -|B| r, and either
    K (y^2 - y* y) >= -K y*^2 / 4, or >= -K y* r (y* > 0: the target area is positive).
    So r is at most the positive root of
    2 r^4 + m r^2 - |B| r - K y*^2 / 4 and of 2 r^3 + m r - |B| - K y*.
    """
    s, delta, ystar = triangle.shape
    A, B, C, D = _coefficients(s, delta, ystar, K)
    m = min(A, C - K)
    quartic = np.roots([2.0, 0.0, m, -abs(B), -K * ystar * ystar / 4.0])
    cubic = np.roots([2.0, 0.0, m, -abs(B) - D])
    largest = [
        max(r.real for r in roots if abs(r.imag) < 1e-9 * (1 + abs(r)))
        for roots in (quartic, cubic)
    ]
    return triangle.half_base * float(min(largest)) * (1 + 1e-9)


def cross_check(
    triangle: PinnedTriangle, K: float, rings: int = 24, spokes: int = 48, iterations: int = 60
) -> dict:
    """Dense-start Newton inside the proven radius, compared with the algebraic solution.

    Returns the radius, the number of starts, the equilibria each method found and
    `missed`: points the dense search found that the algebraic method did not (must be 0).
    """
    s, delta, ystar = triangle.shape
    a = triangle.half_base
    R = bound_radius(triangle, K) / a
    radii = R * (np.arange(1, rings + 1) / rings)
    angles = 2 * np.pi * (np.arange(spokes) + 0.5) / spokes
    x0 = np.concatenate([[0.0], (radii[:, None] * np.cos(angles)).ravel()])
    y0 = np.concatenate([[0.0], (radii[:, None] * np.sin(angles)).ravel()])
    A, B, C, D = _coefficients(s, delta, ystar, K)
    x, y = _newton(x0, y0, A, B, C, D, iterations=iterations, max_step=R / 4)
    valid = _residual_ok(x, y, A, B, C, D) & (np.hypot(x, y) <= R)
    x, y = x[valid], y[valid]
    keep = _dedupe(x[None], y[None], np.ones((1, x.size), dtype=bool))[0]
    dense = np.stack([x[keep], y[keep]], axis=1)
    algebraic = np.array([e.position for e in equilibria(triangle, K)]) / a
    outside = int((np.hypot(algebraic[:, 0], algebraic[:, 1]) > R).sum())
    gaps = np.hypot(
        dense[:, None, 0] - algebraic[None, :, 0], dense[:, None, 1] - algebraic[None, :, 1]
    )
    missed = int((gaps.min(axis=1) > 1e-6 * np.maximum(1.0, R)).sum()) if dense.size else 0
    return {
        "radius": float(R * a),
        "starts": int(x0.size),
        "dense_found": int(dense.shape[0]),
        "algebraic_found": int(algebraic.shape[0]),
        "missed": missed,
        "outside_radius": outside,
    }


# --------------------------------------------------------------------------- thresholds over K


def _limit_property(s, delta, ystar):
    """(unique, safe) as K -> infinity, or None when the limit is degenerate.

    The area term pins y to y*, and x solves the cubic f(x, y*) = 2 x^3 + (2 y*^2 + A) x
    - B = 0. One simple real root: unique and safe. Three simple real roots: the slopes
    alternate +, -, + so a second stable point survives every K: neither.
    """
    p = (2 * ystar * ystar + 6.0 - s) / 2.0
    q = -delta / 2.0
    disc = -4 * p**3 - 27 * q**2  # of x^3 + p x + q
    scale = 4 * abs(p) ** 3 + 27 * q * q + 1e-300
    if abs(disc) <= 1e-9 * scale:
        return None
    holds = disc < 0
    return holds, holds


@dataclass(frozen=True)
class Thresholds:
    """Where each property holds over K. A threshold is the lower end of the interval that
    reaches infinity; inf when there is none (e.g. a window of safe gains only)."""

    K_unique: float  # above it the correct point is the only equilibrium
    K_safe: float  # above it the correct point is the only stable equilibrium
    unique_intervals: list[tuple[float, float]]  # where the property holds
    safe_intervals: list[tuple[float, float]]
    K_range: tuple[float, float]  # the scanned grid; inf above it comes from the limit
    limit_resolved: bool  # the grid's top agrees with the K -> inf limit

    @property
    def single_crossing(self) -> dict:
        return {
            "unique": bool(
                len(self.unique_intervals) == 1 and np.isinf(self.unique_intervals[0][1])
            ),
            "safe": bool(len(self.safe_intervals) == 1 and np.isinf(self.safe_intervals[0][1])),
        }


def _bisect(shape, lo, hi, holds_at_hi, which: str, steps: int = 60):
    """Refine many brackets at once; returns the crossing K (log-midpoint of the final bracket)."""
    s, delta, ystar = shape
    lo = np.asarray(lo, dtype=float).copy()
    hi = np.asarray(hi, dtype=float).copy()
    holds_at_hi = np.asarray(holds_at_hi, dtype=bool)
    for _ in range(steps):
        if np.all(hi / lo - 1 < 1e-13):
            break
        mid = np.sqrt(lo * hi)
        batch = _solve(s, delta, ystar, mid)
        holds = getattr(batch, which)
        same_as_hi = holds == holds_at_hi
        hi = np.where(same_as_hi, mid, hi)
        lo = np.where(same_as_hi, lo, mid)
    return np.sqrt(lo * hi)


def _intervals(grid, holds, crossings, top_inf):
    """Intervals of the grid where `holds`, with refined ends."""
    out = []
    start = grid[0] if holds[0] else None
    for g in np.flatnonzero(holds[:-1] != holds[1:]):
        if holds[g + 1]:
            start = crossings[g]
        else:
            out.append((float(start), float(crossings[g])))
            start = None
    if start is not None:
        out.append((float(start), np.inf if top_inf else float(grid[-1])))
    return out


def _log_grid(bottom: float, top: float, per_decade: int) -> np.ndarray:
    return np.logspace(
        np.log10(bottom), np.log10(top), int(np.ceil(np.log10(top / bottom) * per_decade)) + 1
    )


def _scan(shapes: np.ndarray, grid: np.ndarray, names) -> dict[str, np.ndarray]:
    """Both properties (M, G) for M shapes (M, 3) over one grid of K."""
    out = {"unique": np.zeros((len(shapes), grid.size), dtype=bool)}
    out["safe"] = np.zeros_like(out["unique"])
    chunk = max(1, 50_000 // grid.size)
    for start in range(0, len(shapes), chunk):
        part = shapes[start : start + chunk]
        batch = _solve(part[:, 0, None], part[:, 1, None], part[:, 2, None], grid[None, :])
        found = batch.correct.any(axis=1).reshape(len(part), grid.size)
        if not found.all():
            lost = start + int(np.flatnonzero(~found.all(axis=1))[0])
            raise SolverError(f"triangle {names[lost]}: the solver lost the correct point")
        out["unique"][start : start + chunk] = batch.unique.reshape(len(part), grid.size)
        out["safe"][start : start + chunk] = batch.safe.reshape(len(part), grid.size)
    return out


def _agrees(props: dict, limit, index: int = -1) -> bool:
    return (
        limit is not None
        and props["unique"][index] == limit[0]
        and props["safe"][index] == limit[1]
    )


def thresholds(
    triangle: PinnedTriangle,
    K_min: float = K_MIN,
    K_max: float = K_MAX,
    per_decade: int = PER_DECADE,
) -> Thresholds:
    """K_unique and K_safe of one triangle, with every interval where each property holds."""
    return thresholds_many([triangle], K_min, K_max, per_decade)[0]


def thresholds_many(
    triangles: list[PinnedTriangle],
    K_min: float = K_MIN,
    K_max: float = K_MAX,
    per_decade: int = PER_DECADE,
) -> list[Thresholds]:
    """`thresholds` for many triangles at once (one batched scan and bisection)."""
    shapes = np.array([t.shape for t in triangles], dtype=float).reshape(-1, 3)
    names = [t.triangle for t in triangles]
    limits = [_limit_property(*shape) for shape in shapes]
    grid = _log_grid(K_min, K_max, per_decade)
    scanned = _scan(shapes, grid, names)
    grids, props, agrees = [], [], []
    for m, limit in enumerate(limits):
        mine = {which: holds[m] for which, holds in scanned.items()}
        top, bottom = K_max, K_min
        mine_grid = grid
        while True:  # rare: a property holds at the bottom, or the top is not yet the limit
            agree = _agrees(mine, limit)
            if (mine["unique"][0] or mine["safe"][0]) and bottom > K_FLOOR:
                bottom /= 100.0
            elif not agree and top < K_CEILING:
                top *= 100.0
            else:
                break
            mine_grid = _log_grid(bottom, top, per_decade)
            mine = {
                which: holds[0]
                for which, holds in _scan(shapes[m : m + 1], mine_grid, names[m : m + 1]).items()
            }
        grids.append(mine_grid)
        props.append(mine)
        agrees.append(agree)

    crossings = [
        {which: np.full(len(g) - 1, np.nan) for which in ("unique", "safe")} for g in grids
    ]
    for which in ("unique", "safe"):
        owner, cell = [], []
        for m, mine in enumerate(props):
            change = np.flatnonzero(mine[which][:-1] != mine[which][1:])
            owner += [m] * change.size
            cell += list(change)
        if not owner:
            continue
        owner, cell = np.array(owner), np.array(cell)
        lo = np.array([grids[m][g] for m, g in zip(owner, cell)])
        hi = np.array([grids[m][g + 1] for m, g in zip(owner, cell)])
        holds_at_hi = np.array([props[m][which][g + 1] for m, g in zip(owner, cell)])
        refined = _bisect(tuple(shapes[owner].T), lo, hi, holds_at_hi, which)
        for m, g, k in zip(owner, cell, refined):
            crossings[m][which][g] = k

    results = []
    for m in range(len(shapes)):
        found = {}
        for which in ("unique", "safe"):
            holds = props[m][which]
            intervals = _intervals(
                grids[m], holds, crossings[m][which], bool(holds[-1]) and agrees[m]
            )
            threshold = intervals[-1][0] if intervals and np.isinf(intervals[-1][1]) else np.inf
            found[which] = (threshold, intervals)
        results.append(
            Thresholds(
                found["unique"][0],
                found["safe"][0],
                found["unique"][1],
                found["safe"][1],
                (float(grids[m][0]), float(grids[m][-1])),
                bool(agrees[m]),
            )
        )
    return results


# --------------------------------------------------------------------------- a formation


@dataclass
class TriangleReport:
    triangle: PinnedTriangle
    thresholds: Thresholds
    K: float
    equilibria: list[Equilibrium]
    cross_check: dict

    @property
    def unique_at_K(self) -> bool:
        return len(self.equilibria) == 1

    @property
    def safe_at_K(self) -> bool:
        return not any(
            (not e.correct) and e.kind in ("stable", "degenerate") for e in self.equilibria
        )

    @property
    def wrong_stable(self) -> list[Equilibrium]:
        return [e for e in self.equilibria if not e.correct and e.kind in ("stable", "degenerate")]

    def as_dict(self) -> dict:
        t, th = self.triangle, self.thresholds
        return {
            "triangle": list(t.triangle),
            "agent": t.triangle[2],
            "parents": list(t.triangle[:2]),
            "base": 2 * t.half_base,
            "d_ki": t.d_ki,
            "d_kj": t.d_kj,
            "area": t.area,
            "apex": [float(v) for v in t.apex],
            "K_unique": _finite_or_none(th.K_unique),
            "K_safe": _finite_or_none(th.K_safe),
            "unique_intervals": [[lo, _finite_or_none(hi)] for lo, hi in th.unique_intervals],
            "safe_intervals": [[lo, _finite_or_none(hi)] for lo, hi in th.safe_intervals],
            "single_crossing": th.single_crossing,
            "K_range": list(th.K_range),
            "limit_resolved": th.limit_resolved,
            "K": self.K,
            "unique_at_K": self.unique_at_K,
            "safe_at_K": self.safe_at_K,
            "status": "ok" if self.safe_at_K else "warn",
            "equilibria": [e.as_dict() for e in self.equilibria],
            "cross_check": self.cross_check,
        }


def _finite_or_none(value: float):
    return None if np.isinf(value) else float(value)


@dataclass
class Certificate:
    K: float
    triangles: list[TriangleReport] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return all(t.safe_at_K for t in self.triangles)

    def worst(self, which: str) -> TriangleReport:
        return max(self.triangles, key=lambda t: getattr(t.thresholds, which))

    def as_dict(self) -> dict:
        worst_u, worst_s = self.worst("K_unique"), self.worst("K_safe")
        return {
            "K": self.K,
            "ok": self.ok,
            "K_unique_max": _finite_or_none(worst_u.thresholds.K_unique),
            "K_unique_triangle": list(worst_u.triangle.triangle),
            "K_safe_max": _finite_or_none(worst_s.thresholds.K_safe),
            "K_safe_triangle": list(worst_s.triangle.triangle),
            "triangles": [t.as_dict() for t in self.triangles],
        }


def certify(formation: Formation, K: float | None = None) -> Certificate:
    """Thresholds, equilibria at K (the config's unless given) and cross-checks, per triangle."""
    K = formation.config.K if K is None else float(K)
    certificate = Certificate(K)
    triangles = pinned_triangles(formation)
    shapes: dict[tuple, PinnedTriangle] = {}  # thresholds depend on the shape only
    for triangle in triangles:
        shapes.setdefault(tuple(np.round(triangle.shape, 12)), triangle)
    by_shape = dict(zip(shapes, thresholds_many(list(shapes.values()))))
    checks: dict[tuple, dict] = {}  # the cross-check also on the size
    for triangle in triangles:
        key = tuple(np.round(triangle.shape, 12))
        sized = key + (round(triangle.half_base, 12),)
        if sized not in checks:
            checks[sized] = cross_check(triangle, K)
        certificate.triangles.append(
            TriangleReport(
                triangle,
                by_shape[key],
                K,
                equilibria(triangle, K),
                checks[sized],
            )
        )
    return certificate


# --------------------------------------------------------------------------- shape maps


def threshold_map(
    apex_x: np.ndarray,
    apex_y: np.ndarray,
    K_min: float = K_MIN,
    K_max: float = K_MAX,
    per_decade: int = 10,
) -> tuple[np.ndarray, np.ndarray]:
    """K_unique and K_safe for apexes (x, y) over a base from (-1, 0) to (1, 0).

    Only the top crossing is computed (the infimum of the gains above which the property
    holds for good): inf where no gain works, K_min where the property holds on the whole
    grid (an upper bound), NaN where the grid's top disagrees with the K -> inf limit.
    """
    X, Y = np.meshgrid(np.asarray(apex_x, float), np.asarray(apex_y, float))
    x, y = X.ravel(), Y.ravel()
    s = 2 * x * x + 2 * y * y + 2.0
    delta = 4.0 * x
    grid = _log_grid(K_min, K_max, per_decade)
    scanned = _scan(
        np.stack([s, delta, y], axis=1), grid, [f"apex ({a:g}, {b:g})" for a, b in zip(x, y)]
    )
    unique, safe = scanned["unique"], scanned["safe"]
    limits = [_limit_property(*v) for v in zip(s, delta, y)]
    out = []
    for col, holds in enumerate((unique, safe)):
        limit_holds = np.array([lim is not None and lim[col] for lim in limits])
        fails = ~holds
        last_fail = grid.size - 1 - np.argmax(fails[:, ::-1], axis=1)
        never = ~limit_holds & ~holds[:, -1]
        unresolved = limit_holds != holds[:, -1]  # the grid's top disagrees with the limit
        always = ~fails.any(axis=1)  # holds down to K_min: report K_min, an upper bound
        result = np.full(x.size, np.inf)
        result[unresolved] = np.nan
        result[always & ~unresolved] = grid[0]
        todo = np.flatnonzero(~never & ~unresolved & ~always)
        if todo.size:
            result[todo] = _bisect(
                (s[todo], delta[todo], y[todo]),
                grid[last_fail[todo]],
                grid[last_fail[todo] + 1],
                np.ones(todo.size, dtype=bool),
                ("unique", "safe")[col],
                steps=26,
            )
        out.append(result.reshape(X.shape))
    return out[0], out[1]
