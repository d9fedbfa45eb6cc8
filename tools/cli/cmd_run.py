"""`swarm bridge`, `swarm agent`, `swarm up`: the networked runtime (docs/running.md).

Here are their flags and help, for typer; what they do is tools/launch/run_verbs.py, which
tools/launch/lean_entry.py also calls without typer (a well-formed command line of a process that
`swarm up` starts).
"""

from __future__ import annotations

from typing import Annotated, Optional

import typer

from swarm.tools.cli.options import (
    AgentRun,
    AnswerTicks,
    Burst,
    ConfigFile,
    ConnectTimeout,
    ConnectToBridge,
    DelayMs,
    Drop,
    Duration,
    JitterMs,
    JsonVerdict,
    Live,
    Noise,
    NoiseRel,
    Range,
    Record,
    Ros2,
    Secure,
    Seed,
    Tolerance,
    UntilConverged,
    ZenohConfig,
)
from swarm.tools.launch import run_verbs


def bridge_command(
    config: ConfigFile,
    listen: Annotated[
        Optional[list[str]],
        typer.Option(
            "--listen",
            help="zenoh endpoint to listen on (repeatable); default tcp/127.0.0.1:<free port>",
        ),
    ] = None,
    connect: Annotated[
        Optional[list[str]],
        typer.Option(
            "--connect",
            help="a zenoh router to connect to (repeatable); default: transport.connect",
        ),
    ] = None,
    zenoh_config_file: ZenohConfig = None,
    run: Annotated[
        Optional[str],
        typer.Option(help="run id; keys live under swarm/<run>/ (default: config name)"),
    ] = None,
    duration: Duration = None,
    until_converged: UntilConverged = False,
    record: Record = None,
    lockstep: Annotated[
        bool, typer.Option("--lockstep", help="virtual time: each tick waits for every live agent")
    ] = False,
    seed: Seed = None,
    jsonl: Annotated[
        bool, typer.Option("--jsonl", help="events as JSON lines on stdout (used by swarm up)")
    ] = False,
    json_out: JsonVerdict = False,
    start_timeout: Annotated[
        float, typer.Option(help="s to wait for all agents before starting anyway")
    ] = 30.0,
    finish_grace: Annotated[
        float, typer.Option(help="s to wait for the agents' final statuses at the end")
    ] = 0.0,
    lockstep_timeout: Annotated[
        float, typer.Option(help="s without an answer before a lockstep agent is dead")
    ] = 2.0,
    delay_ms: DelayMs = None,
    jitter_ms: JitterMs = None,
    drop: Drop = None,
    burst: Burst = None,
    noise: Noise = None,
    noise_rel: NoiseRel = None,
    range_: Range = None,
    tolerance: Tolerance = None,
    secure: Secure = None,
    live: Live = None,
    live_host: Annotated[
        str, typer.Option("--live-host", help="address the live server listens on")
    ] = "127.0.0.1",
    ros2: Ros2 = False,
) -> None:
    """The plant: integrates p' = u, simulates every agent's sensor in its own frame, records.

    Listens on a free loopback port unless told otherwise, prints how to start the agents,
    waits for them (--start-timeout), runs, and prints the verdict.
    The fault flags override the config's `faults:` section for every link and direction.
    Exit status: 0 converged, 3 ran but did not converge, 1 error.
    """
    raise typer.Exit(run_verbs.bridge(**locals()))


def agent_command(
    config: ConfigFile,
    agent_id: Annotated[int, typer.Option("--id", help="this agent's id (1..n)")],
    connect: ConnectToBridge = None,
    zenoh_config_file: ZenohConfig = None,
    run: AgentRun = None,
    lockstep: AnswerTicks = False,
    connect_timeout: ConnectTimeout = 30.0,
    misbehave: Annotated[
        Optional[str],
        typer.Option(hidden=True, help="chaos and conformance tests: a kind of agent/misbehave.py"),
    ] = None,
    secure: Secure = None,
    ros2: Ros2 = False,
) -> None:
    """One agent: its role's law at rate_hz in its own frame; exits cleanly on SIGINT/SIGTERM.

    In wall-clock mode it ticks on each new measurement, and at rate_hz when they stop
    (docs/running.md, "When a wall-clock agent ticks"); it keeps running, and reconnecting, until stopped.
    Exit status: 0 when stopped by a signal, 1 on error.
    """
    raise typer.Exit(run_verbs.agent(**locals()))


def up_command(
    config: ConfigFile,
    duration: Duration = None,
    until_converged: UntilConverged = False,
    record: Record = None,
    lockstep: Annotated[
        bool,
        typer.Option("--lockstep", help="virtual time owned by the bridge; same seed, same run"),
    ] = False,
    seed: Seed = None,
    json_out: JsonVerdict = False,
    run: Annotated[
        Optional[str], typer.Option(help="run id (default: config name plus a random suffix)")
    ] = None,
    delay_ms: DelayMs = None,
    jitter_ms: JitterMs = None,
    drop: Drop = None,
    burst: Burst = None,
    misbehave: Annotated[
        Optional[list[str]],
        typer.Option(hidden=True, help="chaos tests: ID:KIND, e.g. 3:ignore-sigterm"),
    ] = None,
    hosts: Annotated[
        int,
        typer.Option(
            "--hosts",
            help="run the agents in this many `swarm host` processes (0: one process per agent)",
        ),
    ] = 0,
    noise: Noise = None,
    noise_rel: NoiseRel = None,
    range_: Range = None,
    tolerance: Tolerance = None,
    secure: Annotated[
        Optional[str],
        typer.Option(
            "--secure",
            help="credentials directory (swarm secure init): through a secured router on loopback",
        ),
    ] = None,
    live: Live = None,
    agent_cmd: Annotated[
        Optional[str],
        typer.Option(
            "--agent-cmd",
            help="your agent's command template for every agent, e.g. 'my-agent --id {id} --connect "
            "{connect}' (placeholders {id} {run} {connect} {config} {rate_hz} {lockstep} "
            "{lockstep_flag} {ros_namespace}; docs/protocol.md)",
        ),
    ] = None,
    agent_cmd_for: Annotated[
        Optional[list[str]],
        typer.Option(
            "--agent-cmd-for",
            metavar="IDS=TEMPLATE",
            help="your agent for these agents only, e.g. 4,5,6='my-agent --id {id}' (repeatable)",
        ),
    ] = None,
    ros2: Ros2 = False,
) -> None:
    """The bridge plus one `swarm agent` process per agent; verdict at the end.

    Progress goes to stderr, the verdict to stdout (with --json: the JSON on stdout, the
    table on stderr). Ctrl-C ends the run early with a verdict and a complete recording.
    The fault flags override the config's `faults:` section for every link and direction.
    Exit status: 0 converged, 3 ran but did not converge, 1 error.
    """
    raise typer.Exit(run_verbs.up(**locals()))


def register(app: typer.Typer) -> None:
    app.command("bridge")(bridge_command)
    app.command("agent")(agent_command)
    app.command("up")(up_command)
