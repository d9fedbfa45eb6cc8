"""What `swarm pool-bridge` and `swarm pool-agent` do, given their flags' values
(docs/sweeps.md).

Without typer, as tools/launch/run_verbs.py is for the processes of `swarm up`: tools/cli/cmd_pool.py
declares the flags for typer and calls these, and tools/launch/lean_entry.py calls them straight
from the well-formed command line `swarm sweep --pool` writes (spawned or forked,
tools/launch/agent_fork.py). Each takes every flag as a keyword and returns the exit status.
"""

from __future__ import annotations

import sys
from typing import Optional

from swarm.runtime import bridge_events
from swarm.runtime.exit_codes import EXIT_OK
from swarm.tools.errors import fail, load_config_or_fail, positive


def _pool_id(pool: str) -> str:
    from swarm.runtime.keys import PoolKeys

    try:
        return PoolKeys(pool).pool
    except ValueError as error:
        fail(f"--pool: {error}")


def _jsonl(event: bridge_events.Event) -> None:
    try:
        print(event.encode(), flush=True)
    except (BrokenPipeError, OSError):
        pass  # nobody reads any more; the pool goes on until stopped


def pool_bridge(*, config: str, pool: str, listen: Optional[list[str]]) -> int:
    from swarm.formation.errors import ConfigError
    from swarm.runtime.session import TransportError
    from swarm.sim_bridge.pool_bridge import serve

    transport = load_config_or_fail(config).transport
    pool = _pool_id(pool)
    try:
        serve(transport, pool, _jsonl, listen=listen)
    except ConfigError as error:
        fail(*error.lines)
    except TransportError as error:
        fail(f"pool-bridge: {error}")
    return EXIT_OK


def pool_agent(
    *, config: str, pool: str, ids: str, connect: Optional[list[str]], connect_timeout: float
) -> int:
    from swarm.agent.host import parse_ids
    from swarm.agent.pool_agent import serve
    from swarm.formation.errors import ConfigError
    from swarm.runtime.session import TransportError

    base = load_config_or_fail(config)
    pool = _pool_id(pool)
    positive("--connect-timeout", connect_timeout, "number of seconds")
    try:
        agent_ids = parse_ids(ids, len(base.agent_ids))
    except ValueError as error:
        fail(str(error))
    try:
        serve(
            base.transport,
            pool,
            agent_ids,
            connect=connect,
            connect_timeout=connect_timeout,
            report=lambda text: print(text, file=sys.stderr, flush=True),
        )
    except ConfigError as error:
        fail(*error.lines)
    except TransportError as error:
        fail(f"pool-agent {ids}: {error}")
    return EXIT_OK
