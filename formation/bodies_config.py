"""The `body:` and `obstacles:` sections of a formation config (docs/missions.md#bodies).

    body:
      radius: 0.1                  # every agent is a disc of this radius (length units)
      radii: {4: 0.15}             # optional: per-agent radii
      margin: 0.05                 # optional: the verdict's time closer than this (gap)
    obstacles:                     # static, in the world frame
      - disc: {centre: [3.0, 1.0], radius: 0.4}
      - polygon: [[5, 0], [6, 0], [6, 1]]

With neither, agents are points and the verdict has no `bodies` block.
"""

from __future__ import annotations

import math
from typing import Annotated, Optional

import numpy as np
from pydantic import Field, model_validator

from swarm.formation.strict_model import Strict

Finite = Annotated[float, Field(allow_inf_nan=False)]
Point = tuple[Finite, Finite]


class BodyConfig(Strict):
    radius: float = Field(
        gt=0, allow_inf_nan=False, description="every agent's disc radius, length units"
    )
    radii: dict[int, Annotated[float, Field(gt=0, allow_inf_nan=False)]] = Field(
        default_factory=dict, description="per-agent radii: agent id -> radius"
    )
    margin: float = Field(
        default=0.0,
        ge=0,
        allow_inf_nan=False,
        description="safety margin: the verdict counts the time any two bodies' gap is below it",
    )

    def radius_of(self, agent: int) -> float:
        return self.radii.get(agent, self.radius)


class DiscObstacle(Strict):
    centre: Point = Field(description="`[x, y]`, world frame")
    radius: float = Field(gt=0, allow_inf_nan=False, description="length units")


class ObstacleConfig(Strict):
    """One static obstacle: a disc or a polygon."""

    disc: Optional[DiscObstacle] = Field(default=None, description="a disc")
    polygon: Optional[list[Point]] = Field(
        default=None, description="a simple polygon: its vertices `[x, y]` in order"
    )

    @model_validator(mode="after")
    def _one_shape(self) -> ObstacleConfig:
        if (self.disc is None) == (self.polygon is None):
            raise ValueError("give either disc or polygon")
        if self.polygon is not None:
            if len(self.polygon) < 3:
                raise ValueError("polygon needs at least 3 vertices")
            points = np.asarray(self.polygon, dtype=float)
            area = 0.5 * np.sum(
                points[:, 0] * np.roll(points[:, 1], -1) - np.roll(points[:, 0], -1) * points[:, 1]
            )
            if area == 0.0:
                raise ValueError("polygon has no area")
        return self


def body_errors(config, formation) -> list[str]:
    """A radius the target shape cannot hold: two bodies that would overlap in it, named by
    the edge (or pair) that makes the formation impossible; radii of unknown agents."""
    body = config.body
    if body is None:
        return []
    ids = set(formation.ids)
    unknown = sorted(set(body.radii) - ids)
    if unknown:
        return [f"body.radii: agent {unknown[0]} is not in the formation"]
    radii = np.array([body.radius_of(a) for a in formation.ids])
    for (a, b), length in zip(formation.edges, formation.edge_lengths):
        need = radii[a - 1] + radii[b - 1]
        if need > length * (1 + 1e-12):
            return [_too_big(body, a, b, length, "the length", "edge")]
    target = formation.target
    gaps = np.linalg.norm(target[:, None] - target[None], axis=-1) - (radii[:, None] + radii)
    np.fill_diagonal(gaps, math.inf)
    a, b = np.unravel_index(int(np.argmin(gaps)), gaps.shape)
    if gaps[a, b] < -1e-12 * config.d:
        length = float(np.linalg.norm(target[a] - target[b]))
        return [_too_big(body, int(a) + 1, int(b) + 1, length, "the distance in the target", "")]
    return []


def _too_big(body, a: int, b: int, length: float, what: str, kind: str) -> str:
    where = f"the desired edge ({a}, {b})" if kind else f"agents {a} and {b}"
    if body.radius_of(a) == body.radius_of(b) == body.radius:
        return (
            f"body.radius: {body.radius:g} is more than half {what} ({length:g}) of {where}: "
            "two bodies cannot keep it"
        )
    return (
        f"body.radii: the radii of {a} ({body.radius_of(a):g}) and {b} ({body.radius_of(b):g}) "
        f"add up to more than {what} ({length:g}) of {where}: two bodies cannot keep it"
    )
