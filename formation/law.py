"""The layered gradient law of DESIGN section 2.

Each agent descends only its own potential, written with what it measures
itself: `r_i = p_i - p_k`, `r_j = p_j - p_k` in its own (rotated) frame.

    distance agent:  u = kappa (|r_i|^2 - d^2) r_i
    triangle agent:  u = kappa [ (|r_i|^2 - d_ki^2) r_i + (|r_j|^2 - d_kj^2) r_j
                                 - K/2 (Z - Z*) J (r_j - r_i) ],  Z = 1/2 r_i x r_j

The same functions serve one agent (shape (2,)) and whole batches (shape (..., 2)).
`LayeredLaw` gathers every agent of a formation into a few numpy arrays so the
offline simulator evaluates all agents of all samples at once.
"""

from __future__ import annotations

import numpy as np

from formation.graph import Formation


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
    u = e_i[..., None] * r_i + e_j[..., None] * r_j - (0.5 * np.asarray(K) * z_err)[..., None] * perp(r_j - r_i)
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
    v = distance_potential(p_i, p_j, d_ij) + distance_potential(p_j, p_k, d_jk) + distance_potential(p_k, p_i, d_ki)
    z = 0.5 * cross(p_j - p_i, p_k - p_i)
    return v + 0.5 * K * (z - area) ** 2


FROM_CONFIG = object()  # sentinel: take v_max from the config (None means "no saturation")


class LayeredLaw:
    """Every agent's law at once, over positions of shape (..., n, 2) in one frame."""

    def __init__(self, formation: Formation, K: float | None = None, kappa: float | None = None,
                 v_max: float | None | object = FROM_CONFIG):
        config = formation.config
        self.n = formation.n
        self.K = config.K if K is None else K
        self.kappa = config.kappa if kappa is None else kappa
        self.v_max = config.v_max if v_max is FROM_CONFIG else v_max
        roles = formation.roles.values()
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
        u[..., self.tri_k, :] = triangle_law(
            p[..., self.tri_i, :] - p_k, p[..., self.tri_j, :] - p_k,
            self.tri_dki, self.tri_dkj, self.tri_area, self.K, self.kappa,
        )
        u[..., self.dist_k, :] = distance_law(
            p[..., self.dist_i, :] - p[..., self.dist_k, :], self.dist_d, self.kappa
        )
        return saturate(u, self.v_max)
