"""The processes of a warm pool, started by `swarm sweep --pool` (docs/sweeps.md).

Hidden verbs: `swarm pool-bridge CONFIG --pool ID` and
`swarm pool-agent CONFIG --pool ID --ids 1 --connect ENDPOINT`. CONFIG gives only the
transport (the session outlives the runs); each run brings its own config. What they do
is tools/launch/pool_verbs.py; a well-formed line is read without typer (tools/launch/lean_entry.py).
"""

from __future__ import annotations

from typing import Annotated, Optional

import typer

from swarm.tools.launch import pool_verbs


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
    raise typer.Exit(pool_verbs.pool_bridge(**locals()))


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
    raise typer.Exit(pool_verbs.pool_agent(**locals()))


def register(app: typer.Typer) -> None:
    app.command("pool-bridge", hidden=True)(pool_bridge_command)
    app.command("pool-agent", hidden=True)(pool_agent_command)
