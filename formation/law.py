"""The layered gradient law (docs/design.md, "The law").

Each agent descends only its own potential, written with what it measures
itself: `r_i = p_i - p_k`, `r_j = p_j - p_k` in its own (rotated) frame.

    distance agent:  u = kappa (|r_i|^2 - d^2) r_i
    triangle agent:  u = kappa [ (|r_i|^2 - d_ki^2) r_i + (|r_j|^2 - d_kj^2) r_j
                                 - K/2 (Z - Z*) J (r_j - r_i) ],  Z = 1/2 r_i x r_j

The same functions serve one agent (shape (2,)) and whole batches (shape (..., 2)).
`LayeredLaw` gathers every agent of a formation into a few numpy arrays so the
offline simulator evaluates all agents of all samples at once; `LayeredLaw.batch`
gives the simulator's fast kernel, the same law on a layout chosen for speed:
`BatchLaw` (numpy), or `CompiledBatchLaw` (numba) for formations of
`COMPILED_FROM_AGENTS` or more (see their docstrings).
"""

from __future__ import annotations

import numpy as np

from swarm.formation.graph import Formation


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def perp(v: np.ndarray) -> np.ndarray:
    """J v with J = [[0, -1], [1, 0]] (rotation by +90 degrees)."""
    return np.stack([-v[..., 1], v[..., 0]], axis=-1)


def distance_law(r_i: np.ndarray, d: float | np.ndarray, kappa: float = 1.0) -> np.ndarray:
    """-kappa dV/dp_j for V = 1/4 (|p_i - p_j|^2 - d^2)^2, from r_i = p_i - p_j."""
    err = np.sum(r_i * r_i, axis=-1) - np.square(d)
    return kappa * err[..., None] * r_i


def triangle_law(
    r_i: np.ndarray,
    r_j: np.ndarray,
    d_ki: float | np.ndarray,
    d_kj: float | np.ndarray,
    area: float | np.ndarray,
    K: float | np.ndarray,
    kappa: float = 1.0,
) -> np.ndarray:
    """-kappa dV/dp_k for agent k of triangle (i, j, k), from r_i, r_j in k's frame."""
    e_i = np.sum(r_i * r_i, axis=-1) - np.square(d_ki)
    e_j = np.sum(r_j * r_j, axis=-1) - np.square(d_kj)
    z_err = 0.5 * cross(r_i, r_j) - area
    u = (
        e_i[..., None] * r_i
        + e_j[..., None] * r_j
        - (0.5 * np.asarray(K) * z_err)[..., None] * perp(r_j - r_i)
    )
    return kappa * u


def saturate(u: np.ndarray, v_max: float | None) -> np.ndarray:
    """Scale each velocity down to at most v_max, keeping its direction."""
    if v_max is None:
        return u
    speed = np.sqrt(np.sum(u * u, axis=-1, keepdims=True))
    scale = np.minimum(1.0, v_max / np.maximum(speed, 1e-300))
    return u * scale


def distance_potential(p_i, p_j, d):
    return 0.25 * (np.sum(np.square(np.asarray(p_i) - np.asarray(p_j)), axis=-1) - d * d) ** 2


def triangle_potential(p_i, p_j, p_k, d_ij, d_jk, d_ki, area, K):
    """V_(i,j,k) of the paper, eq. (5)."""
    p_i, p_j, p_k = (np.asarray(p) for p in (p_i, p_j, p_k))
    v = (
        distance_potential(p_i, p_j, d_ij)
        + distance_potential(p_j, p_k, d_jk)
        + distance_potential(p_k, p_i, d_ki)
    )
    z = 0.5 * cross(p_j - p_i, p_k - p_i)
    return v + 0.5 * K * (z - area) ** 2


FROM_CONFIG = object()  # sentinel: take v_max from the config (None means "no saturation")
# From this many agents `LayeredLaw.batch` compiles its kernel (docs/paper.md, "The law kernel").
COMPILED_FROM_AGENTS = 100


class LayeredLaw:
    """Every agent's law at once, over positions of shape (..., n, 2) in one frame.

    `law` is a `formation.laws.Law` (default: the config's `law:`). Every law keeps the
    layers: each agent steers by its parents only.
    """

    def __init__(
        self,
        formation: Formation,
        K: float | None = None,
        kappa: float | None = None,
        v_max: float | None | object = FROM_CONFIG,
        law=None,
    ):
        from swarm.formation.laws import law_by_name  # formation.laws builds on this module

        config = formation.config
        self.n = formation.n
        self.law = law_by_name(config.law) if law is None else law
        self.K = config.K if K is None else K
        # the area gain of the fast kernels; None: the law runs through its own functions
        self.kernel_K = None if self.law.layered_K is None else self.law.layered_K(self.K)
        self.kappa = config.kappa if kappa is None else kappa
        self.v_max = config.v_max if v_max is FROM_CONFIG else v_max
        roles = formation.roles.values()
        self.leader_k = np.array([r.agent - 1 for r in roles if r.kind == "leader"], dtype=np.int64)
        dist = [r for r in roles if r.kind == "distance"]
        tri = [r for r in roles if r.kind == "triangle"]
        self.dist_k = np.array([r.agent - 1 for r in dist], dtype=np.int64)
        self.dist_i = np.array([r.parents[0] - 1 for r in dist], dtype=np.int64)
        self.dist_d = np.array([r.distances[0] for r in dist])
        self.tri_k = np.array([r.agent - 1 for r in tri], dtype=np.int64)
        self.tri_i = np.array([r.parents[0] - 1 for r in tri], dtype=np.int64)
        self.tri_j = np.array([r.parents[1] - 1 for r in tri], dtype=np.int64)
        self.tri_dki = np.array([r.distances[0] for r in tri])
        self.tri_dkj = np.array([r.distances[1] for r in tri])
        self.tri_area = np.array([r.area for r in tri])

    def __call__(self, p: np.ndarray) -> np.ndarray:
        """Velocities u of shape (..., n, 2); the leader's is zero."""
        u = np.zeros_like(p)
        p_k = p[..., self.tri_k, :]
        u[..., self.tri_k, :] = self.law.triangle(
            p[..., self.tri_i, :] - p_k,
            p[..., self.tri_j, :] - p_k,
            self.tri_dki,
            self.tri_dkj,
            self.tri_area,
            self.K,
            self.kappa,
        )
        u[..., self.dist_k, :] = self.law.distance(
            p[..., self.dist_i, :] - p[..., self.dist_k, :], self.dist_d, self.kappa
        )
        return saturate(u, self.v_max)

    # --- the simulator's layout: (2, n, B), rows grouped by role ----------------------

    @property
    def order(self) -> np.ndarray:
        """Agent index (id - 1) of each row of the simulator's layout: the leader, the
        distance agent, then the triangle agents (each kind is one slice of rows)."""
        return np.concatenate([self.leader_k, self.dist_k, self.tri_k])

    def to_rows(self, p: np.ndarray) -> np.ndarray:
        """(B, n, 2) positions -> contiguous (2, n, B) state in row order."""
        return np.ascontiguousarray(np.transpose(p[:, self.order, :], (2, 1, 0)))

    def from_rows(self, x: np.ndarray) -> np.ndarray:
        """(2, n, B) state in row order -> (B, n, 2) positions in id order."""
        p = np.empty((x.shape[2], self.n, 2))
        p[:, self.order, :] = np.transpose(x, (2, 1, 0))
        return p

    def batch(
        self, samples: int, compiled: bool | None = None
    ) -> BatchLaw | CompiledBatchLaw | OwnFunctionsBatchLaw:
        """The simulator's kernel for `samples` samples: compiled (numba) for formations of
        `COMPILED_FROM_AGENTS` or more, numpy below (`compiled` overrides the choice); for
        a law outside the layered family, its own functions (`OwnFunctionsBatchLaw`)."""
        if self.kernel_K is None:
            return OwnFunctionsBatchLaw(self)
        if compiled is None:
            compiled = self.n >= COMPILED_FROM_AGENTS
        return CompiledBatchLaw(self, samples) if compiled else BatchLaw(self, samples)


class BatchLaw:
    """The layered law for B samples at once, on a (2, n, B) state in row order.

    Speed is the point of this class (the offline simulator spends its time here):
    - coordinates are separate planes and samples the fastest axis, so every
      operation runs over long contiguous rows and parent look-ups copy whole rows;
    - rows are ordered leader, distance agent, triangle agents (`LayeredLaw.order`),
      so each kind of agent is one slice of rows and no scatter is needed;
    - all temporaries are allocated once and every step writes into them (`out=`);
    - per-agent constants are scalars when all equal (equilateral targets), else
      full-size arrays: broadcasting a (m, 1) column along the sample axis is slower.
    Same results as `LayeredLaw.__call__` (tests compare them).
    """

    def __init__(self, law: LayeredLaw, samples: int):
        self.n, self.samples = law.n, samples
        row = np.empty(law.n, dtype=np.int64)
        row[law.order] = np.arange(law.n)
        m = len(law.tri_k)
        self.parents = np.stack([row[law.tri_i], row[law.tri_j]])  # (2, m) rows of parents i, j
        self.dist_parent = int(row[law.dist_i[0]])
        self.dist_d2 = float(law.dist_d[0]) ** 2
        shape = (m, samples)
        d2 = np.stack([law.tri_dki**2, law.tri_dkj**2])  # (2, m)
        self.tri_d2 = _scalar_or_full(d2, (2, *shape))
        self.half_k = 0.5 * float(law.kernel_K)
        self.k_area = _scalar_or_full(self.half_k * law.tri_area, shape)
        self.kappa = float(law.kappa)
        self.v_max = None if law.v_max is None else float(law.v_max)
        self._r = np.empty((2, 2, *shape))  # coordinate, parent (i, j), agent, sample
        self._rr = np.empty((2, 2, *shape))
        self._e = np.empty((2, *shape))  # parent, agent, sample
        self._w = np.empty((2, *shape))  # coordinate, agent, sample
        self._c = np.empty(shape)
        self._t = np.empty(shape)
        self._speed = np.empty((law.n, samples))

    def __call__(self, x: np.ndarray, out: np.ndarray) -> np.ndarray:
        """Write the velocities for state `x` (2, n, B) into `out` (same shape)."""
        r, rr, e, w, c, t = self._r, self._rr, self._e, self._w, self._c, self._t
        # r[:, 0] = r_i and r[:, 1] = r_j, both coordinates; mode="clip" skips take's
        # output buffering (the indices are valid by construction)
        np.take(x, self.parents, axis=1, out=r, mode="clip")
        np.subtract(r, x[:, None, 2:], out=r)
        np.multiply(r, r, out=rr)
        np.add(rr[0], rr[1], out=e)
        np.subtract(e, self.tri_d2, out=e)  # e_p = |r_p|^2 - d_kp^2
        np.multiply(r[0, 0], r[1, 1], out=c)
        np.multiply(r[1, 0], r[0, 1], out=t)
        np.subtract(c, t, out=c)  # r_i x r_j = 2 Z
        np.multiply(c, 0.5 * self.half_k, out=c)
        np.subtract(c, self.k_area, out=c)  # c = K/2 (Z - Z*)
        # u = e_i r_i + e_j r_j - c J w,  w = r_j - r_i,  -J (w_x, w_y) = (w_y, -w_x)
        u = out[:, 2:]
        np.multiply(r, e, out=rr)
        np.add(rr[:, 0], rr[:, 1], out=u)
        np.subtract(r[:, 1], r[:, 0], out=w)
        np.multiply(w, c, out=w)
        np.add(u[0], w[1], out=u[0])
        np.subtract(u[1], w[0], out=u[1])

        out[:, 0] = 0.0  # the leader
        d = out[:, 1]  # the distance agent: u = (|r|^2 - d^2) r
        np.subtract(x[:, self.dist_parent], x[:, 1], out=d)
        err = d[0] * d[0] + d[1] * d[1] - self.dist_d2
        np.multiply(d, err, out=d)

        if self.kappa != 1.0:
            np.multiply(out, self.kappa, out=out)
        if self.v_max is not None:
            speed = self._speed
            np.hypot(out[0], out[1], out=speed)
            np.maximum(speed, self.v_max, out=speed)
            np.divide(self.v_max, speed, out=speed)  # min(1, v_max / |u|)
            np.multiply(out, speed, out=out)
        return out


class OwnFunctionsBatchLaw:
    """A law outside the layered family (a user's) on the simulator's (2, n, B) layout,
    through `LayeredLaw.__call__` and so the law's own vectorised functions."""

    def __init__(self, law: LayeredLaw):
        self.law = law

    def __call__(self, x: np.ndarray, out: np.ndarray) -> np.ndarray:
        """Write the velocities for state `x` (2, n, B) into `out` (same shape)."""
        out[...] = self.law.to_rows(self.law(self.law.from_rows(x)))
        return out


def _scalar_or_full(values: np.ndarray, shape: tuple[int, ...]):
    """A float if every entry is equal, else `values` broadcast over the sample axis."""
    flat = values.ravel()
    if flat.size == 0 or np.all(flat == flat[0]):
        return float(flat[0]) if flat.size else 0.0
    return np.ascontiguousarray(np.broadcast_to(values[..., None], shape))


class CompiledBatchLaw:
    """`BatchLaw` as one compiled pass (`formation.kernel.velocities`, numba):
    - coordinates are separate planes and samples the fastest axis, so the inner
      loop runs along contiguous rows;
    - rows are ordered leader, distance agent, triangle agents (`LayeredLaw.order`),
      so each kind of agent is one range of rows and no scatter is needed.
    Same results as `LayeredLaw.__call__` (tests compare them). Several times faster per
    evaluation than `BatchLaw` on a large lattice, but the first one in a process pays
    for importing numba and loading the cached kernel, which pays off only on large
    formations.
    """

    def __init__(self, law: LayeredLaw, samples: int):
        from swarm.formation.kernel import (  # numba: loaded only where the simulator runs
            rk4_one,
            velocities,
            velocities_one,
        )

        self._velocities, self._velocities_one, self._rk4_one = velocities, velocities_one, rk4_one
        self.n, self.samples = law.n, samples
        row = np.empty(law.n, dtype=np.int64)
        row[law.order] = np.arange(law.n)
        self.parent_i = np.ascontiguousarray(row[law.tri_i])
        self.parent_j = np.ascontiguousarray(row[law.tri_j])
        self.dist_parent = int(row[law.dist_i[0]])
        self.dist_d2 = float(law.dist_d[0]) ** 2
        self.d2_i = np.ascontiguousarray(law.tri_dki**2, dtype=float)
        self.d2_j = np.ascontiguousarray(law.tri_dkj**2, dtype=float)
        self.half_k = 0.5 * float(law.kernel_K)
        self.k_area = np.ascontiguousarray(self.half_k * law.tri_area, dtype=float)
        self.kappa = float(law.kappa)
        self.v_max = np.inf if law.v_max is None else float(law.v_max)
        # packed for the kernel (formation/kernel.py says why)
        self._parents = np.ascontiguousarray(np.stack([self.parent_i, self.parent_j]), np.int64)
        self._constants = np.ascontiguousarray(np.stack([self.d2_i, self.d2_j, self.k_area]))
        self._scalars = np.array([self.half_k, self.dist_d2, self.kappa, self.v_max])

    def __call__(self, x: np.ndarray, out: np.ndarray) -> np.ndarray:
        """Write the velocities for state `x` (2, n, B) into `out` (same shape)."""
        kernel = self._velocities
        if x.shape[2] == 1 and x.flags.c_contiguous and out.flags.c_contiguous:
            kernel = self._velocities_one  # one formation in plain rows (formation/kernel.py)
        kernel(x, self._parents, self._constants, self._scalars, self.dist_parent, out)
        return out

    def rk4_step(self, shape):
        """A classic RK4 step `step(x, h)` (x updated in place) for one formation in plain
        rows, the whole step in one compiled call (`formation.kernel.rk4_one`), or None
        where the shape is not one C-contiguous formation."""
        if shape != (2, self.n, 1):
            return None
        work = np.empty((5, *shape))
        fused, args = self._rk4_one, (self._parents, self._constants, self._scalars)
        dist_parent = self.dist_parent

        def step(x: np.ndarray, h: float) -> None:
            if not x.flags.c_contiguous:
                raise ValueError("rk4_step: x must be C-contiguous")
            fused(x, *args, dist_parent, h, work)

        return step


class MeasuredBatchLaw:
    """The layered law of many agents at once, each from its own measurement.

    `BatchLaw` runs from world positions; a host of agents has none, only each agent's
    `r_i`, `r_j` in its own frame. This evaluates `roles`' laws over those, as flat
    arrays (one entry per agent that acts this pass), in one numpy pass. It repeats
    `agent/law.py`'s plain-float formulas operation for operation, in the same order:
    every numpy ufunc used here rounds each element as the scalar operation does, so a
    hosted agent's command equals a lone agent's bit for bit (tests/test_host_batch.py).
    The speed limit keeps its scalar `math.hypot` for the few commands near `v_max`
    (numpy's `hypot` may differ from it in the last bit).
    """

    def __init__(self, roles, K: float, kappa: float, v_max: float | None):
        # per role slot: 0 leader, 1 distance, 2 triangle; squared distances; target area
        self.kind = np.array([{"leader": 0, "distance": 1}.get(r.kind, 2) for r in roles])
        self.d2_i = np.array([r.distances[0] ** 2 if r.distances else 0.0 for r in roles])
        self.d2_j = np.array([r.distances[1] ** 2 if len(r.distances) > 1 else 0.0 for r in roles])
        self.area = np.array([r.area for r in roles], dtype=float)
        self.half_k = 0.5 * K
        self.kappa = float(kappa)
        self.v_max = v_max

    def __call__(self, slots, ix, iy, jx, jy) -> tuple[list[float], list[float]]:
        """Commands (ux, uy lists) of the agents in role slots `slots`, from their parents'
        relative positions (`jx`, `jy`: anything, 0.0, for a distance agent or leader)."""
        slots = np.asarray(slots, dtype=np.int64)
        ix, iy, jx, jy = (np.asarray(v, dtype=float) for v in (ix, iy, jx, jy))
        kind = self.kind[slots]
        e_i = ix * ix + iy * iy - self.d2_i[slots]
        e_j = jx * jx + jy * jy - self.d2_j[slots]
        z = self.half_k * (0.5 * (ix * jy - iy * jx) - self.area[slots])
        wx, wy = jx - ix, jy - iy
        ux = self.kappa * (e_i * ix + e_j * jx + z * wy)
        uy = self.kappa * (e_i * iy + e_j * jy - z * wx)
        distance = kind == 1
        if distance.any():  # u = kappa e r_i, as (kappa e) r_i
            k_e = self.kappa * e_i[distance]
            ux[distance] = k_e * ix[distance]
            uy[distance] = k_e * iy[distance]
        leader = kind == 0
        ux[leader] = 0.0
        uy[leader] = 0.0
        xs, ys = ux.tolist(), uy.tolist()
        if self.v_max is not None:
            import math

            v_max = self.v_max
            with np.errstate(invalid="ignore", over="ignore"):
                near = np.flatnonzero(~(np.hypot(ux, uy) <= v_max * (1 - 1e-9)))
            for at in near.tolist():  # the scalar rule of agent/law.py, `_saturate`
                speed = math.hypot(xs[at], ys[at])
                if speed > v_max:
                    scale = v_max / speed
                    xs[at], ys[at] = xs[at] * scale, ys[at] * scale
        return xs, ys
