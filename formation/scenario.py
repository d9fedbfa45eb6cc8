"""A timeline of events in plant time: the config's `scenario:` (docs/missions.md#scenario).

    scenario:
      - {kind: gust, at: 4.0, duration: 1.5, velocity: [0.3, 0.0], agents: [4, 5]}

Built: `gust`, a velocity added to some agents (default every one) over a window of plant
time, as wind would push them. Each event's window is [at, at + duration). The bridge adds
it after every plant step inside the window and records `gust_start` and `gust_end` on
`/events`; the twin adds it the same way, so lockstep runs equal the twin. The verdict's
`events` list gives each event and what followed, until the next event starts (or the run
ends): the peak max edge error from its start, and the time from its end to the first
sample at which the formation is converged again (null if it is not by then).

Not built yet (one line each): fault windows, process events (kill, stop, restart, add),
sensor failures, leader waypoint changes.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal, Optional, Union

import numpy as np
from pydantic import Field, field_validator

from swarm.formation.strict_model import Strict

Finite = Annotated[float, Field(allow_inf_nan=False)]
NOT_BUILT = ("fault", "kill", "stop", "restart", "add", "sensor", "waypoint")


class ScenarioEvent(Strict):
    kind: str = Field(description="gust (the only kind built so far)")
    at: float = Field(ge=0, allow_inf_nan=False, description="plant time it starts (s)")
    duration: float = Field(gt=0, allow_inf_nan=False, description="how long it lasts (s)")
    velocity: tuple[Finite, Finite] = Field(
        default=(0.0, 0.0), description="gust: the velocity added (world frame)"
    )
    agents: Union[Literal["*"], list[int]] = Field(
        default="*", description="the agents it pushes: a list of ids, or `*` for all"
    )

    @field_validator("kind")
    @classmethod
    def _built(cls, kind: str) -> str:
        if kind == "gust":
            return kind
        if kind in NOT_BUILT:
            raise ValueError(f"not yet: {kind} events are not built (only gust is)")
        raise ValueError(f"unknown event kind {kind!r} (built: gust)")

    @property
    def end(self) -> float:
        return self.at + self.duration


def scenario_errors(config) -> list[str]:
    """Unknown agents, two gusts on one agent at once, a gust on a plant model it cannot push."""
    events = config.scenario
    if not events:
        return []
    ids = set(config.agent_ids)
    for k, event in enumerate(events):
        unknown = [] if event.agents == "*" else sorted(set(event.agents) - ids)
        if unknown:
            return [f"scenario[{k}].agents: agent {unknown[0]} is not in the formation"]
    for k, event in enumerate(events):
        for j in range(k):
            other = events[j]
            shared = _agents(event, ids) & _agents(other, ids)
            if shared and event.at < other.end and other.at < event.end:
                return [
                    f"scenario[{k}]: its window [{event.at:g}, {event.end:g}) overlaps "
                    f"scenario[{j}]'s [{other.at:g}, {other.end:g}) on agent {min(shared)}"
                ]
    if config.plant.model != "single_integrator":
        return [f"scenario: not yet: gusts on plant.model {config.plant.model}"]
    return []


def _agents(event, ids) -> set[int]:
    return set(ids) if event.agents == "*" else set(event.agents)


class Gusts:
    """The pushes of a run's gusts, step by step (bridge and twin alike)."""

    def __init__(self, formation):
        self.events = list(formation.config.scenario or [])
        self.rows = [
            np.array([formation.ids.index(a) for a in sorted(_agents(e, formation.ids))])
            for e in self.events
        ]
        self.active = [False] * len(self.events)

    def changes(self, t: float) -> list[tuple[int, bool]]:
        """Events that start (True) or end (False) at the step beginning at `t`."""
        out = []
        for k, event in enumerate(self.events):
            on = event.at <= t < event.end
            if on != self.active[k]:
                self.active[k] = on
                out.append((k, on))
        return out

    def push(self, plant, dt: float) -> None:
        """Add the active gusts' displacement over one step: `plant` has `displace(rows,
        dx, dy)` (the bridge's), or is the positions (n, 2) themselves (the twin's)."""
        for k, event in enumerate(self.events):
            if self.active[k]:
                dx, dy = dt * event.velocity[0], dt * event.velocity[1]
                if isinstance(plant, np.ndarray):
                    plant[self.rows[k], 0] += dx
                    plant[self.rows[k], 1] += dy
                else:
                    plant.displace(self.rows[k], dx, dy)


def gusts_for(formation) -> Optional[Gusts]:
    return Gusts(formation) if getattr(formation.config, "scenario", None) else None


class EventAftermath:
    """The verdict's `events`: each event's peak error after it and its time to recover."""

    def __init__(self, formation):
        self.events = list(formation.config.scenario or [])
        self.peak = [0.0] * len(self.events)
        self.recovered = [None] * len(self.events)  # first converged sample after the end
        # each event's aftermath lasts until the next event starts (or the run ends)
        self.until = [
            min((e.at for e in self.events if e.at > event.at), default=math.inf)
            for event in self.events
        ]

    def add(self, t: float, error: float, converged: bool) -> None:
        for k, event in enumerate(self.events):
            if not event.at <= t < self.until[k]:
                continue
            self.peak[k] = max(self.peak[k], float(error))
            if converged and t >= event.end and self.recovered[k] is None:
                self.recovered[k] = t

    def result(self) -> list[dict]:
        return [
            {
                "kind": event.kind,
                "at": event.at,
                "end": event.end,
                "peak_error": self.peak[k],
                "time_to_recover": None
                if self.recovered[k] is None
                else max(0.0, self.recovered[k] - event.end),
            }
            for k, event in enumerate(self.events)
        ]


def aftermath_for(formation) -> Optional[EventAftermath]:
    return EventAftermath(formation) if getattr(formation.config, "scenario", None) else None
