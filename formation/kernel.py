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


def _velocities(
    x, parent_i, parent_j, d2_i, d2_j, k_area, half_k, dist_parent, dist_d2, kappa, v_max, out
):
    """Write the layered law's velocities for state `x` into `out` (both (2, n, B)).

    Triangle agent a sits in row a + 2 with parents in rows parent_i[a], parent_j[a]:
    u = kappa [e_i r_i + e_j r_j - c J (r_j - r_i)], e_p = |r_p|^2 - d2_p[a],
    c = K/2 (Z - Z*) = half_k r_i x r_j / 2 - k_area[a]. Row 1 is the distance agent,
    u = kappa (|r|^2 - dist_d2) r; row 0 the leader, u = 0. Then each speed is capped
    at v_max (inf: no cap).
    """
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
    for a in range(parent_i.shape[0]):
        k = a + 2
        i = parent_i[a]
        j = parent_j[a]
        di = d2_i[a]
        dj = d2_j[a]
        target = k_area[a]
        for b in range(samples):
            xk = px[k, b]
            yk = py[k, b]
            rix = px[i, b] - xk
            riy = py[i, b] - yk
            rjx = px[j, b] - xk
            rjy = py[j, b] - yk
            ei = rix * rix + riy * riy - di
            ej = rjx * rjx + rjy * rjy - dj
            c = 0.5 * half_k * (rix * rjy - riy * rjx) - target
            # -c J w with w = r_j - r_i and J w = (-w_y, w_x)
            ux[k, b] = kappa * (ei * rix + ej * rjx + c * (rjy - riy))
            uy[k, b] = kappa * (ei * riy + ej * rjy - c * (rjx - rix))
    if v_max < np.inf:
        for k in range(x.shape[1]):
            for b in range(samples):
                speed = np.hypot(ux[k, b], uy[k, b])
                if speed > v_max:
                    scale = v_max / speed
                    ux[k, b] *= scale
                    uy[k, b] *= scale
    return out


velocities = _compiled(_velocities)
