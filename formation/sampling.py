"""Will the sampled loop keep up with the law's initial speeds?

The law is cubic in the distances, so an agent that starts far from its place can
be told to move several edge lengths per second. Agents hold each command for one
control period (`1 / rate_hz`); when the distance an agent covers in that period is
a good part of an edge, the sampled loop overshoots and can diverge although the
continuous-time flow (`swarm simulate`, `swarm certify`) converges. Delay and loss
make that worse. `fast_start` finds the agent that would move furthest in its first
control period and suggests a `v_max` that keeps every step within
`STEP_FRACTION` of the edge length `d`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from swarm.formation.graph import Formation

STEP_FRACTION = 0.1  # of d: the most an agent should move in one control period


@dataclass(frozen=True)
class FastStart:
    agent: int
    speed: float  # its initial speed (after v_max)
    step: float  # speed x control period, in edge lengths d
    others: int  # how many more agents exceed the fraction
    suggested_v_max: float


def suggested_v_max(d: float, rate_hz: float, fraction: float = STEP_FRACTION) -> float:
    """The speed limit at which one control period moves an agent `fraction` of `d`."""
    return fraction * d * rate_hz


def fast_start(formation: Formation, fraction: float = STEP_FRACTION) -> FastStart | None:
    """The agent whose first control period covers the most, if it exceeds `fraction` of d."""
    from swarm.formation.law import LayeredLaw

    config = formation.config
    positions = formation.initial_positions()[0]
    speeds = np.linalg.norm(LayeredLaw(formation)(positions), axis=-1)
    steps = speeds / config.rate_hz / config.d
    over = steps > fraction * (1 + 1e-9)  # v_max exactly at the limit passes
    if not over.any():
        return None
    worst = int(np.argmax(np.where(np.isfinite(steps), steps, np.inf)))
    return FastStart(
        agent=formation.ids[worst],
        speed=float(speeds[worst]),
        step=float(steps[worst]),
        others=int(over.sum()) - 1,
        suggested_v_max=suggested_v_max(config.d, config.rate_hz, fraction),
    )


def fast_start_warning(formation: Formation, fraction: float = STEP_FRACTION) -> str | None:
    """One line for the user, or None when every first step is small enough."""
    found = fast_start(formation, fraction)
    if found is None:
        return None
    config = formation.config
    others = f" (and {found.others} more)" if found.others else ""
    return (
        f"agent {found.agent}{others} starts at speed {found.speed:.3g}: "
        f"{found.step:.3g} edge lengths per control period (1/{config.rate_hz:g} s), over "
        f"{fraction:g}; the sampled loop (swarm up) may diverge, above all with delay or loss, "
        f"even where `swarm simulate` converges; set `v_max: {found.suggested_v_max:g}` "
        f"(at most {fraction:g} d per period)"
    )
