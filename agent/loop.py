"""The wall-clock loop that runs `Agent`s (lockstep agents answer the bridge's ticks
instead: agent/driver.py).

It takes a list of agents so that one process can host many; each agent keeps
its own schedule.
"""

from __future__ import annotations

import heapq
import math
import queue
import time
from typing import Callable, Protocol, Sequence

from swarm.agent.core import Agent

STOP_CHECK = 0.2  # s between checks of the stop flag, at most


class Stop(Protocol):  # runtime.signals.StopFlag, or a threading.Event
    def is_set(self) -> bool: ...
    def wait(self, timeout: float) -> bool: ...


def run_wall(
    agents: Sequence[Agent], stop: Stop, clock: Callable[[], float] = time.monotonic
) -> None:
    """Announce every agent, then tick each on its measurements' arrivals (`Agent.sensed`)
    and at its deadlines (`Agent.tick`) until `stop` is set (checked at least every 0.2 s).

    One thread serves all the agents: the buses' notifiers put an agent's index on a
    queue, which this thread waits on until the earliest deadline, so a burst of
    arrivals (a host's agents) is served in one wake-up.
    """
    arrivals: queue.SimpleQueue[int] = queue.SimpleQueue()
    for index, agent in enumerate(agents):
        agent.bus.on_sense(lambda index=index: arrivals.put(index))
        agent.bus.announce()
    # Each agent has one live heap entry, at `queued[index]`, never later than its deadline.
    # An arrival moves a deadline later almost every tick; the entry then stays and is
    # re-queued when it comes up, so the heap sees about one push per `stale_after`, not
    # one per tick. Only a deadline moved earlier gets a new entry (the old one is skipped).
    queued = [agent.schedule.next_deadline for agent in agents]
    deadlines = [(deadline, index) for index, deadline in enumerate(queued) if deadline < math.inf]
    heapq.heapify(deadlines)

    def queue_deadline(index: int) -> None:
        deadline = queued[index] = agents[index].schedule.next_deadline
        if deadline < math.inf:
            heapq.heappush(deadlines, (deadline, index))

    while not stop.is_set():
        wait = STOP_CHECK if not deadlines else min(STOP_CHECK, deadlines[0][0] - clock())
        try:
            index = arrivals.get(timeout=wait) if wait > 0 else arrivals.get_nowait()
        except queue.Empty:
            index = None
        if index is not None and agents[index].sensed(clock()):
            if agents[index].schedule.next_deadline < queued[index]:
                queue_deadline(index)
        now = clock()
        while deadlines and deadlines[0][0] <= now:
            deadline, index = heapq.heappop(deadlines)
            if deadline != queued[index]:
                continue  # superseded by an earlier one
            agent = agents[index]
            if agent.schedule.next_deadline <= now:
                agent.tick(clock())
            queue_deadline(index)
