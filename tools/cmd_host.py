"""`swarm host CONFIG --ids 1-250`: many agents in one process (agent/host.py)."""

from __future__ import annotations

from typing import Annotated, Optional

import typer

from tools.cmd_run import ZENOH_CONFIG_HELP, _with_zenoh_config
from tools.errors import fail, load_config_or_fail, positive, run_id_or_fail


def host_command(
    config: Annotated[str, typer.Argument(help="formation config (YAML)")],
    ids: Annotated[str, typer.Option("--ids", help="the agents to run here: 1-250, or 1-5,9,12-14")],
    connect: Annotated[Optional[list[str]], typer.Option(
        "--connect", help="the bridge's zenoh endpoint (repeatable); default: transport.connect")] = None,
    zenoh_config_file: Annotated[Optional[str], typer.Option("--zenoh-config", help=ZENOH_CONFIG_HELP)] = None,
    run: Annotated[Optional[str], typer.Option(help="run id (default: config name)")] = None,
    lockstep: Annotated[bool, typer.Option("--lockstep", help="answer the bridge's ticks instead of a clock")] = False,
    connect_timeout: Annotated[float, typer.Option(help="s to keep trying to reach the bridge")] = 30.0,
    secure: Annotated[Optional[str], typer.Option(
        "--secure", help="not supported: a host shares one session between agents")] = None,
) -> None:
    """Many agents in one process, each with its own state, schedule, keys and liveliness.

    Interchangeable with one `swarm agent` process per id; exits cleanly on SIGINT/SIGTERM.
    """
    if secure is not None:
        # The ACL gives each agent its own identity, and a session has exactly one.
        fail("host: --secure: one identity per agent and a host shares one session among "
             "its agents; run `swarm agent --secure DIR --id N` per agent instead")
    from formation.errors import ConfigError
    from runtime.session import TransportError

    formation_config = _with_zenoh_config(load_config_or_fail(config), zenoh_config_file)
    run_id = run_id_or_fail(run, formation_config)
    positive("--connect-timeout", connect_timeout, "number of seconds")
    from agent.host import main, parse_ids

    try:
        agent_ids = parse_ids(ids, len(formation_config.agent_ids))
    except ValueError as error:
        fail(str(error))
    try:
        main(formation_config, agent_ids, run=run_id, connect=connect, lockstep=lockstep,
             connect_timeout=connect_timeout)
    except ConfigError as error:
        fail(*error.lines)
    except TransportError as error:
        fail(f"host {ids}: {error}")
    except ValueError as error:
        fail(str(error))


def register(app: typer.Typer) -> None:
    app.command("host")(host_command)
