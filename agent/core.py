"""One agent: role, law, newest measurement, schedule and statistics.

`Agent` is independent of the process around it: `swarm agent` runs one, and
several can share a process (each with its own bus, keys, schedule and
liveliness), so they stay interchangeable. Drive it with

- `sensed(now)` whenever its bus signals a measurement, and `tick(now)` at each
  deadline of `agent.schedule` (wall clock; `run_wall` does both), or
- `on_tick(payload)` for each lockstep tick the bridge publishes.

Wall clock: a new measurement starts a tick at once (at most one tick per
`MIN_SPACING` periods). The bridge measures at `rate_hz`, so in steady state the
agent ticks at that rate, each tick right after its measurement. When none comes,
a tick would only repeat the command the bridge already holds until the held
measurement goes stale. So the first deadline comes half a period after that, and
from there the agent ticks at `rate_hz`, commanding zero, until measurements return
(docs/running.md, "When a wall-clock agent ticks").

Each tick it takes the newest measurement (older or malformed ones are dropped and
counted), commands zero while that measurement is older than `stale_after` (or
before there is one) or while a parent it needs is out of sensor range (listed in
the measurement's `unseen`, docs/realism.md), otherwise applies its law in its own
frame, and publishes the command; every ~1 s of its clock it publishes its statistics.
"""

from __future__ import annotations

import math
from typing import Optional

from swarm.agent.agent_bus import AgentBus
from swarm.agent.law import agent_law
from swarm.formation.graph import Formation
from swarm.runtime.clock import FixedRateSchedule
from swarm.runtime.messages import (
    VERSION,
    DecodedSense,
    DecodedTick,
    DecodeError,
    EncodeError,
    Status,
    decode_sense,
    decode_tick,
    encode_cmd,
    encode_status,
)

DEADLINE_SLACK = 0.5  # periods past going stale before a deadline tick
MIN_SPACING = 0.25  # periods between two ticks at least, however fast measurements come
# Lockstep ages are differences of float sums of plant steps: a measurement exactly
# `stale_after` old must not count as stale on some ticks and fresh on others.
STALE_TOLERANCE = 1e-9  # s
MAX_PER_TICK = 64  # lockstep: measurements taken at most per tick (the bus holds fewer)


class Agent:
    def __init__(
        self,
        formation: Formation,
        agent_id: int,
        bus: AgentBus,
        *,
        lockstep: bool = False,
        start: Optional[float] = 0.0,
    ):
        if agent_id not in formation.roles:
            raise ValueError(
                f"agent {agent_id} is not in formation {formation.config.name!r} "
                f"(ids run 1..{formation.n})"
            )
        config = formation.config
        self.config = config
        self.id = agent_id
        self.role = formation.roles[agent_id]
        self.parents = self.role.parents
        self.law = agent_law(config, self.role)
        self.bus = bus
        self.lockstep = lockstep
        self.stale_after = config.stale_after
        # start=None (wall clock): no ticks until the first measurement arrives (`sensed`).
        self.schedule = FixedRateSchedule(config.rate_hz, math.inf if start is None else start)
        self.started = start is not None
        self.origin = 0.0 if start is None else start  # wall clock: commands' `t` counts from here
        self.earliest = -math.inf  # wall clock: no tick before this
        self.held_for_tick = False  # wall clock: the next deadline is for a held measurement
        self.measured_ticks = 0
        self.status_every = max(1, round(config.rate_hz))  # ticks, about one second

        self.sense: Optional[DecodedSense] = None
        self.seen_at = -math.inf  # wall mode: when the held measurement was first seen
        self.last_t = 0.0
        self.ticks = 0
        self.stale_ticks = 0
        self.waiting_ticks = 0
        self.blind_ticks = 0  # a parent out of sensor range: held still
        self.malformed = 0
        self.received = 0
        self.ignored_old = 0
        self.sent = 0

    # ---- measurements -----------------------------------------------------------------------

    def offer(self, payload: bytes, seen_at: float, now_plant: Optional[float] = None) -> bool:
        """Consider one measurement payload; keep it if it is newer than the held one.

        Malformed payloads (including ones that lack a neighbour this agent's law
        needs) are dropped and counted. An older `seq` is ignored unless the held
        measurement has gone stale (the bridge restarted and counts from 0 again).
        """
        if type(payload) is DecodedSense:  # decoded already, by a bus of another encoding (ROS 2)
            sense = payload
        else:
            try:
                sense = decode_sense(payload)
            except DecodeError:
                self.malformed += 1
                return False
        rel = sense.rel
        for parent in self.parents:
            if parent not in rel and parent not in sense.unseen:
                self.malformed += 1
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
            age = now_plant - self.sense.t
            # A tick earlier than the held measurement comes from a new bridge, whose clock
            # started again: the held measurement is of another run's plant.
            return math.inf if age < -STALE_TOLERANCE else age
        return now - self.seen_at

    def _stale(self, now: float, now_plant: Optional[float]) -> bool:
        return self._too_old(self._age(now, now_plant))

    def _too_old(self, age: float) -> bool:
        return age > self.stale_after + STALE_TOLERANCE

    # ---- ticks ------------------------------------------------------------------------------

    def sensed(self, now: float, batch=None) -> bool:
        """Wall clock: the bus signalled a measurement. If it is new, tick now (or at
        `earliest`, if the last tick was too recent) and put the next deadline where it
        goes stale (`stale_after`, at least a period, plus `DEADLINE_SLACK` periods after
        its arrival). Returns whether the deadline moved.

        `batch` (an `agent.batch.LawBatch`): a host's pass; the tick's law and command
        are left to it (`LawBatch.flush`), computed with the other agents of the pass.
        The tick's lateness runs from this agent's own arrival to `now`, the pass's start.
        """
        payload = self.bus.take_sense()
        if payload is None:
            return False
        arrived_at = self._arrival(now)
        if not self.offer(payload, seen_at=arrived_at):
            return False
        if not self.started:
            self.started = True
            self.origin = arrived_at
        if now < self.earliest:
            self.schedule.rephase(self.earliest)  # a deadline tick then uses it
            self.held_for_tick = True
            return True
        self.held_for_tick = False
        if (
            now >= self.schedule.next_deadline
        ):  # stalled past a deadline: late, and skipped ones count
            self.schedule.begin_tick(now)
        else:
            self.schedule.note_tick(now - max(arrived_at, self.earliest))
        self.measured_ticks += 1
        self._wall_act(now, batch)
        self.schedule.rephase(self._quiet_until())
        return True

    def _quiet_until(self) -> float:
        """Wall clock: the first deadline after the held measurement's arrival (`seen_at`),
        when it goes stale (`stale_after`, at least a period, plus `DEADLINE_SLACK` periods):
        until then a tick would only repeat the command the bridge holds."""
        period = self.schedule.period
        return self.seen_at + max(self.stale_after, period) + DEADLINE_SLACK * period

    def tick(self, now: float, batch=None) -> None:
        """A wall-clock tick at a deadline: `now` >= `schedule.next_deadline`, same clock."""
        self.schedule.begin_tick(now)
        # A tick late by more than (1 - MIN_SPACING) periods (its thread got its turn late
        # on a loaded machine) has the next deadline closer than MIN_SPACING periods: that
        # one is skipped too, as an overrun, or the two ticks would come closer than the
        # protocol allows (docs/protocol.md, "Wall-clock timing").
        self.schedule.skip_before(now + MIN_SPACING * self.schedule.period)
        payload = self.bus.take_sense()
        if payload is not None:
            self.offer(payload, seen_at=self._arrival(now))
        self._wall_act(now, batch)
        if self.held_for_tick:
            # The tick a measurement that came too soon waited for (`sensed`): the next one
            # is where that measurement goes stale, as after a tick on its arrival, not a
            # period later, which would repeat the same command (docs/protocol.md,
            # "Wall-clock timing").
            self.held_for_tick = False
            self.schedule.rephase(max(self._quiet_until(), self.schedule.next_deadline))

    def _arrival(self, now: float) -> float:
        arrived_at = self.bus.sense_arrived_at
        return now if arrived_at is None else min(arrived_at, now)

    def _wall_act(self, now: float, batch=None) -> None:
        self.earliest = now + MIN_SPACING * self.schedule.period
        self._act(self.ticks, max(0.0, now - self.origin), self._age(now, None), batch)

    def on_tick(self, payload: bytes) -> None:
        """One lockstep tick: answer it with a command computed from the newest measurement."""
        if type(payload) is DecodedTick:  # decoded already, by a bus of another encoding (ROS 2)
            tick = payload
        else:
            try:
                tick = decode_tick(payload)
            except DecodeError:
                self.malformed += 1
                return
        self.answer_tick(tick)

    def answer_tick(self, tick, batch=None) -> None:
        """One decoded lockstep tick (`batch`: a host's pass, as in `sensed`)."""
        t = tick.t
        take = self.bus.take_sense
        # every measurement since the last tick; `offer` keeps the newest
        for _ in range(MAX_PER_TICK):
            measurement = take()
            if measurement is None:
                break
            self.offer(measurement, t, t)
        self._act(tick.tick, t, self._age(t, t), batch)

    def _act(self, seq: int, t: float, age: float, batch=None) -> None:
        lawful = self._count_tick(t, age)
        sense = self.sense
        if batch is not None:
            batch.add(self, seq, t, lawful)  # computed and sent with the pass's others
            return
        if lawful:
            ux, uy = self.law(sense.rel)
        else:
            ux = uy = 0.0
        self.send(seq, t, ux, uy, sense)

    def _count_tick(self, t: float, age: float) -> bool:
        """Count one tick; whether its law applies (else it commands zero)."""
        self.ticks += 1
        self.last_t = t
        sense = self.sense
        if sense is None:
            self.waiting_ticks += 1
            return False
        if self._too_old(age):
            self.stale_ticks += 1
            return False
        if sense.unseen and any(parent in sense.unseen for parent in self.parents):
            self.blind_ticks += 1  # without a parent the law has nothing to act on: hold still
            return False
        return True

    def send(
        self,
        seq: int,
        t: float,
        ux: float,
        uy: float,
        sense: Optional[DecodedSense],
        owing: Optional[list] = None,
        more: bool = False,
    ) -> None:
        """Publish the command of tick `seq`, computed from `sense`; count it, and about
        once a second publish the statistics. `owing` (a host's pass): the status is left
        to the caller, this agent appended to the list, so that it goes out after every
        command of the pass (`agent/batch.py`); nothing of the agent changes in between,
        so it is the same status. `more`: other commands of the pass follow at once
        (`AgentBus.publish_cmd`)."""
        sense_seq = None if sense is None else sense.seq
        try:
            message = encode_cmd(seq, t, ux, uy, sense_seq)
        except EncodeError:  # a blown-up measurement: command zero rather than garbage
            ux = uy = 0.0
            message = encode_cmd(seq, t, 0.0, 0.0, sense_seq)
        self.bus.publish_cmd(message, (ux, uy), more=more)
        self.sent += 1
        if self.status_due():
            if owing is None:
                self.publish_status()
            else:
                owing.append(self)

    # ---- statistics -------------------------------------------------------------------------

    def status_due(self) -> bool:
        """Whether this tick publishes the statistics: every `status_every` ticks (about a
        second), each agent at its own tick of them (its id's), so that a swarm's statuses
        do not all fall due in one tick (docs/protocol.md, "The status message")."""
        return (self.ticks - self.id) % self.status_every == 0

    def status(self, final: bool = False) -> Status:
        stats = self.schedule.stats
        return Status(
            v=VERSION,
            id=self.id,
            t=self.last_t,
            mode="lockstep" if self.lockstep else "wall",
            ticks=self.ticks,
            overruns=stats.overruns,
            late_ticks=stats.late_ticks,
            max_lateness_us=stats.max_lateness * 1e6,
            stale_ticks=self.stale_ticks,
            waiting_ticks=self.waiting_ticks,
            malformed=self.malformed,
            received=self.received,
            sent=self.sent,
            final=final,
            measured_ticks=self.measured_ticks,
            lateness_hist=tuple(stats.histogram),
            blind_ticks=self.blind_ticks,
            overwritten=getattr(self.bus, "overwritten", 0),
        )

    def publish_status(self, final: bool = False) -> None:
        self.bus.publish_status(encode_status(self.status(final)), final=final)
