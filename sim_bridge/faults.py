"""Fault injection: every sense and cmd message of the bridge passes through here.

Pure (numpy + stdlib) and clock-free: the caller passes `now` in plant time, so
delays mean the same thing in wall-clock and lockstep mode.

    injector = FaultInjector(config.faults, agents=formation.ids, seed=config.seed)
    for delivery in injector.submit(agent, "sense", msg, now):   # [] when lost
        ...                                                       # scheduled copies
    for delivery in injector.due(now):                            # what to hand on now
        publish(delivery.msg)
    for record in injector.take_faults():                         # for /faults
        recorder.fault(record, record["t"])

Each link (agent, direction) has its own random stream, seeded from (seed,
agent, direction), so what happens on one link does not depend on how messages
of other links interleave with it (which varies between runs in wall-clock mode).
The streams, their order of use and each message's fate belong to
`formation.fault_streams`, shared with the offline twin (`formation.twin`).
"""

from __future__ import annotations

import heapq
import itertools
from dataclasses import dataclass, field
from typing import Any, Iterable, Optional

import msgspec
import numpy as np

from swarm.formation.fault_streams import (
    TIME_EPS,
    LinkStream,
    fault_seed,
    is_trivial,
    link_rng,
    window_faults,
    window_rng,
)
from swarm.formation.faults_config import DIRECTIONS, Direction, FaultsConfig, LinkFaults


@dataclass(slots=True)  # not frozen: a frozen __init__ costs more, and there is one per message
class Delivery:
    """One scheduled hand-over of a message (a duplicate is a second Delivery); read-only by convention."""

    agent: int
    direction: Direction
    msg: Any
    sent_at: float
    deliver_at: float
    tag: Optional[str]  # None: on time; "delay"; "duplicate"

    @property
    def age(self) -> float:
        return self.deliver_at - self.sent_at


@dataclass
class LinkCounts:
    dropped: int = 0
    delivered: int = 0  # scheduled deliveries, duplicates included


@dataclass
class _Link:
    faults: LinkFaults
    stream: LinkStream
    last_deliver_at: float = -np.inf
    counts: LinkCounts = field(default_factory=LinkCounts)

    @property
    def trivial(self) -> bool:
        return is_trivial(self.faults)


def seq_of(msg: Any) -> Optional[int]:
    if isinstance(msg, (bytes, bytearray, memoryview)):
        return None
    if isinstance(msg, dict):
        return msg.get("seq")
    return getattr(msg, "seq", None)


def message_record(
    msg: Any, sent_at: float, delivered_at: Optional[float], fault: Optional[str]
) -> dict:
    """The recorded form of a sense/cmd message: the message plus its fate and age."""
    if isinstance(msg, dict):
        record = dict(msg)
    elif isinstance(msg, msgspec.Struct):  # what decode_sense and decode_cmd give
        record = msgspec.to_builtins(msg)
    elif hasattr(msg, "model_dump"):
        record = msg.model_dump(mode="json")
    else:
        raise TypeError(f"cannot record a message of type {type(msg).__name__}")
    record["sent_at"] = sent_at
    record["delivered_at"] = delivered_at
    record["age"] = None if delivered_at is None else delivered_at - sent_at
    record["fault"] = fault
    return record


class FaultInjector:
    def __init__(
        self, faults: FaultsConfig, agents: Iterable[int], seed: int = 0, windows: Iterable = ()
    ):
        """`windows`: a scenario's fault windows, (index, rule, start, end) each
        (formation/fault_streams.py `fault_windows`): in [start, end) the rule is on, for the
        links it matches, each on a stream of its own."""
        self.config = faults
        self.agents = list(agents)
        self.seed = fault_seed(faults, seed)
        self._links: dict[tuple[int, Direction], _Link] = {}
        for agent in self.agents:
            for direction in DIRECTIONS:
                link_faults = faults.link(agent, direction)
                stream = LinkStream(link_faults, link_rng(self.seed, agent, direction))
                self._links[(agent, direction)] = _Link(faults=link_faults, stream=stream)
        # link -> [(start, end, its _Link in the window)]; a window shares the link's counts
        # and its last delivery time (a link is one pipe, whatever its faults are)
        self._windows: dict[tuple[int, Direction], list] = {}
        for index, rule, start, end in windows:
            for agent in self.agents:
                for direction in DIRECTIONS:
                    if not rule.matches(agent, direction):
                        continue
                    base = self._links[(agent, direction)]
                    link_faults = window_faults(faults, rule, agent, direction)
                    stream = LinkStream(link_faults, window_rng(self.seed, agent, direction, index))
                    window = _Link(faults=link_faults, stream=stream, counts=base.counts)
                    self._windows.setdefault((agent, direction), []).append((start, end, window))
        self._queue: list[tuple[float, int, Delivery]] = []
        self._order = itertools.count()
        # No faults anywhere: everything is due the moment it is sent, so a plain FIFO
        # replaces the heap and no message needs a fate drawn (the common, large-swarm case).
        # (a `kind: link` outage cuts a peer link: formation.exchange.PeerChannel's, not ours)
        self._outages = [o for o in faults.outages if o.kind != "link"]
        self._passthrough = (
            not self._outages
            and not self._windows
            and all(link.trivial for link in self._links.values())
        )
        self._fifo: list[Delivery] = []
        self._counts_of = {  # direction -> agent -> its link's counts, for `handed_on`
            direction: {agent: self._links[(agent, direction)].counts for agent in self.agents}
            for direction in DIRECTIONS
        }
        self._faults: list[dict] = []
        # Outage phases already announced: 0 none, 1 start, 2 end.
        self._outage_phase = [0] * len(self._outages)
        self._seq: Optional[int] = None  # of the message being submitted

    # -- the message path ---------------------------------------------------

    def submit(
        self, agent: int, direction: Direction, msg: Any, now: float, seq: Optional[int] = None
    ) -> list[Delivery]:
        """Decide the fate of one message sent at `now`; queue and return its deliveries.

        `msg` is opaque (a dict, a model, raw bytes); `seq` names it in fault
        records and defaults to `msg["seq"]` or `msg.seq`.
        """
        link = self._links.get((agent, direction))
        if link is None:
            raise KeyError(f"no link for agent {agent!r}, direction {direction!r}")
        if self._passthrough:
            link.counts.delivered += 1
            delivery = Delivery(agent, direction, msg, now, now, None)
            self._fifo.append(delivery)
            return [delivery]
        self._seq = seq if seq is not None else seq_of(msg)
        if any(outage.covers(agent, direction, now) for outage in self._outages):
            return self._drop(link, agent, direction, msg, now, "outage")
        windows = self._windows.get((agent, direction))
        if windows:
            for start, end, window in windows:
                if start <= now < end:
                    window.last_deliver_at = link.last_deliver_at
                    try:
                        return self._fate(window, agent, direction, msg, now)
                    finally:
                        link.last_deliver_at = window.last_deliver_at
        return self._fate(link, agent, direction, msg, now)

    def _fate(self, link: _Link, agent, direction, msg, now) -> list[Delivery]:
        if link.trivial:
            return [self._schedule(link, agent, direction, msg, now, now, None)]

        fate = link.stream.next_fate()
        if fate.lost:
            return self._drop(link, agent, direction, msg, now, fate.cause)

        deliveries = [self._delayed(link, agent, direction, msg, now, fate.delay_s, None)]
        if fate.duplicate:
            copy = self._delayed(
                link, agent, direction, msg, now, fate.duplicate_delay_s, "duplicate"
            )
            self._note(now, "duplicate", agent, direction, msg, delay=copy.age)
            deliveries.append(copy)
        return deliveries

    def due(self, now: float) -> list[Delivery]:
        """Every queued delivery whose time has come, in delivery order."""
        if self._passthrough:
            ready, self._fifo = self._fifo, []
            return ready
        self._announce_outages(now)
        ready = []
        while self._queue and self._queue[0][0] <= now + TIME_EPS:
            ready.append(heapq.heappop(self._queue)[2])
        return ready

    @property
    def passthrough(self) -> bool:
        """No faults anywhere: every message is handed on as it is submitted."""
        return self._passthrough

    def handed_on(self, direction: Direction, agents: Iterable[int]) -> None:
        """Count one message per agent of `agents` that the caller handed on itself, without
        `submit` and `due`, as `passthrough` allows (what `submit` would have counted)."""
        if not self._passthrough:
            raise RuntimeError("handed_on: only without faults; else every message is submitted")
        counts = self._counts_of[direction]
        for agent in agents:
            counts[agent].delivered += 1

    @property
    def pending(self) -> int:
        return len(self._queue) + len(self._fifo)

    # -- what happened ------------------------------------------------------

    def take_faults(self) -> list[dict]:
        """The fault records since the last call, oldest first, for `/faults`."""
        records, self._faults = self._faults, []
        return records

    def counts(self, agent: int, direction: Direction) -> LinkCounts:
        return self._links[(agent, direction)].counts

    # -- internals ----------------------------------------------------------

    def _delayed(self, link, agent, direction, msg, now, seconds, tag) -> Delivery:
        delay = link.faults.delay
        deliver_at = now + seconds
        if delay is not None and not delay.reorder:
            deliver_at = max(deliver_at, link.last_deliver_at)
        if deliver_at > now and tag is None:
            self._note(now, "delay", agent, direction, msg, delay=deliver_at - now)
            tag = "delay"
        return self._schedule(link, agent, direction, msg, now, deliver_at, tag)

    def _schedule(self, link, agent, direction, msg, now, deliver_at, tag) -> Delivery:
        link.last_deliver_at = max(link.last_deliver_at, deliver_at)
        link.counts.delivered += 1
        delivery = Delivery(agent, direction, msg, now, deliver_at, tag)
        heapq.heappush(self._queue, (deliver_at, next(self._order), delivery))
        return delivery

    def _drop(self, link, agent, direction, msg, now, cause) -> list[Delivery]:
        link.counts.dropped += 1
        self._note(now, "drop", agent, direction, msg, cause=cause)
        return []

    def _note(self, t, kind, agent, direction, msg, **extra) -> None:
        record = {"t": t, "kind": kind, "agent": agent, "direction": direction, "seq": self._seq}
        record.update(extra)
        self._faults.append(record)

    def _announce_outages(self, now: float) -> None:
        for index, outage in enumerate(self._outages):
            phase = self._outage_phase[index]
            if phase == 2:
                continue
            agents = self.agents if outage.agent == "*" else [outage.agent]
            if phase == 0 and now + TIME_EPS >= outage.start:
                for agent in agents:
                    self._faults.append(self._outage_record(outage, agent, "start", outage.start))
                phase = self._outage_phase[index] = 1
            if phase == 1 and now + TIME_EPS >= outage.end:
                for agent in agents:
                    self._faults.append(self._outage_record(outage, agent, "end", outage.end))
                self._outage_phase[index] = 2

    @staticmethod
    def _outage_record(outage, agent, phase, t) -> dict:
        return {
            "t": t,
            "kind": "outage",
            "agent": agent,
            "direction": outage.direction,
            "seq": None,
            "outage": outage.kind,
            "phase": phase,
        }
