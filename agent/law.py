"""One agent's law in its own frame, in plain floats.

The same formulas as `formation.law` (docs/design.md, "The law"); for a single agent,
scalar arithmetic is much faster than numpy on 2-vectors. The unit
tests check it against `formation.law` on random inputs.
"""

from __future__ import annotations

import math
from typing import Callable, Optional

from swarm.formation.graph import Role

Rel = dict  # neighbour id -> (dx, dy) in the agent's frame
LocalLaw = Callable[[Rel], tuple[float, float]]


def make_local_law(role: Role, K: float, kappa: float, v_max: Optional[float]) -> LocalLaw:
    """The law of `role` as a function of the agent's measurement `rel`."""
    if role.kind == "leader":
        return lambda rel: (0.0, 0.0)

    if role.kind == "distance":
        (i,) = role.parents
        d2 = role.distances[0] ** 2

        def distance(rel: Rel) -> tuple[float, float]:
            x, y = rel[i]
            e = x * x + y * y - d2
            return _saturate(kappa * e * x, kappa * e * y, v_max)

        return distance

    i, j = role.parents
    di2, dj2 = role.distances[0] ** 2, role.distances[1] ** 2
    area = role.area
    half_k = 0.5 * K

    def triangle(rel: Rel) -> tuple[float, float]:
        ix, iy = rel[i]
        jx, jy = rel[j]
        e_i = ix * ix + iy * iy - di2
        e_j = jx * jx + jy * jy - dj2
        z = half_k * (0.5 * (ix * jy - iy * jx) - area)
        wx, wy = jx - ix, jy - iy  # J w = (-wy, wx)
        ux = e_i * ix + e_j * jx + z * wy
        uy = e_i * iy + e_j * jy - z * wx
        return _saturate(kappa * ux, kappa * uy, v_max)

    return triangle


def _saturate(ux: float, uy: float, v_max: Optional[float]) -> tuple[float, float]:
    if v_max is None:
        return ux, uy
    speed = math.hypot(ux, uy)
    if speed > v_max:
        scale = v_max / speed
        return ux * scale, uy * scale
    return ux, uy


def agent_law(config, role: Role) -> LocalLaw:
    """The law the config names (`law:`, formation/laws.py) for the agent with `role`: the
    plain-float code above for a law of the layered family, else the law's own functions."""
    from swarm.formation.laws import law_by_name

    law = law_by_name(config.law)
    if law.layered_K is not None:
        return make_local_law(role, law.layered_K(config.K), config.kappa, config.v_max)
    return law.local(role, config.K, config.kappa, config.v_max)
