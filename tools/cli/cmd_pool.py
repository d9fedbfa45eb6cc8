"""The processes of a warm pool, started by `swarm sweep --pool` (docs/sweeps.md).

Hidden verbs: `swarm pool-bridge CONFIG --pool ID` and
`swarm pool-agent CONFIG --pool ID --ids 1 --connect ENDPOINT`. CONFIG gives only the
transport (the session outlives the runs); each run brings its own config. Their flags are
the table's (tools/flags/table.py); what they do is tools/launch/pool_verbs.py; a
well-formed line is read without typer (tools/launch/lean_entry.py).
"""

from __future__ import annotations

import typer

from swarm.tools.cli.faces import command
from swarm.tools.launch import pool_verbs

pool_bridge_command = command(
    "pool-bridge",
    lambda **values: pool_verbs.pool_bridge(**values),
    "A pool's bridge: one session, one run after another; events as JSON lines on stdout.",
)

pool_agent_command = command(
    "pool-agent",
    lambda **values: pool_verbs.pool_agent(**values),
    "A pool's agents: one session, the same ids in one run after another.",
)


def register(app: typer.Typer) -> None:
    app.command("pool-bridge", hidden=True)(pool_bridge_command)
    app.command("pool-agent", hidden=True)(pool_agent_command)
