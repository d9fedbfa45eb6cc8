"""Drivers that run `Agent`s: the wall-clock loop and the lockstep hook-up.

Both take a list of agents so that one process can host many; each agent keeps
its own absolute-deadline schedule.
"""

from __future__ import annotations

import heapq
import time
from typing import Callable, Protocol, Sequence

from agent.core import Agent
from runtime.clock import sleep_until


class Stop(Protocol):  # runtime.signals.StopFlag, or a threading.Event
    def is_set(self) -> bool: ...
    def wait(self, timeout: float) -> bool: ...


def run_wall(agents: Sequence[Agent], stop: Stop,
             clock: Callable[[], float] = time.monotonic, poll: float = 0.001) -> None:
    """Announce every agent, then tick each at its own deadlines until `stop` is set
    (checked at least every 0.2 s).

    An agent without a start yet (`not agent.anchored`) is polled every `poll` s for its
    first measurement, which anchors its schedule (`Agent.anchor`).
    """
    for agent in agents:
        agent.bus.announce()
    queue = [(agent.schedule.next_deadline, index) for index, agent in enumerate(agents) if agent.anchored]
    heapq.heapify(queue)
    waiting = [index for index, agent in enumerate(agents) if not agent.anchored]
    while not stop.is_set():
        if waiting:
            now = clock()
            for index in list(waiting):
                payload = agents[index].bus.take_sense()
                if payload is not None and agents[index].anchor(payload, now):
                    waiting.remove(index)
                    heapq.heappush(queue, (agents[index].schedule.next_deadline, index))
        if not queue:
            time.sleep(poll)
            continue
        deadline, index = queue[0]
        if waiting:
            deadline = min(deadline, clock() + poll)
        if not sleep_until(deadline, clock, stop.is_set):
            return
        deadline, index = queue[0]
        if clock() < deadline:
            continue  # woke to poll the waiting agents
        agent = agents[index]
        agent.tick(clock())
        heapq.heapreplace(queue, (agent.schedule.next_deadline, index))


def run_lockstep(agents: Sequence[Agent], stop: Stop) -> None:
    """Answer the bridge's ticks (on zenoh's thread) until `stop` is set."""
    for agent in agents:
        agent.bus.on_tick(agent.on_tick)
        agent.bus.announce()  # after the tick subscription: the bridge starts ticking once it sees this
    while not stop.wait(0.2):
        pass
