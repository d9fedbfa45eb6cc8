"""`swarm host CONFIG --ids 1-250`: many agents in one process (agent/host.py)."""

from __future__ import annotations

from typing import Annotated, Optional

import typer

from swarm.tools.errors import fail, load_config_or_fail, positive, run_id_or_fail, user_errors
from swarm.tools.options import (
    AgentRun,
    AnswerTicks,
    ConfigFile,
    ConnectTimeout,
    ConnectToBridge,
    ZenohConfig,
    with_zenoh_config,
)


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
    if secure is not None:
        # The ACL gives each agent its own identity, and a session has exactly one.
        fail(
            "host: --secure: one identity per agent and a host shares one session among "
            "its agents; run `swarm agent --secure DIR --id N` per agent instead"
        )
    from swarm.runtime.session import TransportError

    formation_config = with_zenoh_config(load_config_or_fail(config), zenoh_config_file)
    run_id = run_id_or_fail(run, formation_config)
    positive("--connect-timeout", connect_timeout, "number of seconds")
    from swarm.agent.host import main, parse_ids

    with user_errors(ValueError):
        agent_ids = parse_ids(ids, len(formation_config.agent_ids))
    with user_errors(TransportError, prefix=f"host {ids}"), user_errors(ValueError):
        main(
            formation_config,
            agent_ids,
            run=run_id,
            connect=connect,
            lockstep=lockstep,
            connect_timeout=connect_timeout,
        )


def register(app: typer.Typer) -> None:
    app.command("host")(host_command)
