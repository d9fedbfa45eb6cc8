"""The `swarm host` process: many agents in one process, one zenoh session.

Each hosted agent is the same `Agent` that `swarm agent` runs, on its own
`ZenohAgentBus`: its own measurement subscriber, command and status publishers,
liveliness token and schedule. On the bus nothing tells a hosted agent from a
lone one, so a formation can mix both freely.

What the agents share is the process: one session (one link to the bridge), one
loop ticking them all (each on its own measurements' arrivals, as in
`swarm agent`), and in lockstep mode one subscriber on the bridge's clock that
hands each tick to every hosted agent in turn.
"""

from __future__ import annotations

import re
from typing import Optional

from formation.config import FormationConfig


def parse_ids(spec: str, n: int) -> list[int]:
    """`"1-250"`, `"3"`, `"1-5,9,12-14"` -> sorted ids; ValueError naming the problem."""
    ids: set[int] = set()
    for part in spec.split(","):
        part = part.strip()
        match = re.fullmatch(r"(\d+)(?:-(\d+))?", part)
        if not match:
            raise ValueError(f"--ids: {part!r} is not an id or a range like 1-250")
        low = int(match.group(1))
        high = int(match.group(2) or low)
        if low > high:
            raise ValueError(f"--ids: range {part!r} runs backwards")
        if low < 1 or high > n:
            raise ValueError(f"--ids: {part!r} is outside this formation's agents 1..{n}")
        ids.update(range(low, high + 1))
    if not ids:
        raise ValueError("--ids: no agent ids given")
    return sorted(ids)


def format_ids(ids: list[int]) -> str:
    """The inverse of `parse_ids`: [1, 2, 3, 7] -> "1-3,7"."""
    parts, start, last = [], None, None
    for agent in sorted(ids):
        if start is None:
            start = last = agent
        elif agent == last + 1:
            last = agent
        else:
            parts.append(f"{start}-{last}" if last > start else str(start))
            start = last = agent
    if start is not None:
        parts.append(f"{start}-{last}" if last > start else str(start))
    return ",".join(parts)


def split_ids(ids: list[int], hosts: int) -> list[list[int]]:
    """`ids` in `hosts` contiguous, nearly equal groups (none empty)."""
    hosts = max(1, min(hosts, len(ids)))
    size, extra = divmod(len(ids), hosts)
    out, start = [], 0
    for index in range(hosts):
        end = start + size + (1 if index < extra else 0)
        out.append(ids[start:end])
        start = end
    return out


class TickFanout:
    """One subscriber on the bridge's clock; each tick goes to every hosted agent in turn."""

    def __init__(self, session, keys, agents):
        self.agents = list(agents)
        self._subscriber = session.declare_subscriber(keys.clock, self._deliver)

    def _deliver(self, sample) -> None:
        payload = sample.payload.to_bytes()
        for agent in self.agents:
            agent.on_tick(payload)

    def close(self) -> None:
        import zenoh

        try:
            self._subscriber.undeclare()
        except zenoh.ZError:
            pass


def main(config: FormationConfig, ids: list[int], *, run: str, connect: Optional[list[str]] = None,
         lockstep: bool = False, connect_timeout: float = 30.0) -> None:
    from agent.bus import ZenohAgentBus
    from agent.core import Agent
    from agent.loop import run_wall
    from formation.graph import Formation
    from runtime.keys import Keys
    from runtime.session import open_with_retry, zenoh_config
    from runtime.signals import StopFlag, on_stop_signals

    formation = Formation(config)
    for agent_id in ids:
        if agent_id not in formation.roles:
            raise ValueError(f"--ids: formation {config.name!r} has agents 1..{formation.n}, not {agent_id}")
    keys = Keys(run)
    zconf = zenoh_config(config.transport, "agent", connect=connect)

    stop = StopFlag()
    restore_signals = on_stop_signals(stop.set)
    try:
        session = open_with_retry(zconf, connect_timeout, stop.is_set)
        if session is None:
            return
        agents: list[Agent] = []
        fanout = None
        try:
            for agent_id in ids:
                # wall clock: a host answers a burst of measurements at once, and zenoh
                # batching those commands costs much less CPU than express puts (docs/performance.md)
                bus = ZenohAgentBus(session, keys, agent_id, lockstep=lockstep, express=lockstep)
                agents.append(Agent(formation, agent_id, bus, lockstep=lockstep, start=None))
            if lockstep:
                fanout = TickFanout(session, keys, agents)
                for agent in agents:  # after the tick subscription: the bridge starts ticking once it sees them
                    agent.bus.announce()
                while not stop.wait(0.2):
                    pass
            else:
                run_wall(agents, stop)  # announces every agent first
        finally:
            if fanout is not None:
                fanout.close()
            for agent in agents:
                try:
                    agent.publish_status(final=True)
                finally:
                    agent.bus.close()
            session.close()
    finally:
        restore_signals()
