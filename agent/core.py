"""One agent: role, law, newest measurement, schedule and statistics.

`Agent` is independent of the process around it: `swarm agent` runs one, and
several can share a process (each with its own bus, keys, schedule and
liveliness), so they stay interchangeable. Drive it with

- `tick(now)` at each deadline of `agent.schedule` (wall clock; `run_wall` does it), or
- `on_tick(payload)` for each lockstep tick the bridge publishes.

Each tick it takes the newest measurement (older or malformed ones are dropped and
counted), commands zero while that measurement is older than `stale_after` (or
before there is one), otherwise applies its law in its own frame, and publishes
the command; every ~1 s of its clock it publishes its statistics.
"""

from __future__ import annotations

import math
from typing import Optional

from agent.bus import AgentBus
from agent.law import make_local_law
from formation.graph import Formation
from runtime.clock import FixedRateSchedule
from runtime.messages import (
    DecodeError,
    EncodeError,
    Sense,
    Status,
    decode_sense,
    decode_tick,
    encode_cmd,
    encode_status,
)


ANCHOR_MARGIN = 0.002  # s between a measurement's arrival and the tick that uses it
# Lockstep ages are differences of float sums of plant steps: a measurement exactly
# `stale_after` old must not count as stale on some ticks and fresh on others.
STALE_TOLERANCE = 1e-9  # s


class Agent:
    def __init__(self, formation: Formation, agent_id: int, bus: AgentBus, *,
                 lockstep: bool = False, start: Optional[float] = 0.0):
        if agent_id not in formation.roles:
            raise ValueError(f"agent {agent_id} is not in formation {formation.config.name!r} "
                             f"(ids run 1..{formation.n})")
        config = formation.config
        self.id = agent_id
        self.role = formation.roles[agent_id]
        self.parents = self.role.parents
        self.law = make_local_law(self.role, config.K, config.kappa, config.v_max)
        self.bus = bus
        self.lockstep = lockstep
        self.stale_after = config.stale_after
        # start=None: the schedule is anchored when the first measurement arrives (`anchor`).
        self.schedule = FixedRateSchedule(config.rate_hz, 0.0 if start is None else start)
        self.anchored = start is not None
        self.status_every = max(1, round(config.rate_hz))  # ticks, about one second

        self.sense: Optional[Sense] = None
        self.seen_at = -math.inf  # wall mode: when the held measurement was first seen
        self.last_t = 0.0
        self.ticks = 0
        self.stale_ticks = 0
        self.waiting_ticks = 0
        self.malformed = 0
        self.received = 0
        self.ignored_old = 0
        self.sent = 0
        self.last_error: Optional[str] = None  # the latest DecodeError text, for logs

    # ---- measurements -----------------------------------------------------------------------

    def offer(self, payload: bytes, seen_at: float, now_plant: Optional[float] = None) -> bool:
        """Consider one measurement payload; keep it if it is newer than the held one.

        Malformed payloads (including ones that lack a neighbour this agent's law
        needs) are dropped and counted. An older `seq` is ignored unless the held
        measurement has gone stale (the bridge restarted and counts from 0 again).
        """
        try:
            sense = decode_sense(payload)
        except DecodeError as error:
            self.malformed += 1
            self.last_error = str(error)
            return False
        for parent in self.parents:
            if parent not in sense.rel:
                self.malformed += 1
                self.last_error = f"sense: rel lacks neighbour {parent}"
                return False
        held = self.sense
        if held is not None and sense.seq <= held.seq and not self._stale(seen_at, now_plant):
            self.ignored_old += 1
            return False
        self.sense = sense
        self.seen_at = seen_at
        self.received += 1
        return True

    def _age(self, now: float, now_plant: Optional[float]) -> float:
        if self.sense is None:
            return math.inf
        if now_plant is not None:  # lockstep: both times on the bridge's virtual clock
            return now_plant - self.sense.t
        return now - self.seen_at

    def _stale(self, now: float, now_plant: Optional[float]) -> bool:
        return self._too_old(self._age(now, now_plant))

    def _too_old(self, age: float) -> bool:
        return age > self.stale_after + STALE_TOLERANCE

    # ---- ticks ------------------------------------------------------------------------------

    def anchor(self, payload: bytes, now: float) -> bool:
        """Before the first tick: take the first measurement, seen at `now`, and put the
        deadlines `ANCHOR_MARGIN` after it.

        The bridge measures at `rate_hz` too, so every later measurement then arrives just
        before a tick instead of at a random phase: that phase would add up to a whole
        period of delay, which the quartic law does not always survive (README, "Why agents
        anchor their schedule").
        Returns whether the agent is anchored now (a malformed first payload is not enough).
        """
        if self.anchored:
            raise RuntimeError("anchor: the schedule already has its start")
        self.offer(payload, seen_at=now)
        if self.sense is None:
            return False
        margin = min(ANCHOR_MARGIN, self.schedule.period / 4)
        self.schedule = FixedRateSchedule(self.schedule.rate_hz, now + margin)
        self.anchored = True
        return True

    def tick(self, now: float) -> None:
        """One wall-clock tick at `now` (>= `schedule.next_deadline`), same clock as `start`."""
        seq = self.schedule.index
        self.schedule.begin_tick(now)
        payload = self.bus.take_sense()
        if payload is not None:
            self.offer(payload, seen_at=now)
        self._act(seq, max(0.0, now - self.schedule.start), self._age(now, None))

    def on_tick(self, payload: bytes) -> None:
        """One lockstep tick: answer it with a command computed from the newest measurement."""
        try:
            tick = decode_tick(payload)
        except DecodeError as error:
            self.malformed += 1
            self.last_error = str(error)
            return
        measurement = self.bus.take_sense()
        if measurement is not None:
            self.offer(measurement, seen_at=tick.t, now_plant=tick.t)
        self._act(tick.tick, tick.t, self._age(tick.t, tick.t))

    def _act(self, seq: int, t: float, age: float) -> None:
        self.ticks += 1
        self.last_t = t
        sense = self.sense
        if sense is None:
            self.waiting_ticks += 1
            ux = uy = 0.0
        elif self._too_old(age):
            self.stale_ticks += 1
            ux = uy = 0.0
        else:
            ux, uy = self.law(sense.rel)
        try:
            message = encode_cmd(seq, t, ux, uy, None if sense is None else sense.seq)
        except EncodeError as error:  # a blown-up measurement: command zero rather than garbage
            self.last_error = str(error)
            message = encode_cmd(seq, t, 0.0, 0.0, None if sense is None else sense.seq)
        self.bus.publish_cmd(message)
        self.sent += 1
        if self.ticks % self.status_every == 0:
            self.publish_status()

    # ---- statistics -------------------------------------------------------------------------

    def status(self, final: bool = False) -> Status:
        stats = self.schedule.stats
        return Status(
            v=1, id=self.id, t=self.last_t, mode="lockstep" if self.lockstep else "wall",
            ticks=self.ticks, overruns=stats.overruns, late_ticks=stats.late_ticks,
            max_lateness_us=stats.max_lateness * 1e6, stale_ticks=self.stale_ticks,
            waiting_ticks=self.waiting_ticks, malformed=self.malformed, received=self.received,
            sent=self.sent, final=final,
        )

    def publish_status(self, final: bool = False) -> None:
        self.bus.publish_status(encode_status(self.status(final)))
