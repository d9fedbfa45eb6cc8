"""The delay margin of the sampled loop a deployment runs (`swarm certify --rate-hz`).

`formation.certify` answers for the continuous-time law. A deployment runs something
else: each agent measures at `rate_hz`, its command is held (zero-order hold) and the
plant integrates at `plant_hz`; a one-way delay D on measurements and on commands
(the bridge's `faults:` delay) lands on plant steps. Linearised at the target with the
agent's parents pinned there, agent k's error x (2-vector) follows, per control tick
m (period T = 1 / rate_hz, N = plant_hz / rate_hz plant steps of h = 1 / plant_hz):

    d_c = ceil(D / h) = q N + r          plant steps until a command is delivered
    d_s = ceil(d_c / N)                  ticks until a measurement is used
    x[m+1] = x[m] + h (N - r) A x[m - q - d_s] + h r A x[m - q - 1 - d_s]

with A the Jacobian of the agent's velocity at the target (`law_jacobian`). The loop
is stable when the spectral radius of that delay-difference equation's companion
matrix is below one. The largest stable D is the agent's margin; the formation's is
the smallest over the distance agent and every triangle agent. Beyond
`stale_after` the agent's staleness guard zeroes every command instead (the agent
freezes), which `stale_limit_s` reports.

Far from the target the law's speed grows with the cube of the distance, and no
linearisation covers that: `start_step` reports the largest step |u| T over the
config's initial box, relative to d.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Optional

import numpy as np

from swarm.formation.graph import Formation

TIME_EPS = 1e-9  # formation.fault_streams.TIME_EPS: a delivery due within it is due


def law_jacobian(formation: Formation, agent: int) -> np.ndarray:
    """d u_k / d p_k (2 x 2) at the target, parents pinned at their targets (world frame).

    At the target every error term vanishes, so only the terms linear in them remain:
    distance agent  u = kappa e r_i            -> A = -2 kappa r_i r_i^T
    triangle agent  u = kappa [e_i r_i + e_j r_j - K/2 (Z - Z*) J w]
                    -> A = -kappa [2 r_i r_i^T + 2 r_j r_j^T - K/2 J w (g_i + g_j)^T]
    with r = p_parent - p_k, w = r_j - r_i, Z = 1/2 r_i x r_j, g = dZ/dr.
    """
    config, role = formation.config, formation.roles[agent]
    target = formation.target
    k = target[agent - 1]
    if role.kind == "leader":
        return np.zeros((2, 2))
    if role.kind == "distance":
        r = target[role.parents[0] - 1] - k
        return -2.0 * config.kappa * np.outer(r, r)
    r_i, r_j = (target[p - 1] - k for p in role.parents)
    w = r_j - r_i
    Jw = np.array([-w[1], w[0]])
    g_i = 0.5 * np.array([r_j[1], -r_j[0]])
    g_j = 0.5 * np.array([-r_i[1], r_i[0]])
    du = (
        2.0 * np.outer(r_i, r_i)
        + 2.0 * np.outer(r_j, r_j)
        - 0.5 * config.K * np.outer(Jw, g_i + g_j)
    )
    return -config.kappa * du


def delay_steps(delay_s: float, plant_hz: float) -> int:
    """Plant steps until a message sent at a step with delay `delay_s` is delivered."""
    return max(0, math.ceil(delay_s * plant_hz - TIME_EPS * plant_hz))


def spectral_radius(A: np.ndarray, rate_hz: float, plant_hz: float, steps: int) -> float:
    """Of the linearised sampled loop with a one-way delay of `steps` plant steps.

    Per eigenvalue lam of A the loop is the scalar x[m+1] = x[m] + a x[m-lag] + b x[m-lag-1]
    (a = h (N - r) lam, b = h r lam), whose characteristic polynomial is
    z^(lag+2) - z^(lag+1) - a z - b. A zero eigenvalue is a neutral direction (the
    distance agent turning about its parent keeps its edge), not part of the loop.
    """
    N = plant_hz / rate_hz
    if abs(N - round(N)) > 1e-9:
        raise ValueError("the sampled-loop margin needs plant_hz to be a whole multiple of rate_hz")
    N = int(round(N))
    h = 1.0 / plant_hz
    q, r = divmod(steps, N)
    lag = q + math.ceil(steps / N)
    radius = 0.0
    scale = max(1.0, float(np.max(np.abs(A))))
    for lam in np.linalg.eigvals(A):
        if abs(lam) <= 1e-12 * scale:
            continue
        poly = np.zeros(lag + 3, dtype=complex)
        poly[0], poly[1] = 1.0, -1.0
        poly[lag + 1] -= h * (N - r) * lam
        poly[lag + 2] -= h * r * lam
        radius = max(radius, float(np.max(np.abs(np.roots(poly)))))
    return radius


@dataclass
class LoopMargin:
    agent: int
    loop: str  # "distance (1, 2)" or "triangle (1, 2, 3)"
    eigenvalues: tuple[complex, complex]  # of A
    max_delay_steps: Optional[int]  # largest stable delay in plant steps; None: none is
    max_delay_s: Optional[float]  # that many plant steps
    limited_by_staleness: bool  # stable up to where the staleness guard freezes the agent
    continuous_estimate_s: Optional[float]  # one-way D with a (2D) < pi/2, a = the fastest rate

    def as_dict(self) -> dict:
        return {
            "agent": self.agent,
            "loop": self.loop,
            "eigenvalues": [[z.real, z.imag] for z in self.eigenvalues],
            "max_delay_steps": self.max_delay_steps,
            "max_delay_ms": _ms(self.max_delay_s),
            "limited_by_staleness": self.limited_by_staleness,
            "continuous_estimate_ms": _ms(self.continuous_estimate_s),
        }


def _ms(seconds: Optional[float]) -> Optional[float]:
    return None if seconds is None else seconds * 1e3


def stale_limit_steps(stale_after: float, rate_hz: float, plant_hz: float) -> int:
    """The largest delay (plant steps) whose measurements are not stale when used."""
    N = int(round(plant_hz / rate_hz))
    steps = 0
    while math.ceil((steps + 1) / N) / rate_hz <= stale_after + 1e-9:
        steps += 1
    return steps


def loop_margin(formation: Formation, agent: int, rate_hz: float, plant_hz: float) -> LoopMargin:
    role = formation.roles[agent]
    A = law_jacobian(formation, agent)
    limit = stale_limit_steps(formation.config.stale_after, rate_hz, plant_hz)
    best: Optional[int] = None
    for steps in range(limit + 1):
        if spectral_radius(A, rate_hz, plant_hz, steps) >= 1.0:
            break
        best = steps
    eig = np.linalg.eigvals(A)
    fastest = float(np.max(-eig.real)) if np.any(eig.real < 0) else 0.0
    loop = (
        ("distance " if role.kind == "distance" else "triangle ")
        + "("
        + ", ".join(str(a) for a in (*role.parents, agent))
        + ")"
    )
    return LoopMargin(
        agent=agent,
        loop=loop,
        eigenvalues=(complex(eig[0]), complex(eig[1])),
        max_delay_steps=best,
        max_delay_s=None if best is None else best / plant_hz,
        limited_by_staleness=best == limit,
        continuous_estimate_s=(math.pi / 2 / fastest / 2) if fastest > 0 else None,
    )


@dataclass
class StartStep:
    """The largest step |u| T over the initial box, relative to d, and what bounds it."""

    step_over_d: float  # without saturation
    agent: int
    saturated_step_over_d: Optional[float]  # with the config's v_max

    def as_dict(self) -> dict:
        return {
            "step_over_d": self.step_over_d,
            "agent": self.agent,
            "saturated_step_over_d": self.saturated_step_over_d,
        }


def start_step(formation: Formation, rate_hz: float, points: int = 5) -> StartStep:
    """Largest |u| T / d with the agent and its parents anywhere in the initial box
    (each on a `points` x `points` grid of the box, corners included)."""
    from swarm.formation.law import distance_law, triangle_law

    config = formation.config
    positions = formation.initial_positions(1)[0]
    if config.initial.box is not None:
        x0, y0, x1, y1 = config.initial.box
    else:
        (x0, y0), (x1, y1) = positions.min(axis=0), positions.max(axis=0)
    grid = np.array(
        list(itertools.product(np.linspace(x0, x1, points), np.linspace(y0, y1, points)))
    )
    worst, who = 0.0, formation.ids[0]
    for agent in formation.ids:
        role = formation.roles[agent]
        if role.kind == "leader":
            continue
        if role.kind == "distance":
            r = grid[:, None, :] - grid[None, :, :]
            u = distance_law(r.reshape(-1, 2), role.distances[0], config.kappa)
        else:
            a, b, c = np.meshgrid(
                np.arange(len(grid)), np.arange(len(grid)), np.arange(len(grid)), indexing="ij"
            )
            p_i, p_j, p_k = grid[a.ravel()], grid[b.ravel()], grid[c.ravel()]
            u = triangle_law(
                p_i - p_k,
                p_j - p_k,
                role.distances[0],
                role.distances[1],
                role.area,
                config.K,
                config.kappa,
            )
        speed = float(np.max(np.hypot(u[:, 0], u[:, 1])))
        if speed > worst:
            worst, who = speed, agent
    step = worst / rate_hz / config.d
    saturated = None if config.v_max is None else min(worst, config.v_max) / rate_hz / config.d
    return StartStep(step, who, saturated)


@dataclass
class SampledCertificate:
    rate_hz: float
    plant_hz: float
    stale_after: float
    loops: list[LoopMargin]
    start: StartStep
    delay_s: Optional[float] = None

    @property
    def worst(self) -> LoopMargin:
        return min(self.loops, key=lambda m: -1 if m.max_delay_steps is None else m.max_delay_steps)

    @property
    def margin_s(self) -> Optional[float]:
        return self.worst.max_delay_s

    @property
    def delay_inside(self) -> Optional[bool]:
        if self.delay_s is None:
            return None
        steps = self.worst.max_delay_steps
        return steps is not None and delay_steps(self.delay_s, self.plant_hz) <= steps

    def as_dict(self) -> dict:
        return {
            "rate_hz": self.rate_hz,
            "plant_hz": self.plant_hz,
            "stale_after": self.stale_after,
            "margin_ms": _ms(self.margin_s),
            "worst_loop": self.worst.loop,
            "delay_ms": _ms(self.delay_s),
            "delay_inside": self.delay_inside,
            "loops": [m.as_dict() for m in self.loops],
            "start": self.start.as_dict(),
        }


def certify_sampled(
    formation: Formation, rate_hz: float, delay_s: Optional[float] = None
) -> SampledCertificate:
    plant_hz = formation.config.plant_hz
    loops = [
        loop_margin(formation, agent, rate_hz, plant_hz)
        for agent in formation.ids
        if formation.roles[agent].kind != "leader"
    ]
    return SampledCertificate(
        rate_hz,
        plant_hz,
        formation.config.stale_after,
        loops,
        start_step(formation, rate_hz),
        delay_s,
    )
