"""The processes of a warm pool, started by `swarm sweep --pool` (docs/sweeps.md).

Hidden verbs: `swarm pool-bridge CONFIG --pool ID` and
`swarm pool-agent CONFIG --pool ID --ids 1 --connect ENDPOINT`. CONFIG gives only the
transport (the session outlives the runs); each run brings its own config.
"""

from __future__ import annotations

import json
import sys
from typing import Annotated, Optional

import typer

from swarm.tools.errors import fail, load_config_or_fail, positive


def _pool_id(pool: str) -> str:
    from swarm.runtime.keys import PoolKeys

    try:
        return PoolKeys(pool).pool
    except ValueError as error:
        fail(f"--pool: {error}")


def _jsonl(event: dict) -> None:
    try:
        print(json.dumps(event), flush=True)
    except (BrokenPipeError, OSError):
        pass  # nobody reads any more; the pool goes on until stopped


def pool_bridge_command(
    config: Annotated[str, typer.Argument(help="formation config (YAML): its transport")],
    pool: Annotated[str, typer.Option("--pool", help="the pool's id")],
    listen: Annotated[
        Optional[list[str]],
        typer.Option(
            "--listen", help="zenoh endpoint to listen on; default tcp/127.0.0.1:<free port>"
        ),
    ] = None,
) -> None:
    """A pool's bridge: one session, one run after another; events as JSON lines on stdout."""
    from swarm.formation.errors import ConfigError
    from swarm.runtime.session import TransportError
    from swarm.sim_bridge.pool import serve

    transport = load_config_or_fail(config).transport
    pool = _pool_id(pool)
    try:
        serve(transport, pool, _jsonl, listen=listen)
    except ConfigError as error:
        fail(*error.lines)
    except TransportError as error:
        fail(f"pool-bridge: {error}")


def pool_agent_command(
    config: Annotated[str, typer.Argument(help="formation config (YAML): its transport")],
    pool: Annotated[str, typer.Option("--pool", help="the pool's id")],
    ids: Annotated[str, typer.Option("--ids", help="the agents to run here: 1-250, or 1,3")],
    connect: Annotated[
        Optional[list[str]], typer.Option("--connect", help="the pool bridge's zenoh endpoint")
    ] = None,
    connect_timeout: Annotated[
        float, typer.Option(help="s to keep trying to reach the bridge")
    ] = 30.0,
) -> None:
    """A pool's agents: one session, the same ids in one run after another."""
    from swarm.agent.host import parse_ids
    from swarm.agent.pool import serve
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


def register(app: typer.Typer) -> None:
    app.command("pool-bridge", hidden=True)(pool_bridge_command)
    app.command("pool-agent", hidden=True)(pool_agent_command)
