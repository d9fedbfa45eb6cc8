"""The reference law and the scripted measurements of the conformance kit.

The reference is the config's law (`law:`) for the role of the agent under test: the
paper's through `formation.law` (the functions the offline simulator uses), any other
through its definition in `formation.laws`. Measurements are drawn from
a seeded generator, so a failing check can be reproduced with the same `--seed`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from swarm.formation.graph import Formation
from swarm.formation.law import distance_law, saturate, triangle_law

REL_TOL = 1e-6  # |u - u_ref| <= REL_TOL * max(1, |u_ref|), in m/s


def close(u, u_ref) -> bool:
    error = math.hypot(u[0] - u_ref[0], u[1] - u_ref[1])
    return error <= REL_TOL * max(1.0, math.hypot(*u_ref))


def rotate(v, angle: float) -> tuple[float, float]:
    c, s = math.cos(angle), math.sin(angle)
    return c * v[0] - s * v[1], s * v[0] + c * v[1]


@dataclass
class Reference:
    formation: Formation
    agent: int

    def __post_init__(self) -> None:
        self.role = self.formation.roles[self.agent]
        self.parents = self.role.parents
        self.config = self.formation.config

    @property
    def kind(self) -> str:
        return self.role.kind

    def command(self, rel: dict[int, tuple[float, float]]) -> tuple[float, float]:
        """The command of the config's law for measurement `rel` (the agent's frame)."""
        config, role = self.config, self.role
        if config.law != "hierarchical":
            from swarm.formation.laws import law_by_name

            local = law_by_name(config.law).local(role, config.K, config.kappa, config.v_max)
            return tuple(float(x) for x in local(rel))
        if role.kind == "leader":
            return 0.0, 0.0
        if role.kind == "distance":
            u = distance_law(np.array(rel[self.parents[0]]), role.distances[0], config.kappa)
        else:
            i, j = self.parents
            u = triangle_law(
                np.array(rel[i]),
                np.array(rel[j]),
                role.distances[0],
                role.distances[1],
                role.area,
                config.K,
                config.kappa,
            )
        u = saturate(u, config.v_max)
        return float(u[0]), float(u[1])

    def area_term(self, rel) -> float:
        """|Z - Z*| of a triangle agent's measurement (0 for other roles)."""
        if self.role.kind != "triangle":
            return 0.0
        (ix, iy), (jx, jy) = rel[self.parents[0]], rel[self.parents[1]]
        return abs(0.5 * (ix * jy - iy * jx) - self.role.area)


class Measurements:
    """Scripted measurements of the agent's neighbours, in its own frame."""

    def __init__(self, reference: Reference, seed: int):
        self.reference = reference
        self.rng = np.random.default_rng(seed)
        self.scale = reference.config.d

    def _vector(self, low: float = 0.5, high: float = 1.6) -> tuple[float, float]:
        length = self.scale * self.rng.uniform(low, high)
        angle = self.rng.uniform(0, 2 * math.pi)
        return length * math.cos(angle), length * math.sin(angle)

    def on_target_area(self) -> dict[int, tuple[float, float]]:
        """Wrong distances, but (triangle agent) exactly the desired signed area, so the
        area term is zero: what every check but `law-area` uses."""
        parents = self.reference.parents
        if not parents:
            return {}
        r_i = self._vector()
        if len(parents) == 1:
            return {parents[0]: r_i}
        norm = math.hypot(*r_i)
        along = self.rng.uniform(-0.6, 1.2) * norm
        across = 2 * self.reference.role.area / norm  # 1/2 r_i x r_j = area
        ux, uy = r_i[0] / norm, r_i[1] / norm
        r_j = (along * ux - across * uy, along * uy + across * ux)
        return {parents[0]: r_i, parents[1]: r_j}

    def off_target_area(self) -> dict[int, tuple[float, float]]:
        """A triangle agent's neighbours with a clear area error (often the mirror image)."""
        parents = self.reference.parents
        while True:
            rel = {parents[0]: self._vector(), parents[1]: self._vector()}
            if self.reference.area_term(rel) > 0.2 * self.reference.role.area:
                return rel
