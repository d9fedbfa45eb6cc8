"""A leader that moves: the config's `leader:` section (docs/missions.md#a-leader-that-moves).

    leader:
      start: 2.0                       # plant time the motion begins (default 0)
      waypoints:                       # straight legs from the leader's start, each at its
        - {to: [3.0, 0.0], speed: 0.2} # speed; it stops at the last
      # or  velocity: [0.1, 0.0]       # a constant velocity ...
      # or  circle: {centre: [0, 1], speed: 0.2}   # ... or counter-clockwise around centre
      # duration: 10                   # with velocity or circle: how long (default: forever)

The root agent (`i` of the first triangle) is driven along the trajectory: after every plant
step its position is the trajectory's at that plant time (its own commands, zero by the law,
are overridden). The followers run the same law, and the formation follows. The position is
a pure function of plant time in Python floats, so the bridge and the twin, calling it at
the same times, place the leader at the same bits.

`LeaderPhases` splits the verdict: while the leader moves, the shape error (the max relative
edge error) and the lag (how much farther the followers' centroid is from the leader than in
the target, length units), mean and max; after it stops, the settling time.
"""

from __future__ import annotations

import math
from typing import Annotated, Optional

from pydantic import Field, model_validator

from swarm.formation.strict_model import Strict

Finite = Annotated[float, Field(allow_inf_nan=False)]
Point = tuple[Finite, Finite]
Speed = Annotated[float, Field(gt=0, allow_inf_nan=False)]


class Waypoint(Strict):
    to: Point = Field(description="`[x, y]`, world frame")
    speed: Speed = Field(description="speed along the leg to it (length/s)")


class Circle(Strict):
    centre: Point = Field(description="`[x, y]`: the leader circles it through its start")
    speed: Speed = Field(description="speed along the circle (length/s), counter-clockwise")


class LeaderConfig(Strict):
    start: float = Field(default=0.0, ge=0, allow_inf_nan=False, description="plant s")
    waypoints: Optional[list[Waypoint]] = Field(default=None, description="legs, in order")
    velocity: Optional[Point] = Field(default=None, description="constant velocity `[vx, vy]`")
    circle: Optional[Circle] = Field(default=None, description="a circle at constant speed")
    duration: Optional[float] = Field(
        default=None,
        gt=0,
        allow_inf_nan=False,
        description="velocity or circle: how long it moves (s); null: until the run ends",
    )

    @model_validator(mode="after")
    def _one_kind(self) -> LeaderConfig:
        kinds = [k for k in ("waypoints", "velocity", "circle") if getattr(self, k) is not None]
        if len(kinds) != 1:
            raise ValueError("give one of waypoints, velocity or circle")
        if self.waypoints is not None and not self.waypoints:
            raise ValueError("waypoints: give at least one")
        if self.waypoints is not None and self.duration is not None:
            raise ValueError(
                "duration: the waypoints say how long; give it with velocity or circle"
            )
        return self


def leader_errors(config, formation) -> list[str]:
    """Checks against the rest of the config: speeds above the plant's limit, a model that
    cannot be driven, a circle centred on the leader."""
    leader = config.leader
    changes = [(k, e) for k, e in enumerate(config.scenario or []) if e.kind == "waypoint"]
    if leader is None and not changes:
        return []
    limit = config.plant.v_max
    speeds = []
    if leader is not None:
        speeds = [("leader.circle.speed", leader.circle.speed)] if leader.circle else []
        if leader.velocity is not None:
            speeds.append(("leader.velocity", math.hypot(*leader.velocity)))
        for k, waypoint in enumerate(leader.waypoints or []):
            speeds.append((f"leader.waypoints[{k}].speed", waypoint.speed))
    for j, change in changes:
        for k, waypoint in enumerate(change.waypoints):
            speeds.append((f"scenario[{j}].waypoints[{k}].speed", waypoint.speed))
    for place, speed in speeds:
        if limit is not None and speed > limit:
            return [f"{place}: {speed:g} is above the plant's speed limit plant.v_max = {limit:g}"]
    if config.plant.model != "single_integrator":
        return [f"leader: not yet: a moving leader with plant.model {config.plant.model}"]
    if leader is not None and leader.circle is not None:
        start = formation.initial_positions()[0][formation.ids.index(root_of(formation))]
        if math.hypot(start[0] - leader.circle.centre[0], start[1] - leader.circle.centre[1]) == 0:
            return ["leader.circle.centre: is the leader's start; a circle needs a radius"]
    return []


def root_of(formation) -> int:
    return next(a for a, role in formation.roles.items() if role.kind == "leader")


class Trajectory:
    """The leader's position at plant time t, from its start `origin`."""

    def __init__(self, leader: LeaderConfig, origin):
        self.start = float(leader.start)
        self.origin = (float(origin[0]), float(origin[1]))
        self.kind = next(k for k in ("waypoints", "velocity", "circle") if getattr(leader, k))
        self.legs = []  # (t_begin, t_end, from, to)
        if self.kind == "waypoints":
            t, here = self.start, self.origin
            for waypoint in leader.waypoints:
                there = (float(waypoint.to[0]), float(waypoint.to[1]))
                length = math.hypot(there[0] - here[0], there[1] - here[1])
                self.legs.append((t, t + length / waypoint.speed, here, there))
                t, here = t + length / waypoint.speed, there
            self.end = t
        else:
            self.end = math.inf if leader.duration is None else self.start + leader.duration
        self.velocity = leader.velocity
        if self.kind == "circle":
            cx, cy = (float(v) for v in leader.circle.centre)
            self.centre = (cx, cy)
            self.radius = math.hypot(self.origin[0] - cx, self.origin[1] - cy)
            self.angle0 = math.atan2(self.origin[1] - cy, self.origin[0] - cx)
            self.omega = leader.circle.speed / self.radius

    def moving(self, t: float) -> bool:
        return self.start <= t < self.end

    def position(self, t: float) -> tuple[float, float]:
        tau = min(t, self.end) - self.start
        if tau <= 0.0:
            return self.origin
        if self.kind == "velocity":
            return (
                self.origin[0] + self.velocity[0] * tau,
                self.origin[1] + self.velocity[1] * tau,
            )
        if self.kind == "circle":
            angle = self.angle0 + self.omega * tau
            cx, cy = self.centre
            return (cx + self.radius * math.cos(angle), cy + self.radius * math.sin(angle))
        t = min(t, self.end)
        for begin, end, here, there in self.legs:
            if t <= end:
                share = 0.0 if end == begin else (t - begin) / (end - begin)
                return (
                    here[0] + (there[0] - here[0]) * share,
                    here[1] + (there[1] - here[1]) * share,
                )
        return self.legs[-1][3]


class Chain:
    """The leader's trajectory with the scenario's waypoint changes: at each change's time it
    leaves the trajectory it is on for the change's legs, from where it is then. Without
    `leader:` it stays until the first change. The same interface as `Trajectory`."""

    def __init__(self, leader: Optional[LeaderConfig], origin, changes):
        still = LeaderConfig(velocity=(0.0, 0.0), duration=None) if leader is None else leader
        first = Trajectory(still, origin)
        if leader is None:
            first.end = first.start  # it never moves before the first change
        self.pieces = [(-math.inf, first)]
        for change in sorted(changes, key=lambda e: e.at):
            here = self.pieces[-1][1].position(change.at)
            legs = LeaderConfig(start=change.at, waypoints=change.waypoints)
            self.pieces.append((change.at, Trajectory(legs, here)))
        moving = [t for _, t in self.pieces if t.end > t.start]
        self.start = moving[0].start if moving else first.start
        self.end = self.pieces[-1][1].end if moving else first.start

    def _at(self, t: float) -> Trajectory:
        for begin, piece in reversed(self.pieces):
            if t >= begin:
                return piece
        return self.pieces[0][1]

    def moving(self, t: float) -> bool:
        return self._at(t).moving(t)

    def position(self, t: float) -> tuple[float, float]:
        return self._at(t).position(t)


def _changes(config) -> list:
    return [e for e in getattr(config, "scenario", None) or [] if e.kind == "waypoint"]


class LeaderDrive:
    """Places the root agent on its trajectory after each plant step (bridge and twin)."""

    def __init__(self, formation):
        self.index = formation.ids.index(root_of(formation))
        origin = formation.initial_positions()[0][self.index]
        config = formation.config
        changes = _changes(config)
        self.trajectory = (
            Chain(config.leader, origin, changes) if changes else Trajectory(config.leader, origin)
        )

    def drive(self, plant, t: float) -> None:
        """`plant`: the bridge's, whose `place(index, x, y)` sets an agent's position."""
        plant.place(self.index, *self.trajectory.position(t))


def _leads(config) -> bool:
    return getattr(config, "leader", None) is not None or bool(_changes(config))


def drive_for(formation) -> Optional[LeaderDrive]:
    return LeaderDrive(formation) if _leads(formation.config) else None


class LeaderPhases:
    """The verdict's `leader` block, from the samples as they come (bounded memory)."""

    def __init__(self, formation):
        import numpy as np

        drive = LeaderDrive(formation)
        self.trajectory = drive.trajectory
        self.index = drive.index
        followers = [k for k in range(formation.n) if k != self.index]
        self.followers = followers
        target = formation.target
        self.target_lag = float(np.hypot(*(target[followers].mean(axis=0) - target[self.index])))
        self.moving_samples = 0
        self.error_sum = self.error_max = 0.0
        self.lag_sum, self.lag_max = 0.0, -math.inf
        self.settled_since: Optional[float] = None
        self.stopped_samples = 0

    def add(self, t: float, p, error: float, converged: bool) -> None:
        import numpy as np

        if self.trajectory.moving(t):
            self.moving_samples += 1
            error = float(error)
            self.error_sum += error
            self.error_max = max(self.error_max, error)
            lag = float(np.hypot(*(p[self.followers].mean(axis=0) - p[self.index])))
            lag -= self.target_lag
            self.lag_sum += lag
            self.lag_max = max(self.lag_max, lag)
        elif t >= self.trajectory.end:
            self.stopped_samples += 1
            if not converged:
                self.settled_since = None
            elif self.settled_since is None:
                self.settled_since = t

    def result(self) -> dict:
        moving = self.moving_samples
        end = self.trajectory.end
        return {
            "start": self.trajectory.start,
            "stop": None if math.isinf(end) else end,
            "moving": {
                "samples": moving,
                "shape_error": None
                if not moving
                else {"mean": self.error_sum / moving, "max": self.error_max},
                "lag": None if not moving else {"mean": self.lag_sum / moving, "max": self.lag_max},
            },
            "settling_time": None
            if self.settled_since is None
            else max(0.0, self.settled_since - end),
        }


def phases_for(formation) -> Optional[LeaderPhases]:
    return LeaderPhases(formation) if _leads(formation.config) else None
