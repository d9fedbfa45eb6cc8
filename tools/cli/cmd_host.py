"""`swarm host CONFIG --ids 1-250`: many agents in one process (agent/host.py).

Its flags and help, for typer; what it does is tools/launch/run_verbs.py."""

from __future__ import annotations

from typing import Annotated, Optional

import typer

from swarm.tools.cli.options import (
    AgentRun,
    AnswerTicks,
    ConfigFile,
    ConnectTimeout,
    ConnectToBridge,
    ZenohConfig,
)
from swarm.tools.launch import run_verbs


def host_command(
    config: ConfigFile,
    ids: Annotated[
        str, typer.Option("--ids", help="the agents to run here: 1-250, or 1-5,9,12-14")
    ],
    connect: ConnectToBridge = None,
    zenoh_config_file: ZenohConfig = None,
    run: AgentRun = None,
    lockstep: AnswerTicks = False,
    connect_timeout: ConnectTimeout = 30.0,
    secure: Annotated[
        Optional[str],
        typer.Option("--secure", help="not supported: a host shares one session between agents"),
    ] = None,
) -> None:
    """Many agents in one process, each with its own state, schedule, keys and liveliness.

    Interchangeable with one `swarm agent` process per id; exits cleanly on SIGINT/SIGTERM.
    """
    raise typer.Exit(run_verbs.host(**locals()))


def register(app: typer.Typer) -> None:
    app.command("host")(host_command)
