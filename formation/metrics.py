"""Formation metrics shared by the simulator, the runtime verdict and analysis.

- edge errors: |(|p_a - p_b| - L_ab)| / L_ab for every edge, extra edges included;
- clique areas: the signed area of every 3-clique, and flips (sign opposite to target);
- convergence: every edge within `tol` (1 %) and every sign right; the convergence
  time is the first sample time after which that holds until the end.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from swarm.formation.graph import Formation, signed_area

EDGE_TOL = 0.01


def edge_errors(formation: Formation, p: np.ndarray) -> np.ndarray:
    """Relative edge errors, shape (..., E), for positions (..., n, 2)."""
    idx = formation.edge_index
    length = np.linalg.norm(p[..., idx[:, 0], :] - p[..., idx[:, 1], :], axis=-1)
    return np.abs(length - formation.edge_lengths) / formation.edge_lengths


def clique_areas(formation: Formation, p: np.ndarray) -> np.ndarray:
    """Signed areas of every clique, shape (..., C), oriented as `formation.cliques`."""
    idx = formation.clique_index
    return signed_area(p[..., idx[:, 0], :], p[..., idx[:, 1], :], p[..., idx[:, 2], :])


def flipped(formation: Formation, p: np.ndarray) -> np.ndarray:
    """Boolean (..., C): clique whose signed area does not have its target's sign."""
    return clique_areas(formation, p) <= 0.0


def is_converged(formation: Formation, p: np.ndarray, tol: float = EDGE_TOL) -> np.ndarray:
    """Boolean (...): every edge within tol and no clique flipped."""
    return (edge_errors(formation, p).max(axis=-1) <= tol) & ~flipped(formation, p).any(axis=-1)


def convergence_time(times: np.ndarray, converged: np.ndarray) -> np.ndarray | float:
    """First time after which `converged` holds to the end; NaN where it never does.

    `times` has shape (T,), `converged` (T, ...) booleans.
    """
    converged = np.asarray(converged, dtype=bool)
    times = np.asarray(times, dtype=float)
    # index of the last False; convergence starts right after it
    failing = ~converged
    any_fail = failing.any(axis=0)
    last_fail = converged.shape[0] - 1 - np.argmax(failing[::-1], axis=0)
    start = np.where(any_fail, last_fail + 1, 0)
    never = start >= converged.shape[0]
    result = np.where(never, np.nan, times[np.minimum(start, converged.shape[0] - 1)])
    return float(result) if result.ndim == 0 else result


@dataclass(frozen=True)
class Snapshot:
    """Summary metrics of one formation at one instant."""

    max_edge_error: float
    flipped_cliques: list[tuple[int, int, int]]
    converged: bool

    def as_dict(self) -> dict:
        return {
            "max_edge_error": self.max_edge_error,
            "flipped_cliques": [list(c) for c in self.flipped_cliques],
            "converged": self.converged,
        }


def snapshot(formation: Formation, p: np.ndarray, tol: float = EDGE_TOL) -> Snapshot:
    """Metrics of a single formation, positions (n, 2)."""
    err = float(edge_errors(formation, p).max())
    flips = flipped(formation, p)
    flipped_list = [formation.cliques[c] for c in np.flatnonzero(flips)]
    return Snapshot(err, flipped_list, bool(err <= tol and not flipped_list))
