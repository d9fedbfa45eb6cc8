"""A timeline of events in plant time: the config's `scenario:` (docs/missions.md#scenario).

    scenario:
      - {kind: gust, at: 4.0, duration: 1.5, velocity: [0.3, 0.0], agents: [4, 5]}
      - {kind: fault, at: 2.0, duration: 1.0, link: {agent: 3, direction: sense, loss: {p: 0.5}}}
      - {kind: sensor, at: 5.0, duration: 0.5, agent: 4}            # agent 4 sees nothing
      - {kind: sensor, at: 6.0, duration: 0.5, agent: 4, parents: [2]}   # ... or not agent 2
      - {kind: waypoint, at: 8.0, waypoints: [{to: [3, 0], speed: 0.2}]} # the leader turns
      - {kind: restart, at: 20.0, duration: 2.0, agent: 7}          # SIGKILL, a new process 2 s on
      - {kind: stop, at: 3.0, duration: 0.5, agent: 2}              # SIGSTOP, SIGCONT 0.5 s on
      - {kind: kill, at: 9.0, agent: 5}                             # SIGKILL for good
      - {kind: add, at: 1.0, agent: 6}                              # not started until t = 1

Each windowed event has the window [at, at + duration); kill, add and waypoint are instants.
`Timeline` says, step by step, which events start and end (the bridge records each on
`/events` and acts on it; the twin follows the same timeline for the kinds it models):

- `gust`: a velocity added to some agents after every plant step in its window, like wind;
- `fault`: the link rule `link` (faults.links' form) added after the config's rules in its
  window, on a stream of its own per link (sim_bridge/faults.py, formation/twin.py);
- `sensor`: the agent's measurement lists the failed links' parents as `unseen` (an agent
  with a parent unseen holds still, docs/realism.md); default every parent: the agent is blind;
- `waypoint`: the leader leaves its trajectory for these legs, from where it is
  (formation/leader.py);
- `kill`, `stop`, `restart`, `add`: process events; `swarm up` acts on the real process
  (tools/launch/up.py); the twin does not model them.

The verdict's `events` list gives each event and what followed, until the next event starts
(or the run ends): the peak max edge error from its start, and the time from its end to the
first sample at which the formation is converged again (null if it is not by then).
"""

from __future__ import annotations

import math
from typing import Annotated, Literal, Optional, Union

import numpy as np
from pydantic import Field, model_validator

from swarm.formation.faults_config import DIRECTIONS, LinkRule
from swarm.formation.leader import Waypoint
from swarm.formation.strict_model import Strict

Finite = Annotated[float, Field(allow_inf_nan=False)]
Kind = Literal["gust", "fault", "sensor", "waypoint", "kill", "stop", "restart", "add"]
WINDOWED = ("gust", "fault", "sensor", "stop", "restart")
PROCESS = ("kill", "stop", "restart", "add")
AGENT_KINDS = ("sensor", *PROCESS)


class ScenarioEvent(Strict):
    kind: Kind = Field(
        description="gust, fault, sensor, waypoint (message and plant events, in the twin too), "
        "kill, stop, restart, add (process events, `swarm up` only)"
    )
    at: float = Field(ge=0, allow_inf_nan=False, description="plant time it starts (s)")
    duration: Optional[float] = Field(
        default=None,
        gt=0,
        allow_inf_nan=False,
        description="how long it lasts (s): gust, fault, sensor, stop (until SIGCONT), restart "
        "(until the new process); none for kill, add, waypoint",
    )
    velocity: tuple[Finite, Finite] = Field(
        default=(0.0, 0.0), description="gust: the velocity added (world frame)"
    )
    agents: Union[Literal["*"], list[int]] = Field(
        default="*", description="gust: the agents it pushes, a list of ids or `*` for all"
    )
    agent: Optional[int] = Field(
        default=None, description="sensor, kill, stop, restart, add: the agent"
    )
    parents: Union[Literal["*"], list[int]] = Field(
        default="*", description="sensor: the parents whose links go blind; `*`: all of them"
    )
    link: Optional[LinkRule] = Field(
        default=None, description="fault: a link rule (faults.links' form), on in the window"
    )
    waypoints: Optional[list[Waypoint]] = Field(
        default=None, description="waypoint: the leader's new legs, from where it is at `at`"
    )

    @model_validator(mode="after")
    def _fields_of_kind(self) -> ScenarioEvent:
        kind = self.kind
        if kind in WINDOWED and self.duration is None:
            raise ValueError(f"a {kind} event needs a duration")
        if kind not in WINDOWED and self.duration is not None:
            raise ValueError(f"a {kind} event is an instant: give no duration")
        if (kind in AGENT_KINDS) != (self.agent is not None):
            raise ValueError(
                f"a {kind} event needs an agent"
                if kind in AGENT_KINDS
                else f"agent: not for {kind}"
            )
        if (kind == "fault") != (self.link is not None):
            raise ValueError(
                "a fault event needs a link rule" if kind == "fault" else "link: only for fault"
            )
        if (kind == "waypoint") != bool(self.waypoints):
            raise ValueError(
                "a waypoint event needs waypoints"
                if kind == "waypoint"
                else "waypoints: only for waypoint"
            )
        if kind != "gust" and (self.agents != "*" or self.velocity != (0.0, 0.0)):
            raise ValueError("velocity, agents: only for gust")
        if kind != "sensor" and self.parents != "*":
            raise ValueError("parents: only for sensor")
        if kind == "fault" and self.link.direction == "peer":
            raise ValueError("link.direction: not yet: fault windows on peer links")
        return self

    @property
    def end(self) -> float:
        return self.at + (self.duration or 0.0)


def scenario_errors(config) -> list[str]:
    """Unknown agents and links, windows that contradict, models the events cannot act on."""
    events = config.scenario
    if not events:
        return []
    ids = set(config.agent_ids)
    for k, event in enumerate(events):
        unknown = [] if event.agents == "*" else sorted(set(event.agents) - ids)
        if unknown:
            return [f"scenario[{k}].agents: agent {unknown[0]} is not in the formation"]
        for place, agent in (("agent", event.agent), ("link.agent", _rule_agent(event))):
            if agent is not None and agent not in ids:
                return [f"scenario[{k}].{place}: agent {agent} is not in the formation"]
    if any(e.kind == "sensor" and e.parents != "*" for e in events):
        from swarm.formation.graph import Formation

        formation = Formation(config)
        for k, event in enumerate(events):
            if event.kind != "sensor" or event.parents == "*":
                continue
            links = formation.sensed_neighbours(event.agent)
            stray = sorted(set(event.parents) - set(links))
            if stray:
                return [
                    f"scenario[{k}].parents: agent {event.agent} has no link to agent "
                    f"{stray[0]} (it senses {', '.join(map(str, links)) or 'nothing'})"
                ]
    problem = _contradiction(events, sorted(ids))
    if problem:
        return [problem]
    kinds = {e.kind for e in events}
    if config.plant.model != "single_integrator" and kinds & {"gust", "waypoint"}:
        kind = "gusts" if "gust" in kinds else "waypoint changes"
        return [f"scenario: not yet: {kind} on plant.model {config.plant.model}"]
    if "sensor" in kinds and (config.sensing is not None or config.exchange == "peer"):
        return ["scenario: not yet: sensor events with a `sensing:` model or peer exchange"]
    if kinds & set(PROCESS) and config.exchange == "peer":
        return ["scenario: not yet: process events in peer exchange"]
    return []


def _rule_agent(event) -> Optional[int]:
    return None if event.link is None or event.link.agent == "*" else event.link.agent


def _agents(event, ids) -> set[int]:
    return set(ids) if event.agents == "*" else set(event.agents)


def _links(event, ids) -> set[tuple[int, str]]:
    rule = event.link
    agents = ids if rule.agent == "*" else [rule.agent]
    return {(a, d) for a in agents for d in DIRECTIONS if rule.matches(a, d)}


def _window(event) -> str:
    return f"[{event.at:g}, {event.end:g})"


def _contradiction(events, ids) -> Optional[str]:
    """The first pair of events that cannot both happen as written, as one line."""
    for k, event in enumerate(events):
        for j in range(k):
            other = events[j]
            if event.kind != other.kind:
                continue
            overlap = event.at < other.end and other.at < event.end
            where = None
            if event.kind == "gust" and overlap:
                shared = _agents(event, ids) & _agents(other, ids)
                where = shared and f"agent {min(shared)}"
            elif event.kind == "fault" and overlap:
                shared = _links(event, ids) & _links(other, ids)
                where = shared and "the link agent %d %s" % min(shared)
            elif event.kind == "sensor" and overlap and event.agent == other.agent:
                where = f"agent {event.agent}"
            if where:
                return (
                    f"scenario[{k}]: its window {_window(event)} overlaps scenario[{j}]'s "
                    f"{_window(other)} on {where}"
                )
            if event.kind == "waypoint" and event.at == other.at:
                return (
                    f"scenario[{k}]: a second waypoint change at t = {event.at:g} (scenario[{j}])"
                )
    return _process_contradiction(events)


def _process_contradiction(events) -> Optional[str]:
    """Each agent's process events in time order, from running (or absent, if added): a
    stop or restart of an agent that is not running then, a window that overlaps the next."""
    by_agent: dict[int, list[int]] = {}
    for k, event in enumerate(events):
        if event.kind in PROCESS:
            by_agent.setdefault(event.agent, []).append(k)
    for agent, ks in by_agent.items():
        ks.sort(key=lambda k: (events[k].at, k))
        adds = [k for k in ks if events[k].kind == "add"]
        if adds and adds[0] != ks[0] or len(adds) > 1:
            k = adds[-1]
            return f"scenario[{k}]: agent {agent} is added at t = {events[k].at:g}, after another of its events; an add comes first and once"
        busy_until, gone_by = -math.inf, None
        for k in ks:
            event = events[k]
            if gone_by is not None:
                return f"scenario[{k}]: agent {agent} was killed by scenario[{gone_by}]; it cannot {event.kind} at t = {event.at:g}"
            if event.at < busy_until:
                return f"scenario[{k}]: agent {agent}'s {event.kind} at t = {event.at:g} falls in its earlier window, which ends at t = {busy_until:g}"
            busy_until = event.end if event.kind in WINDOWED else event.at
            if event.kind == "kill":
                gone_by = k
    return None


def duration_errors(config, duration: Optional[float]) -> list[str]:
    """Events at or after the run's end (`--duration`), which would never happen."""
    if duration is None:
        return []
    for k, event in enumerate(config.scenario or []):
        if event.at >= duration:
            return [
                f"scenario[{k}].at: {event.at:g} is not before the run's end "
                f"(--duration {duration:g}): the event would never happen"
            ]
    return []


def added_agents(config) -> set[int]:
    """Agents not started with the run: a scenario adds them later."""
    return {e.agent for e in getattr(config, "scenario", None) or [] if e.kind == "add"}


def process_events(config) -> list[int]:
    return [k for k, e in enumerate(config.scenario or []) if e.kind in PROCESS]


class Timeline:
    """A run's events step by step, for the bridge and the twin alike: `changes(t)` at the
    start of each plant step, then `push` after the step (gusts) and `blind` at a tick."""

    def __init__(self, formation):
        self.events = list(formation.config.scenario or [])
        self.ids = formation.ids
        self.gust_rows = {
            k: np.array([formation.ids.index(a) for a in sorted(_agents(e, formation.ids))])
            for k, e in enumerate(self.events)
            if e.kind == "gust"
        }
        self.active = [False] * len(self.events)
        self.fired = [False] * len(self.events)  # instants: done
        self.blind: dict[int, tuple[int, ...]] = {}  # agent -> its parents unseen now
        self._parents = {
            e.agent: formation.sensed_neighbours(e.agent) for e in self.events if e.kind == "sensor"
        }

    def changes(self, t: float) -> list[tuple[int, bool]]:
        """Events that start (True) or end (False) at the step beginning at `t`; an instant
        starts once, at the first step at or after its time, and never ends."""
        out = []
        for k, event in enumerate(self.events):
            if event.kind in WINDOWED:
                on = event.at <= t < event.end
                if on != self.active[k]:
                    self.active[k] = on
                    out.append((k, on))
            elif not self.fired[k] and t >= event.at:
                self.fired[k] = True
                out.append((k, True))
        if any(self.events[k].kind == "sensor" for k, _ in out):
            self.blind = {}
            for k, event in enumerate(self.events):
                if event.kind == "sensor" and self.active[k]:
                    parents = self._parents[event.agent]
                    seen = parents if event.parents == "*" else event.parents
                    self.blind[event.agent] = tuple(p for p in parents if p in seen)
        return out

    def push(self, plant, dt: float) -> None:
        """Add the active gusts' displacement over one step: `plant` has `displace(rows,
        dx, dy)` (the bridge's), or is the positions (n, 2) themselves (the twin's)."""
        for k, rows in self.gust_rows.items():
            if self.active[k]:
                event = self.events[k]
                dx, dy = dt * event.velocity[0], dt * event.velocity[1]
                if isinstance(plant, np.ndarray):
                    plant[rows, 0] += dx
                    plant[rows, 1] += dy
                else:
                    plant.displace(rows, dx, dy)


def timeline_for(formation) -> Optional[Timeline]:
    return Timeline(formation) if getattr(formation.config, "scenario", None) else None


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
        out = []
        for k, event in enumerate(self.events):
            row = {"kind": event.kind, "at": event.at, "end": event.end}
            if event.agent is not None:
                row["agent"] = event.agent
            row["peak_error"] = self.peak[k]
            row["time_to_recover"] = (
                None if self.recovered[k] is None else max(0.0, self.recovered[k] - event.end)
            )
            out.append(row)
        return out


def aftermath_for(formation) -> Optional[EventAftermath]:
    return EventAftermath(formation) if getattr(formation.config, "scenario", None) else None
