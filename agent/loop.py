"""The wall-clock loop that runs `Agent`s (lockstep agents answer the bridge's ticks
instead: agent/driver.py).

It takes a list of agents so that one process can host many; each agent keeps
its own schedule.
"""

from __future__ import annotations

import heapq
import math
import queue
import sys
import threading
import time
from functools import partial
from typing import Callable, Optional, Protocol, Sequence

from swarm.agent.core import Agent

STOP_CHECK = 0.2  # s between checks of the stop flag, at most
# A host's two Python threads, zenoh's receive thread (storing arrivals) and this loop
# (its puts release the GIL), hand the GIL back and forth all through a burst. A thread
# that asks for it back behind one that keeps taking it waits Python's switch interval,
# 5 ms by default: a quarter of a 50 Hz period, for one command's put. 0.2 ms bounds
# that wait (max_hosted_agents_50hz, benchmarks/README.md), for the host's lifetime.
HANDOVER_SWITCH_S = 2e-4
# A host whose buses are polled (`ZenohAgentBus(polled=True)`) looks into every agent's
# ring this often: 50 agents' empty rings cost ~15 µs of a 1 ms period, and an arrival
# waits at most this long for its pass (benchmarks/README.md, "The agent's CPU per tick").
POLL_S = 1e-3
# A polled host's sweep looks into its rings this many at a time, and ticks what each
# group found as a pass of its own, its commands put (one zenoh batch) before the next
# group is polled. One pass over all a host's rings held the first agents' commands until
# the last of hundreds were computed, and counted every measurement as arrived at the
# sweep's start, so a sweep preempted for 2 ms made hundreds of ticks late at once
# (benchmarks/README.md, "Hosts that keep the rate").
POLL_CHUNK = 32


class Stop(Protocol):  # runtime.signals.StopFlag, or a threading.Event
    def is_set(self) -> bool: ...
    def wait(self, timeout: float) -> bool: ...


def run_wall(
    agents: Sequence[Agent],
    stop: Stop,
    clock: Callable[[], float] = time.monotonic,
    on_delivery: Optional[bool] = None,
) -> None:
    """Announce every agent, then tick each on its measurements' arrivals (`Agent.sensed`)
    and at its deadlines (`Agent.tick`) until `stop` is set (checked at least every 0.2 s).

    `on_delivery` (the default for a lone agent): an arrival ticks its agent right on the
    thread that delivers it (the bus's notifier: zenoh's receive thread for
    `ZenohAgentBus`), as an echo would answer. Handing the measurement over to another
    thread would cost two thread wake-ups a tick and start the tick only once the
    scheduler runs that thread, behind every other process woken by the same burst of
    measurements. This thread then serves only the deadlines. A lock per agent keeps the
    two from ticking it at once, and once this returns no arrival ticks any more (the
    final status comes after).

    Otherwise (a host's agents) the notifiers put an agent's index on a queue, which this
    thread waits on until the earliest deadline, so the receive thread only stores and a
    burst of arrivals is served in one wake-up, while zenoh goes on receiving. Each
    wake-up takes every arrival queued by then as one pass (`agent/batch.py`): each
    agent's own tick, then all their laws at once and their commands one after another.
    Every tick of a pass starts at the pass's start, so an agent's lateness is counted
    from its own measurement's arrival to that start, not behind its siblings' ticks.

    A host whose buses are all polled (`bus.polled`: zenoh holds each agent's newest
    measurements in a ring of its own, and its receive thread runs no Python) has no
    notifiers: this thread sweeps over every ring each `POLL_S`, `POLL_CHUNK` rings at a
    time, and takes what each group found as one pass (each measurement as arrived at
    its group's poll), so the first commands of a burst leave while the later agents
    are still being polled; the statuses that fell due go out after the whole sweep.
    """
    from swarm.agent.batch import LawBatch, batchable
    from swarm.runtime.wake_queue import WakeQueue

    if on_delivery is None:
        on_delivery = len(agents) == 1
    batch = LawBatch(agents) if not on_delivery and batchable(agents) else None
    polled = batch is not None and all(getattr(agent.bus, "polled", False) for agent in agents)
    # not a queue.SimpleQueue: its timed get can outlive its timeout for good once a
    # signal handler ran in it, and this loop would never see the stop its SIGTERM set
    # (runtime/wake_queue.py)
    wakeups: WakeQueue[Optional[int]] = WakeQueue()
    locks = [threading.Lock() for _ in agents]
    stopped = [False]
    failure: list[BaseException] = []
    # Each agent has one live heap entry, at `queued[index]`, never later than its deadline.
    # An arrival moves a deadline later almost every tick; the entry then stays and is
    # re-queued when it comes up, so the heap sees about one push per `stale_after`, not
    # one per tick. Only a deadline moved earlier gets a new entry (the old one is skipped).
    queued = [math.inf] * len(agents)

    def arrived(index: int) -> None:  # on the bus's thread
        if not on_delivery:
            wakeups.put(index)
            return
        agent = agents[index]
        try:
            with locks[index]:
                if stopped[0]:
                    return
                moved = agent.sensed(clock())
                earlier = moved and agent.schedule.next_deadline < queued[index]
        except Exception as error:  # a bug, not a message: the loop re-raises it
            failure.append(error)
            wakeups.put(None)
            return
        if earlier:
            wakeups.put(index)  # the loop queues the new deadline

    for index, agent in enumerate(agents):
        queued[index] = agent.schedule.next_deadline
        # a host's receive thread only queues the index: one Python call an arrival
        notify = (
            (lambda index=index: arrived(index)) if on_delivery else partial(wakeups.put, index)
        )
        if not polled:
            agent.bus.on_sense(notify)
        agent.bus.announce()
    deadlines = [(deadline, index) for index, deadline in enumerate(queued) if deadline < math.inf]
    heapq.heapify(deadlines)

    def queue_deadline(index: int) -> None:
        with locks[index]:
            deadline = queued[index] = agents[index].schedule.next_deadline
        if deadline < math.inf:
            heapq.heappush(deadlines, (deadline, index))

    def sensed(index: int) -> bool:
        """Tick on a handed-over arrival; whether the deadline moved earlier."""
        agent = agents[index]
        with locks[index]:
            return agent.sensed(clock()) and agent.schedule.next_deadline < queued[index]

    def sensed_pass(first: int) -> None:
        """One pass over `first` and every other arrival queued by now."""
        burst = {first: None}
        while True:
            try:
                more = wakeups.get_nowait()
            except queue.Empty:
                break
            if more is not None:
                burst[more] = None
        pass_over(burst)

    def pass_over(burst) -> None:
        """One pass over the agents `burst` (indices), each with a new arrival."""
        now = clock()
        moved = []
        for index in burst:
            agent = agents[index]
            with locks[index]:
                if agent.sensed(now, batch) and agent.schedule.next_deadline < queued[index]:
                    moved.append(index)
        batch.flush()
        for index in moved:
            queue_deadline(index)

    def deadline_pass() -> None:
        """One pass over every agent whose deadline has come."""
        now = clock()
        due = []
        while deadlines and deadlines[0][0] <= now:
            deadline, index = heapq.heappop(deadlines)
            if deadline != queued[index]:
                continue  # superseded by an earlier one
            agent = agents[index]
            with locks[index]:
                if agent.schedule.next_deadline <= now:
                    agent.tick(now, batch)
            due.append(index)
        if due:
            batch.flush()
            for index in due:
                queue_deadline(index)

    switch = sys.getswitchinterval()
    if not on_delivery:
        sys.setswitchinterval(HANDOVER_SWITCH_S)
    try:
        if polled:
            polls = list(enumerate(agent.bus.poll for agent in agents))
            groups = [
                polls[start : start + POLL_CHUNK] for start in range(0, len(polls), POLL_CHUNK)
            ]
            batch.defer_statuses = True  # after the sweep's commands, not between them
            while not stop.is_set():
                for group in groups:
                    now = clock()
                    burst = [index for index, poll in group if poll(now)]
                    if burst:
                        pass_over(burst)
                batch.publish_statuses()
                deadline_pass()
                batch.publish_statuses()
                wait = POLL_S if not deadlines else min(POLL_S, deadlines[0][0] - clock())
                if wait > 0:
                    time.sleep(wait)
        while not stop.is_set():
            wait = STOP_CHECK if not deadlines else min(STOP_CHECK, deadlines[0][0] - clock())
            try:
                index = wakeups.get(timeout=wait) if wait > 0 else wakeups.get_nowait()
            except queue.Empty:
                index = None
            if failure:
                raise failure[0]
            if batch is not None:
                if index is not None:
                    sensed_pass(index)
                deadline_pass()
                continue
            if index is not None and (on_delivery or sensed(index)):
                queue_deadline(index)
            now = clock()
            while deadlines and deadlines[0][0] <= now:
                deadline, index = heapq.heappop(deadlines)
                if deadline != queued[index]:
                    continue  # superseded by an earlier one
                agent = agents[index]
                with locks[index]:
                    if agent.schedule.next_deadline <= now:
                        agent.tick(clock())
                queue_deadline(index)
    finally:
        sys.setswitchinterval(switch)
        stopped[0] = True
        for lock in locks:  # an arrival's tick under way ends first
            with lock:
                pass
