"""`swarm host CONFIG --ids 1-250`: many agents in one process (agent/host.py).

Its flags are the table's (tools/flags/table.py); what it does is tools/launch/run_verbs.py."""

from __future__ import annotations

import typer

from swarm.tools.cli.faces import command
from swarm.tools.launch import run_verbs

host_command = command(
    "host",
    lambda **values: run_verbs.host(**values),
    """Many agents in one process, each with its own state, schedule, keys and liveliness.

    Interchangeable with one `swarm agent` process per id; exits cleanly on SIGINT/SIGTERM.
    """,
)


def register(app: typer.Typer) -> None:
    app.command("host")(host_command)
