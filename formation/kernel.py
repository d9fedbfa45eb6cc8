"""The offline simulator's law kernel, compiled by numba.

One fused pass over every agent of every sample: the state `x` is (2, n, B), rows
in `LayeredLaw.order` (leader, distance agent, triangle agents), samples the
fastest axis. A numpy version needs ~20 whole-array operations per evaluation; on
a single large lattice their fixed cost per call dominates, and on large batches every one of them streamed
the arrays through memory once more.

Compiled on first use and cached beside this file (numba's `cache=True`), so
only the first process after an install pays the compile (about half a second).
Where numba finds no writable cache directory (a read-only install, no home), every
process compiles it afresh instead.
Imported lazily by `formation.law.CompiledBatchLaw`, so agent processes never load numba.
"""

from __future__ import annotations

import numba
import numpy as np


def _compiled(function):
    """numba's njit with its on-disk cache, or without it where nothing is writable."""
    try:
        return numba.njit(cache=True, nogil=True)(function)
    except RuntimeError:  # "cannot cache function ...: no locator available"
        return numba.njit(nogil=True)(function)


@numba.njit(inline="always")
def _triangle(rix, riy, rjx, rjy, di, dj, target, half_k, kappa):
    """One triangle agent's velocity from its parents' offsets r_i, r_j."""
    ei = rix * rix + riy * riy - di
    ej = rjx * rjx + rjy * rjy - dj
    c = 0.5 * half_k * (rix * rjy - riy * rjx) - target
    # -c J w with w = r_j - r_i and J w = (-w_y, w_x)
    return (
        kappa * (ei * rix + ej * rjx + c * (rjy - riy)),
        kappa * (ei * riy + ej * rjy - c * (rjx - rix)),
    )


def _velocities(x, parents, constants, scalars, dist_parent, out):
    """Write the layered law's velocities for state `x` into `out` (both (2, n, B)).

    The formation's numbers come packed in few arguments, since numba checks the type
    of every argument at each call (on one formation its cost is a share of the call):
    parents = (parent_i, parent_j), constants = (d2_i, d2_j, k_area) per triangle agent,
    scalars = (half_k, dist_d2, kappa, v_max). Returns nothing: boxing a returned array
    costs more again.

    Triangle agent a sits in row a + 2 with parents in rows parent_i[a], parent_j[a]:
    u = kappa [e_i r_i + e_j r_j - c J (r_j - r_i)], e_p = |r_p|^2 - d2_p[a],
    c = K/2 (Z - Z*) = half_k r_i x r_j / 2 - k_area[a]. Row 1 is the distance agent,
    u = kappa (|r|^2 - dist_d2) r; row 0 the leader, u = 0. Then each speed is capped
    at v_max (inf: no cap).
    """
    parent_i = parents[0]
    parent_j = parents[1]
    d2_i = constants[0]
    d2_j = constants[1]
    k_area = constants[2]
    half_k = scalars[0]
    dist_d2 = scalars[1]
    kappa = scalars[2]
    v_max = scalars[3]
    px = x[0]
    py = x[1]
    ux = out[0]
    uy = out[1]
    samples = x.shape[2]
    for b in range(samples):
        ux[0, b] = 0.0
        uy[0, b] = 0.0
        rx = px[dist_parent, b] - px[1, b]
        ry = py[dist_parent, b] - py[1, b]
        err = kappa * (rx * rx + ry * ry - dist_d2)
        ux[1, b] = err * rx
        uy[1, b] = err * ry
    if samples == 1:  # one formation: no inner loop of one pass per agent (about 1.5x faster)
        px1 = px[:, 0]
        py1 = py[:, 0]
        ux1 = ux[:, 0]
        uy1 = uy[:, 0]
        for a in range(parent_i.shape[0]):
            k = a + 2
            i = parent_i[a]
            j = parent_j[a]
            ux1[k], uy1[k] = _triangle(
                px1[i] - px1[k],
                py1[i] - py1[k],
                px1[j] - px1[k],
                py1[j] - py1[k],
                d2_i[a],
                d2_j[a],
                k_area[a],
                half_k,
                kappa,
            )
    else:
        for a in range(parent_i.shape[0]):
            k = a + 2
            i = parent_i[a]
            j = parent_j[a]
            di = d2_i[a]
            dj = d2_j[a]
            target = k_area[a]
            for b in range(samples):
                ux[k, b], uy[k, b] = _triangle(
                    px[i, b] - px[k, b],
                    py[i, b] - py[k, b],
                    px[j, b] - px[k, b],
                    py[j, b] - py[k, b],
                    di,
                    dj,
                    target,
                    half_k,
                    kappa,
                )
    if v_max < np.inf:
        for k in range(x.shape[1]):
            for b in range(samples):
                speed = np.hypot(ux[k, b], uy[k, b])
                if speed > v_max:
                    scale = v_max / speed
                    ux[k, b] *= scale
                    uy[k, b] *= scale


def _velocities_one(x, parents, constants, scalars, dist_parent, out):
    """`_velocities` for one formation (B = 1) whose `x` and `out` are C-contiguous: each
    coordinate is then a plain row (a reshape), which numba indexes faster than the
    strided view `x[0, :, 0]` (about 1 µs of 6.5 on the 1,000-agent lattice)."""
    n = x.shape[1]
    rows = x.reshape((2, n))
    velocity = out.reshape((2, n))
    px = rows[0]
    py = rows[1]
    ux = velocity[0]
    uy = velocity[1]
    parent_i = parents[0]
    parent_j = parents[1]
    d2_i = constants[0]
    d2_j = constants[1]
    k_area = constants[2]
    half_k = scalars[0]
    dist_d2 = scalars[1]
    kappa = scalars[2]
    v_max = scalars[3]
    ux[0] = 0.0
    uy[0] = 0.0
    rx = px[dist_parent] - px[1]
    ry = py[dist_parent] - py[1]
    err = kappa * (rx * rx + ry * ry - dist_d2)
    ux[1] = err * rx
    uy[1] = err * ry
    for a in range(parent_i.shape[0]):
        k = a + 2
        i = parent_i[a]
        j = parent_j[a]
        ux[k], uy[k] = _triangle(
            px[i] - px[k],
            py[i] - py[k],
            px[j] - px[k],
            py[j] - py[k],
            d2_i[a],
            d2_j[a],
            k_area[a],
            half_k,
            kappa,
        )
    if v_max < np.inf:
        for k in range(n):
            speed = np.hypot(ux[k], uy[k])
            if speed > v_max:
                scale = v_max / speed
                ux[k] *= scale
                uy[k] *= scale


velocities = _compiled(_velocities)
velocities_one = _compiled(_velocities_one)


def _rk4_one(x, parents, constants, scalars, dist_parent, h, work):
    """One classic RK4 step of length `h` on one formation (B = 1, `x` C-contiguous,
    updated in place), its four law evaluations and stage sums in one call: on the
    1,000-agent lattice the 4 calls and 12 whole-array numpy operations of a Python RK4
    cost about a third of the step in call overhead. `work` is a C-contiguous (5, 2, n, 1)
    scratch array. Each sum is taken in the order of `tools/bench/offline.rk4_stepper`'s
    numpy operations (numba contracts nothing into fused multiply-adds by default), so the
    steps are equal bit for bit (tests/test_law.py)."""
    size = x.size
    flat = x.reshape(size)
    k1 = work[0]
    k2 = work[1]
    k3 = work[2]
    k4 = work[3]
    y = work[4]
    f1 = k1.reshape(size)
    f2 = k2.reshape(size)
    f3 = k3.reshape(size)
    f4 = k4.reshape(size)
    fy = y.reshape(size)
    half = 0.5 * h
    velocities_one(x, parents, constants, scalars, dist_parent, k1)
    for i in range(size):
        fy[i] = f1[i] * half + flat[i]
    velocities_one(y, parents, constants, scalars, dist_parent, k2)
    for i in range(size):
        fy[i] = f2[i] * half + flat[i]
    velocities_one(y, parents, constants, scalars, dist_parent, k3)
    for i in range(size):
        fy[i] = f3[i] * h + flat[i]
    velocities_one(y, parents, constants, scalars, dist_parent, k4)
    sixth = h / 6
    for i in range(size):
        flat[i] = flat[i] + (((f2[i] + f3[i]) * 2.0 + f1[i]) + f4[i]) * sixth


rk4_one = _compiled(_rk4_one)
