"""The offline simulator: the continuous-time layered flow `p' = u(p)` for a batch.

`simulate(formation, initial, t_end)` integrates B initial conditions (B, n, 2) at
once and reports, per sample, the final positions, whether the formation converged
(every edge within 1 % and every clique's sign right, `formation.metrics`), the
convergence time on a time grid, and the cliques flipped at the end.

The integrator is Dormand-Prince 5(4) (the classic "RK45": 7 stages, FSAL, local
extrapolation, embedded 4th-order error estimate, 4th-order dense output), with an
error-controlled step size *per sample*:

- The quartic potentials make velocities grow with the cube of the distance, so a
  start 5 d away moves about 100 times faster than one near the target, and the
  fast transient needs steps ~100 times shorter. One shared step for the whole
  batch would make every sample pay for the worst one; here each sample has its
  own `t` and `h`, accepts or rejects its own step, and all samples still advance
  together in one vectorised step (`h` is just an array along the sample axis).
- The error norm of a sample is the *max* over all its agents and coordinates of
  |error| / (atol + rtol |x|), not an RMS: in a 1,000-agent lattice the one fast
  agent must meet the tolerance, not the average that 999 idle agents would dilute.
- An explicit method is enough: the flow is not stiff in the region it visits
  (the Jacobian near a formation scales with d^2 and K d^2), and the error control
  shrinks the step automatically wherever the quartic terms are large, so nothing
  blows up and the accuracy holds (tests compare against a closed-form solution
  and a tight-tolerance reference from 5 d and 10 d away).
- The step controller is Hairer's PI controller (beta = 0.04), with the standard
  safety factor 0.9 and step ratios clipped to [0.2, 10] (no growth after a rejection).
- Convergence is checked on a time grid (`times`), with states in between steps
  taken from the dense output, so the grid does not constrain the step size.
  With a speed limit `v_max` the law has kinks (where saturation starts or stops)
  that spoil the interpolation, so then steps end exactly on the grid times instead.

numpy; the law itself (the config's `law:`, formation/laws.py) is `LayeredLaw.batch`
(numpy, or compiled by numba for large formations).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from swarm.formation.errors import SimulationError
from swarm.formation.graph import Formation
from swarm.formation.law import FROM_CONFIG, LayeredLaw
from swarm.formation.metrics import EDGE_TOL, edge_errors, flipped, is_converged

# Dormand & Prince (1980) coefficients.
_C = np.array([0.0, 1 / 5, 3 / 10, 4 / 5, 8 / 9, 1.0, 1.0])
_A = [
    [],
    [1 / 5],
    [3 / 40, 9 / 40],
    [44 / 45, -56 / 15, 32 / 9],
    [19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729],
    [9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656],
    [35 / 384, 0.0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84],  # = b (5th order), FSAL
]
# b - b_hat: the difference of the 5th- and 4th-order solutions, per stage.
_E = np.array([71 / 57600, 0.0, -71 / 16695, 71 / 1920, -17253 / 339200, 22 / 525, -1 / 40])
# Dense output: y(t + theta h) = y + h sum_j k_j sum_m P[j, m] theta^(m+1)  (Hairer's
# continuous extension of order 4, in the form scipy's RK45 uses).
_P = np.array([
    [1, -8048581381 / 2820520608, 8663915743 / 2820520608, -12715105075 / 11282082432],
    [0, 0, 0, 0],
    [0, 131558114200 / 32700410799, -68118460800 / 10900136933, 87487479700 / 32700410799],
    [0, -1754552775 / 470086768, 14199869525 / 1410260304, -10690763975 / 1880347072],
    [0, 127303824393 / 49829197408, -318862633887 / 49829197408, 701980252875 / 199316789632],
    [0, -282668133 / 205662961, 2019193451 / 616988883, -1453857185 / 822651844],
    [0, 40617522 / 29380423, -110615467 / 29380423, 69997945 / 29380423],
])  # fmt: skip

SAFETY, FAC_MIN, FAC_MAX, BETA = 0.9, 0.2, 10.0, 0.04
DEFAULT_GRID = 501


@dataclass
class SimulationResult:
    """What `simulate` found, per sample (index b of the initial batch)."""

    times: np.ndarray  # (T,) the grid on which convergence was checked
    final_positions: np.ndarray  # (B, n, 2) at t_end
    converged: np.ndarray  # (B,) bool: converged at t_end
    convergence_time: (
        np.ndarray
    )  # (B,) first grid time after which it stays converged; NaN if never
    flipped_triangles: list[list[tuple[int, int, int]]]  # per sample, cliques flipped at t_end
    max_edge_error: np.ndarray  # (B,) largest relative edge error at t_end
    steps: np.ndarray  # (B,) accepted steps
    rejected: np.ndarray  # (B,) rejected steps
    trajectory: np.ndarray | None = None  # (T, B, n, 2) on the grid, if asked for

    @property
    def samples(self) -> int:
        return len(self.converged)


def simulate(
    formation: Formation,
    initial: np.ndarray,
    t_end: float,
    *,
    times: np.ndarray | None = None,
    record: bool = False,
    K: float | None = None,
    kappa: float | None = None,
    v_max: float | None | object = FROM_CONFIG,
    rtol: float = 1e-7,
    atol: float | None = None,
    tol: float = EDGE_TOL,
    max_steps: int = 200_000,
    law=None,
) -> SimulationResult:
    """Integrate the layered flow from `initial` (B, n, 2) or (n, 2) to `t_end`.

    - `times`: the grid for convergence checks and recording, increasing from 0 to
      t_end (default: 501 evenly spaced points);
    - `record`: keep the state at every grid time in `trajectory`;
    - `K`, `kappa`, `v_max`: override the config's gains;
    - `law`: a `formation.laws.Law` to use instead of the config's `law:`;
    - `rtol`, `atol`: the error tolerances (atol defaults to 1e-9 d);
    - `tol`: the relative edge tolerance of "converged" (1 %);
    - `max_steps`: a guard on the number of batch steps; past it, SimulationError.
    """
    p0 = np.asarray(initial, dtype=float)
    if p0.ndim == 2:
        p0 = p0[None]
    if p0.ndim != 3 or p0.shape[1:] != (formation.n, 2) or p0.shape[0] == 0:
        raise ValueError(
            f"initial positions must have shape (B >= 1, {formation.n}, 2), got {p0.shape}"
        )
    if not np.all(np.isfinite(p0)):
        raise ValueError("initial positions must be finite")
    if not (np.isfinite(t_end) and t_end > 0):
        raise ValueError(f"t_end must be a positive number of seconds, got {t_end}")
    grid = _grid(times, t_end)
    layered = LayeredLaw(formation, K=K, kappa=kappa, v_max=v_max, law=law)
    if atol is None:
        atol = 1e-9 * formation.config.d
    run = _Run(formation, layered, p0, grid, record, rtol, atol, tol)
    run.integrate(max_steps)
    return run.result()


def _grid(times, t_end: float) -> np.ndarray:
    if times is None:
        return np.linspace(0.0, t_end, DEFAULT_GRID)
    grid = np.asarray(times, dtype=float)
    if (
        grid.ndim != 1
        or len(grid) < 2
        or grid[0] != 0.0
        or not np.isclose(grid[-1], t_end, rtol=1e-12, atol=0)
    ):
        raise ValueError("times must be a 1-d grid from 0 to t_end")
    if np.any(np.diff(grid) <= 0):
        raise ValueError("times must be strictly increasing")
    grid = grid.copy()
    grid[-1] = t_end
    return grid


class _LeaderMotion:
    """The root's velocity on a `leader:` trajectory, for every sample at its own time: a
    constant velocity, a circle through each sample's own start, or straight legs from each
    sample's own start (formation/leader.py)."""

    def __init__(self, leader, start_points: np.ndarray):
        self.start = float(leader.start)
        self.end = np.inf if leader.duration is None else self.start + leader.duration
        self.v = None if leader.velocity is None else np.array(leader.velocity, dtype=float)
        self.legs = None
        if leader.waypoints is not None:
            self._legs(leader, start_points)
        if leader.circle is not None:
            centre = np.array(leader.circle.centre, dtype=float)
            offset = start_points - centre
            radius = np.hypot(offset[:, 0], offset[:, 1])
            if (radius == 0).any():
                raise ValueError("leader.circle.centre: a sample's leader starts on it")
            self.speed = float(leader.circle.speed)
            self.omega = self.speed / radius
            self.angle0 = np.arctan2(offset[:, 1], offset[:, 0])

    @classmethod
    def of(cls, formation, p0: np.ndarray):
        leader = getattr(formation.config, "leader", None)
        if leader is None:
            return None
        root = next(a for a, role in formation.roles.items() if role.kind == "leader")
        return cls(leader, p0[:, formation.ids.index(root)])

    def _legs(self, leader, start_points: np.ndarray) -> None:
        """Each sample's legs as the bridge's `Trajectory` times them (its first leg starts
        at the sample's own start): on leg k, from `begin` to `end`, the root moves at
        (there - here) / (end - begin), so that its position is the trajectory's."""
        from swarm.formation.leader import Trajectory

        legs = [Trajectory(leader, start).legs for start in start_points]
        self.begin = np.array([[leg[0] for leg in own] for own in legs])  # (B, legs)
        self.stop = np.array([[leg[1] for leg in own] for own in legs])
        span = self.stop - self.begin
        steps = np.array([[np.subtract(leg[3], leg[2]) for leg in own] for own in legs])
        self.legs = np.divide(  # (B, legs, 2); a leg of length 0 takes no time and has none
            steps, span[..., None], out=np.zeros_like(steps), where=span[..., None] > 0
        )
        self.end = self.stop[:, -1]

    def velocity(self, t: np.ndarray, samples: np.ndarray) -> np.ndarray:
        """(2, live) velocity of the root of each live sample at its time `t`."""
        if self.legs is not None:
            on = (self.begin[samples] <= t[:, None]) & (t[:, None] < self.stop[samples])
            return np.einsum("bl,blc->cb", on, self.legs[samples])
        moving = (t >= self.start) & (t < self.end)
        if self.v is not None:
            return self.v[:, None] * moving
        angle = self.angle0[samples] + self.omega[samples] * (np.minimum(t, self.end) - self.start)
        return self.speed * np.stack([-np.sin(angle), np.cos(angle)]) * moving


class _Run:
    """The state of one batch integration. Working arrays hold only the samples
    still running (`live` maps their columns to sample indices); finished ones are
    dropped every so often."""

    def __init__(self, formation, law, p0, grid, record, rtol, atol, tol):
        self.formation, self.law, self.grid = formation, law, grid
        self.rtol, self.atol, self.tol = rtol, atol, tol
        # With v_max the law is only Lipschitz where saturation switches, and the dense
        # output between step ends loses its order there (errors ~1e-4 d were seen);
        # the step ends stay error-controlled, so then every grid time is a step end.
        self.land_on_grid = law.v_max is not None
        self.t_end = float(grid[-1])
        B, n = p0.shape[0], formation.n
        self.B = B
        self.final = np.empty((B, n, 2))
        self.last_fail = np.full(B, -1)  # last grid index at which the sample was not converged
        self.steps = np.zeros(B, dtype=np.int64)
        self.rejected = np.zeros(B, dtype=np.int64)
        self.trajectory = np.empty((len(grid), B, n, 2)) if record else None

        self.live = np.arange(B)
        self.x = law.to_rows(p0)  # (2, n, B)
        # a moving leader (formation/leader.py): its row 0 follows the trajectory's velocity
        self.leader = _LeaderMotion.of(formation, p0)
        if self.leader is not None:
            self.land_on_grid = True  # its velocity jumps at the start and the stop
        self._allocate(B)
        self.t = np.zeros(B)
        self._rhs(self.x, self.k[0], self.t)
        self.next_grid = np.ones(B, dtype=np.int64)  # grid[0] = 0 is checked right here
        self._observe(np.zeros(B, dtype=np.int64), np.arange(B), p0)
        self.h = np.minimum(self._initial_step(), self.t_end)
        self.fac_old = np.full(B, 1e-4)

    def _allocate(self, live: int) -> None:
        shape = (2, self.formation.n, live)
        self.f = self.law.batch(live)
        self.k = np.empty((7, *shape))
        self.y = np.empty(shape)
        self.x_new = np.empty(shape)
        self.acc = np.empty(shape)

    # --- the step -----------------------------------------------------------------

    def _scale(self, *states: np.ndarray) -> np.ndarray:
        magnitude = np.abs(states[0])
        for state in states[1:]:
            np.maximum(magnitude, np.abs(state), out=magnitude)
        return self.atol + self.rtol * magnitude

    @staticmethod
    def _norm(values: np.ndarray) -> np.ndarray:
        """Per-sample max norm over coordinates and agents, (2, n, B) -> (B,)."""
        return np.abs(values).max(axis=(0, 1))

    def _initial_step(self) -> np.ndarray:
        """Hairer, Norsett & Wanner's starting step, per sample (with the max norm)."""
        x, f0 = self.x, self.k[0]
        scale = self._scale(x)
        d0, d1 = self._norm(x / scale), self._norm(f0 / scale)
        h0 = np.where((d0 < 1e-5) | (d1 < 1e-5), 1e-6, 0.01 * d0 / np.maximum(d1, 1e-300))
        f1 = np.empty_like(x)
        self._rhs(x + h0 * f0, f1, self.t + h0)
        d2 = self._norm((f1 - f0) / scale) / h0
        big = np.maximum(d1, d2)
        h1 = np.where(
            big <= 1e-15, np.maximum(1e-6, h0 * 1e-3), (0.01 / np.maximum(big, 1e-300)) ** 0.2
        )
        return np.minimum(100 * h0, h1)

    def _rhs(self, x: np.ndarray, out: np.ndarray, t: np.ndarray) -> None:
        """out = p'(x) at each live sample's time t: the law, and the leader's motion."""
        self.f(x, out)
        if self.leader is not None:
            out[:, 0, :] = self.leader.velocity(t, self.live)

    def _stage_input(self, s: int, h: np.ndarray, out: np.ndarray) -> np.ndarray:
        """out = x + h * sum_j A[s][j] k_j."""
        acc = self.acc
        np.multiply(self.k[0], _A[s][0], out=acc)
        for j in range(1, s):
            if _A[s][j] != 0.0:
                np.multiply(self.k[j], _A[s][j], out=out)
                np.add(acc, out, out=acc)
        np.multiply(acc, h, out=acc)
        return np.add(self.x, acc, out=out)

    def integrate(self, max_steps: int) -> None:
        for _ in range(max_steps):
            if len(self.live) == 0:
                return
            self._step()
        if len(self.live) == 0:
            return
        running = self.live[self.t < self.t_end]
        raise SimulationError(
            f"simulate: {len(running)} sample(s) not at t_end = {self.t_end:g} s after {max_steps} steps "
            f"(sample {running[0]} at t = {self.t[self.live == running[0]][0]:.4g} s); "
            "shorten t_end or loosen rtol"
        )

    def _step(self) -> None:
        running = self.t < self.t_end  # finished samples idle (h = 0) until they are retired
        if self.land_on_grid:
            stop = self.grid[np.minimum(self.next_grid, len(self.grid) - 1)]
        else:
            stop = self.t_end
        remaining = stop - self.t
        last = self.h >= remaining * (1 - 1e-12)  # this step ends exactly at `stop`
        h = np.where(last, remaining, self.h)
        k, y = self.k, self.y
        for s in range(1, 6):
            self._rhs(self._stage_input(s, h, y), k[s], self.t + _C[s] * h)
        x_new = self._stage_input(6, h, self.x_new)
        self._rhs(x_new, k[6], self.t + h)

        np.multiply(k[0], _E[0], out=self.acc)
        for j in range(2, 7):
            np.multiply(k[j], _E[j], out=y)
            np.add(self.acc, y, out=self.acc)
        np.multiply(self.acc, h, out=self.acc)
        error = self._norm(self.acc / self._scale(self.x, x_new))
        error = np.where(np.isfinite(error), error, np.inf)
        accepted = error <= 1.0

        t_new = np.where(last, stop, self.t + h)
        self._output(accepted, h, t_new, x_new)

        mask = accepted[None, None, :]
        np.copyto(self.x, x_new, where=mask)
        np.copyto(k[0], k[6], where=mask)
        self.t = np.where(accepted, t_new, self.t)
        self.steps[self.live] += accepted & running
        self.rejected[self.live] += ~accepted
        if np.any(~accepted & (h <= 1e-14 * np.maximum(1.0, self.t))):
            bad = self.live[~accepted & (h <= 1e-14 * np.maximum(1.0, self.t))][0]
            raise SimulationError(
                f"simulate: step size underflow for sample {bad} (non-finite state?)"
            )

        # PI step-size control (Hairer's DOPRI5), per sample.
        safe_error = np.maximum(error, 1e-10)
        factor = np.where(
            np.isfinite(error),
            SAFETY / (safe_error ** (0.2 - 0.75 * BETA) * self.fac_old**-BETA),
            FAC_MIN,
        )
        factor = np.clip(factor, FAC_MIN, np.where(accepted, FAC_MAX, 1.0))
        # a step shortened to land on `stop` does not shrink the next one
        self.h = np.where(last & accepted, np.maximum(self.h, h * factor), h * factor)
        self.fac_old = np.where(accepted, np.maximum(error, 1e-4), self.fac_old)

        done = self.t >= self.t_end
        if done.any() and (done.all() or done.sum() >= max(1, len(self.live) // 8)):
            self._retire(done)

    # --- grid output --------------------------------------------------------------

    def _output(self, accepted, h, t_new, x_new) -> None:
        """Dense output at every grid time in (t, t_new] of each accepted step."""
        upto = np.searchsorted(self.grid, t_new, side="right")
        count = np.where(accepted, upto - self.next_grid, 0)
        total = int(count.sum())
        if total:
            # one (column, grid index) pair per output, evaluated together in chunks
            col = np.repeat(np.arange(len(count)), count)
            g = self.next_grid[col] + np.arange(total) - np.repeat(np.cumsum(count) - count, count)
            chunk = max(1, 4_000_000 // (14 * self.formation.n))
            for lo in range(0, total, chunk):
                c, gg = col[lo : lo + chunk], g[lo : lo + chunk]
                theta = np.clip((self.grid[gg] - self.t[c]) / h[c], 0.0, 1.0)
                weights = _P @ np.power.outer(theta, np.arange(1, 5)).T  # (7, pairs)
                state = self.x[..., c] + h[c] * np.einsum("jp,jcnp->cnp", weights, self.k[..., c])
                exact = self.grid[gg] == t_new[c]  # a step's end: take the step's own result
                state[..., exact] = x_new[..., c[exact]]
                self._observe(gg, self.live[c], self.law.from_rows(state))
        self.next_grid = np.where(accepted, upto, self.next_grid)

    def _observe(self, g: np.ndarray, samples: np.ndarray, p: np.ndarray) -> None:
        ok = is_converged(self.formation, p, self.tol)
        np.maximum.at(self.last_fail, samples[~ok], g[~ok])  # a sample may appear several times
        if self.trajectory is not None:
            self.trajectory[g, samples] = p

    def _retire(self, done: np.ndarray) -> None:
        self.final[self.live[done]] = self.law.from_rows(self.x[..., done])
        keep = ~done
        self.live = self.live[keep]
        x, k0 = self.x[..., keep], self.k[0][..., keep]
        self.t, self.h, self.fac_old, self.next_grid = (
            a[keep] for a in (self.t, self.h, self.fac_old, self.next_grid)
        )
        self._allocate(len(self.live))
        self.x = np.ascontiguousarray(x)
        self.k[0] = k0

    # --- the answer ---------------------------------------------------------------

    def result(self) -> SimulationResult:
        final = self.final
        last = len(self.grid) - 1
        settled = np.where(
            self.last_fail >= last, np.nan, self.grid[np.minimum(self.last_fail + 1, last)]
        )
        flips = flipped(self.formation, final)
        cliques = self.formation.cliques
        return SimulationResult(
            times=self.grid,
            final_positions=final,
            converged=is_converged(self.formation, final, self.tol),
            convergence_time=settled,
            flipped_triangles=[[cliques[c] for c in np.flatnonzero(row)] for row in flips],
            max_edge_error=edge_errors(self.formation, final).max(axis=-1),
            steps=self.steps,
            rejected=self.rejected,
            trajectory=self.trajectory,
        )
