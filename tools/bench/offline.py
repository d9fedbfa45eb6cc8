"""Offline simulator speed: agent-steps per second of the vectorised law + integrator
step, against a straightforward per-agent Python loop on the same work, in the same run.

- "rk4" rows: fixed-step classic RK4 (4 law evaluations per step) driving the
  simulator's own law kernel (`LayeredLaw.batch`: compiled by numba for the
  1,000-agent lattice, numpy for the triangle), on one core (no BLAS, no threads). On
  one compiled formation the whole step is one compiled call (`rk4_one`); elsewhere
  the RK4 stage sums are numpy.
- "naive" rows: the same RK4 step, written as a plain Python loop over agents with
  float arithmetic, on the same formation and starts (fewer steps: it is slow).
- "simulate" rows: the real adaptive Dormand-Prince integration end to end (6 law
  evaluations per step, error control, rejected steps included), counted in
  accepted agent-steps, for reference.
The vectorised and naive loops are also checked to agree after a few steps. Each
rate is the best of 5 timing windows (the machine may be shared).
"""

from __future__ import annotations

import time

import numpy as np

LATTICE_N = 1000
LATTICE_BATCH = 8
TRIANGLE_SAMPLES = 4000
STEP = 1e-3
WINDOWS = 5  # timing windows per measurement; the best one counts


def run(seconds: float = 1.0) -> dict:
    return {"offline_agent_steps_per_s": measure(seconds=seconds)}


def measure(
    seconds: float = 1.0,
    lattice_n: int = LATTICE_N,
    lattice_batch: int = LATTICE_BATCH,
    triangle_samples: int = TRIANGLE_SAMPLES,
) -> dict:
    from swarm.formation.config import parse_config
    from swarm.formation.graph import Formation
    from swarm.formation.lattice import lattice_config

    lattice = Formation(parse_config(lattice_config(lattice_n, "hex")))
    triangle = Formation(
        parse_config({"name": "triangle", "d": 1.0, "K": 20.0, "triangles": [[1, 2, 3]]})
    )
    lattice_starts = _near_target(lattice, lattice_batch, seed=1)
    triangle_starts = triangle.initial_positions(triangle_samples, seed=2)

    lattice_one = _rk4_rate(lattice, lattice_starts[:1], seconds)
    lattice_many = _rk4_rate(lattice, lattice_starts, seconds)
    triangles = _rk4_rate(triangle, triangle_starts, seconds)
    naive_lattice = _naive_rate(lattice, lattice_starts[0], seconds)
    naive_triangles = _naive_rate(
        triangle, triangle_starts[: max(1, triangle_samples // 40)], seconds
    )
    agree = max(
        _disagreement(lattice, lattice_starts[0]), _disagreement(triangle, triangle_starts[:50])
    )

    return {
        "method": "fixed-step RK4 on the simulator's law kernel (LayeredLaw.batch: compiled from 100 agents, numpy below), one core",
        f"lattice_{lattice_n}": lattice_one,
        f"lattice_{lattice_n}_x{lattice_batch}": lattice_many,
        f"triangle_batch_{triangle_samples}": triangles,
        f"naive_lattice_{lattice_n}": naive_lattice,
        "naive_triangle_batch": naive_triangles,
        "ratio_lattice": lattice_one / naive_lattice,
        f"ratio_lattice_x{lattice_batch}": lattice_many / naive_lattice,
        "ratio_triangle_batch": triangles / naive_triangles,
        "naive_matches_vectorised": bool(agree < 1e-9),
        "max_difference_after_5_steps": agree,
        f"simulate_dopri5_lattice_{lattice_n}": _simulate_rate(lattice, lattice_starts[:1], 20.0),
        f"simulate_dopri5_triangle_batch_{triangle_samples}": _simulate_rate(
            triangle, triangle_starts, 10.0
        ),
        "target": 2e7,
    }


def _near_target(formation, samples: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return formation.target + rng.normal(
        scale=0.2 * formation.config.d, size=(samples, formation.n, 2)
    )


# --- vectorised -------------------------------------------------------------------


def rk4_stepper(kernel, shape):
    """Classic RK4 over a BatchLaw, all buffers allocated once: the compiled kernel's
    own one-call step where it has one (one formation, `CompiledBatchLaw.rk4_step`, equal
    to the numpy stages below bit for bit), else numpy stages around 4 kernel calls."""
    fused = getattr(kernel, "rk4_step", None)
    step = fused(shape) if fused is not None else None
    return step if step is not None else numpy_rk4_stepper(kernel, shape)


def numpy_rk4_stepper(kernel, shape):
    """Classic RK4 as numpy stage sums around 4 calls of `kernel`."""
    k1, k2, k3, k4, y = (np.empty(shape) for _ in range(5))

    def step(x: np.ndarray, h: float) -> None:
        kernel(x, k1)
        np.multiply(k1, 0.5 * h, out=y)
        np.add(y, x, out=y)
        kernel(y, k2)
        np.multiply(k2, 0.5 * h, out=y)
        np.add(y, x, out=y)
        kernel(y, k3)
        np.multiply(k3, h, out=y)
        np.add(y, x, out=y)
        kernel(y, k4)
        np.add(k2, k3, out=k2)
        np.multiply(k2, 2.0, out=k2)
        np.add(k2, k1, out=k2)
        np.add(k2, k4, out=k2)
        np.multiply(k2, h / 6, out=k2)
        np.add(x, k2, out=x)

    return step


def _rk4_rate(formation, p0: np.ndarray, seconds: float) -> float:
    from swarm.formation.law import LayeredLaw

    law = LayeredLaw(formation)
    x = law.to_rows(p0)
    step = rk4_stepper(law.batch(p0.shape[0]), x.shape)
    step(x, STEP)  # warm up

    def window() -> float:
        steps, start = 0, time.perf_counter()
        while True:
            for _ in range(10):
                step(x, STEP)
            steps += 10
            elapsed = time.perf_counter() - start
            if elapsed >= seconds / WINDOWS:
                return steps * formation.n * p0.shape[0] / elapsed

    rate = _best(window)
    if not np.all(np.isfinite(x)):
        raise RuntimeError("bench: the RK4 state became non-finite")
    return rate


def _best(window) -> float:
    """The best of several timing windows: the machine is shared, and a window that
    another process interrupted says nothing about this code."""
    return max(window() for _ in range(WINDOWS))


def _simulate_rate(formation, p0: np.ndarray, t_end: float) -> float:
    from swarm.formation.simulate import simulate

    _ = formation.cliques  # built once per formation; not part of the integration
    start = time.perf_counter()
    result = simulate(formation, p0, t_end, times=np.array([0.0, t_end]))
    elapsed = time.perf_counter() - start
    return float(result.steps.sum()) * formation.n / elapsed


# --- the straightforward loop -------------------------------------------------------


def _roles(formation):
    table = []
    for agent in formation.ids:
        role = formation.roles[agent]
        parents = tuple(p - 1 for p in role.parents)
        d2 = tuple(d * d for d in role.distances)
        table.append((role.kind, agent - 1, parents, d2, role.area))
    return table


def naive_velocity(positions, roles, K: float):
    """Every agent's law, one at a time, with Python floats."""
    out = []
    for kind, k, parents, d2, area in roles:
        xk, yk = positions[k]
        if kind == "leader":
            out.append((0.0, 0.0))
        elif kind == "distance":
            rx, ry = positions[parents[0]][0] - xk, positions[parents[0]][1] - yk
            e = rx * rx + ry * ry - d2[0]
            out.append((e * rx, e * ry))
        else:
            ix, iy = positions[parents[0]][0] - xk, positions[parents[0]][1] - yk
            jx, jy = positions[parents[1]][0] - xk, positions[parents[1]][1] - yk
            ei = ix * ix + iy * iy - d2[0]
            ej = jx * jx + jy * jy - d2[1]
            c = 0.5 * K * (0.5 * (ix * jy - iy * jx) - area)
            out.append((ei * ix + ej * jx + c * (jy - iy), ei * iy + ej * jy - c * (jx - ix)))
    return out


def naive_rk4_step(positions, roles, K: float, h: float):
    def moved(base, slope, scale):
        return [(x + scale * u, y + scale * v) for (x, y), (u, v) in zip(base, slope)]

    k1 = naive_velocity(positions, roles, K)
    k2 = naive_velocity(moved(positions, k1, 0.5 * h), roles, K)
    k3 = naive_velocity(moved(positions, k2, 0.5 * h), roles, K)
    k4 = naive_velocity(moved(positions, k3, h), roles, K)
    return [
        (
            x + h / 6 * (a[0] + 2 * b[0] + 2 * c[0] + d[0]),
            y + h / 6 * (a[1] + 2 * b[1] + 2 * c[1] + d[1]),
        )
        for (x, y), a, b, c, d in zip(positions, k1, k2, k3, k4)
    ]


def _naive_rate(formation, p0: np.ndarray, seconds: float) -> float:
    """p0: (n, 2) one formation, or (B, n, 2) a batch looped over sample by sample."""
    batch = [p0] if p0.ndim == 2 else list(p0)
    roles, K = _roles(formation), formation.config.K
    states = [[tuple(p) for p in sample.tolist()] for sample in batch]

    def window() -> float:
        nonlocal states
        steps, start = 0, time.perf_counter()
        while True:
            states = [naive_rk4_step(s, roles, K, STEP) for s in states]
            steps += 1
            elapsed = time.perf_counter() - start
            if elapsed >= seconds / WINDOWS:
                return steps * formation.n * len(batch) / elapsed

    return _best(window)


def _disagreement(formation, p0: np.ndarray) -> float:
    from swarm.formation.law import LayeredLaw

    batch = p0[None] if p0.ndim == 2 else p0
    law = LayeredLaw(formation)
    x = law.to_rows(batch)
    step = rk4_stepper(law.batch(batch.shape[0]), x.shape)
    roles, K = _roles(formation), formation.config.K
    naive = [[tuple(p) for p in sample.tolist()] for sample in batch]
    for _ in range(5):
        step(x, STEP)
        naive = [naive_rk4_step(s, roles, K, STEP) for s in naive]
    return float(np.abs(law.from_rows(x) - np.array(naive)).max())
