"""`swarm bridge`, `swarm agent`, `swarm up`: the networked runtime (docs/running.md).

Their flags are the table's (tools/flags/table.py), built into typer commands here
(tools/cli/faces.py); what they do is tools/launch/run_verbs.py, which
tools/launch/lean_entry.py also calls without typer (a well-formed command line of a
process that `swarm up` starts).
"""

from __future__ import annotations

import typer

from swarm.tools.cli.faces import command
from swarm.tools.launch import run_verbs

bridge_command = command(
    "bridge",
    lambda **values: run_verbs.bridge(**values),
    """The plant: integrates p' = u, simulates every agent's sensor in its own frame, records.

    Listens on a free loopback port unless told otherwise, prints how to start the agents,
    waits for them (--start-timeout), runs, and prints the verdict.
    The fault flags override the config's `faults:` section for every link and direction.
    Exit status: 0 converged, 3 ran but did not converge, 1 error.
    """,
)

agent_command = command(
    "agent",
    lambda **values: run_verbs.agent(**values),
    """One agent: its role's law at rate_hz in its own frame; exits cleanly on SIGINT/SIGTERM.

    In wall-clock mode it ticks on each new measurement, and at rate_hz when they stop
    (docs/running.md, "When a wall-clock agent ticks"); it keeps running, and reconnecting, until stopped.
    Exit status: 0 when stopped by a signal, 1 on error.
    """,
)

up_command = command(
    "up",
    lambda **values: run_verbs.up(**values),
    """The bridge plus one `swarm agent` process per agent; verdict at the end.

    Progress goes to stderr, the verdict to stdout (with --json: the JSON on stdout, the
    table on stderr). Ctrl-C ends the run early with a verdict and a complete recording.
    The fault flags override the config's `faults:` section for every link and direction.
    Exit status: 0 converged, 3 ran but did not converge, 1 error.
    """,
)


def register(app: typer.Typer) -> None:
    app.command("bridge")(bridge_command)
    app.command("agent")(agent_command)
    app.command("up")(up_command)
