"""The `swarm host` process: many agents in one process, one zenoh session (one per agent
in a `--secure` run, where each session carries one agent's identity).

Each hosted agent is the same `Agent` that `swarm agent` runs, on its own
`ZenohAgentBus`: its own measurement subscriber, command and status publishers,
liveliness token and schedule. On the bus nothing tells a hosted agent from a
lone one, so a formation can mix both freely. Both run through one driver
(agent/driver.py); this module adds the `--ids` syntax.
"""

from __future__ import annotations

import re
from typing import Optional

from swarm.runtime.run_config import RunConfig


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


def main(
    config: RunConfig,
    ids: list[int],
    *,
    run: str,
    connect: Optional[list[str]] = None,
    lockstep: bool = False,
    connect_timeout: float = 30.0,
    identities: Optional[dict] = None,
    ros2: bool = False,
) -> None:
    """identities: {id: credentials file} of a secured run; each agent then has a session
    of its own (agent/driver.py). `ros2`: the ROS 2 face, every agent a node of its own on
    the one session (agent/ros2_bus.py)."""
    from swarm.agent import driver

    driver.main(
        config,
        ids,
        run=run,
        connect=connect,
        lockstep=lockstep,
        connect_timeout=connect_timeout,
        identities=identities,
        ros2=ros2,
    )
