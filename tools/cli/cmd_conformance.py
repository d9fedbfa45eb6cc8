"""`swarm conformance`: check an agent of any language against docs/protocol.md."""

from __future__ import annotations

import json
from typing import Annotated, Optional

import typer

from swarm.runtime.exit_codes import EXIT_ERROR, EXIT_OK
from swarm.tools.errors import fail, load_config_or_fail, user_errors

MODES = {"both": ("lockstep", "wall"), "lockstep": ("lockstep",), "wall": ("wall",)}


def conformance_command(
    config: Annotated[
        str, typer.Argument(help="formation config (YAML); the agent gets it as JSON ({config})")
    ],
    command: Annotated[
        list[str],
        typer.Argument(
            help="after --: the agent's command line, with placeholders {id} {run} {connect} "
            "{config} {rate_hz} {lockstep} {zenoh_config} ({lockstep_flag}: --lockstep or "
            "nothing)"
        ),
    ],
    agent_id: Annotated[
        int, typer.Option("--id", help="the agent to play (its role: leader, distance or triangle)")
    ],
    json_out: Annotated[bool, typer.Option("--json", help="the report as JSON on stdout")] = False,
    mode: Annotated[
        str, typer.Option(help="both, lockstep or wall: which time modes to run the agent in")
    ] = "both",
    seed: Annotated[int, typer.Option(help="seed of the scripted measurements")] = 0,
    lockstep_timeout: Annotated[
        float, typer.Option(help="s the agent may take to answer a tick")
    ] = 2.0,
    start_timeout: Annotated[
        float, typer.Option(help="s the agent may take to declare its token")
    ] = 30.0,
    shutdown_limit: Annotated[
        float,
        typer.Option(
            help="s the agent may take to exit after SIGTERM (the protocol's 1 s; more only on a "
            "loaded test machine)"
        ),
    ] = 1.0,
    logs: Annotated[
        Optional[str],
        typer.Option(help="folder for the agent's output (default: a new temporary one)"),
    ] = None,
    laws: Annotated[
        Optional[str],
        typer.Option(
            help="the laws the agent implements, comma-separated (default: the config's law); "
            "for a config of another law every check is skipped, saying why"
        ),
    ] = None,
    ros2: Annotated[
        bool,
        typer.Option(
            "--ros2",
            help="check an agent of the ROS 2 face (docs/ros2.md); placeholder {ros_namespace}",
        ),
    ] = False,
) -> None:
    """Run one agent alone against a scripted bridge over real zenoh (loopback, free port)
    and check each rule of docs/protocol.md: one line per check (pass, fail with what was
    seen, or skip when the rule does not apply to this role or mode). On a config with
    exchange: peer the kit plays the agent's parents too and checks peer mode's rules, in
    both time modes (docs/protocol.md#checking-peer-mode).

    Example: swarm conformance configs/triangle.yaml --id 3 -- python my_agent.py --id {id}
    --run {run} --connect {connect} --config {config} --lockstep {lockstep}

    Exit status: 0 every check passed (or was skipped), 1 otherwise.
    """
    from swarm.formation.graph import Formation
    from swarm.tools.conformance.checks import Kit, KitOptions
    from swarm.tools.launch.foreign_agents import check_template

    formation_config = load_config_or_fail(config)
    formation = Formation(formation_config)
    if agent_id not in formation.roles:
        fail(f"--id {agent_id}: formation {formation_config.name!r} has agents 1..{formation.n}")
    if mode not in MODES:
        fail(f"--mode: {mode!r}; choose from {', '.join(MODES)}")
    for name, value in (
        ("--lockstep-timeout", lockstep_timeout),
        ("--start-timeout", start_timeout),
        ("--shutdown-limit", shutdown_limit),
    ):
        if not (0 < value < float("inf")):
            fail(f"{name}: must be a positive number of seconds, got {value}")
    declared = None
    if laws is not None:
        from swarm.formation.laws import known_laws

        declared = tuple(name.strip() for name in laws.split(",") if name.strip())
        unknown = [name for name in declared if name not in known_laws()]
        if not declared or unknown:
            fail(
                f"--laws: {', '.join(unknown) or repr(laws)}: not a known law "
                f"(known: {', '.join(known_laws())})"
            )
    import shlex

    line = shlex.join(command)
    with user_errors(ValueError):
        words = check_template(line, "conformance")
    if mode == "both" and not any("{lockstep" in word for word in words):
        fail(
            "conformance: the command must pass {lockstep} or {lockstep_flag} to the agent, "
            "or choose one --mode (lockstep or wall)"
        )
    from pathlib import Path

    kit = Kit(
        formation_config,
        agent_id,
        words,
        KitOptions(
            modes=MODES[mode],
            lockstep_timeout=lockstep_timeout,
            start_timeout=start_timeout,
            seed=seed,
            shutdown_limit=shutdown_limit,
            ros2=ros2,
            log_dir=Path(logs) if logs else None,
            laws=declared,
        ),
    )
    import zenoh

    try:
        checks = kit.run()
    except zenoh.ZError as error:
        from swarm.runtime.session import zenoh_error_text

        fail(f"conformance: the scripted bridge: {zenoh_error_text(error)}")
    except OSError as error:
        fail(f"conformance: cannot start the agent: {error}")
    passed = all(check.result != "fail" for check in checks)
    if json_out:
        print(
            json.dumps(
                {
                    "agent": agent_id,
                    "formation": formation_config.name,
                    "role": kit.reference.kind,
                    "passed": passed,
                    "logs": [str(path) for path in kit.logs],
                    "seed": seed,
                    "checks": [
                        {
                            "name": c.name,
                            "rule": c.rule,
                            "result": c.result,
                            "detail": c.detail(),
                        }
                        for c in checks
                    ],
                }
            )
        )
    else:
        print(
            f"agent {agent_id} ({kit.reference.kind}) of {formation_config.name}; output in "
            f"{', '.join(str(path) for path in kit.logs) or '-'}"
        )
        for check in checks:
            print(
                f"{check.result.upper():4}  {check.name:<15} {check.rule}"
                + (f": {check.detail()}" if check.detail() else "")
            )
        nothing = all(check.result == "skip" for check in checks)
        print("nothing checked" if nothing else "conformant" if passed else "NOT conformant")
    raise typer.Exit(EXIT_OK if passed else EXIT_ERROR)


def register(app: typer.Typer) -> None:
    app.command("conformance")(conformance_command)
