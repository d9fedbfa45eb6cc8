"""What `swarm bridge`, `swarm agent`, `swarm host` and `swarm up` do, given their flags' values
(docs/running.md).

Without typer: tools/cli/cmd_run.py and tools/cli/cmd_host.py declare the flags for typer and call
these, and tools/launch/lean_entry.py calls them straight from a well-formed command line, so that
each of the processes a run starts reads its flags without importing typer. Each function
takes every flag as a keyword (no defaults: the declarations own them) and returns the exit
status. Heavy imports (zenoh, numpy-heavy modules) stay inside the functions.
"""

from __future__ import annotations

import json
import sys
from typing import Optional

from swarm.runtime.exit_codes import EXIT_ERROR
from swarm.tools.errors import fail, load_config_or_fail, positive, run_id_or_fail, user_errors
from swarm.tools.flags.values import check_live_port, check_tolerance, with_zenoh_config

DEFAULT_DURATION = 10.0  # plant s, without --until-converged
DEFAULT_CONVERGE_LIMIT = 60.0  # plant s, with --until-converged


def _with_seed(config, seed: Optional[int]):
    if seed is None:
        return config
    from swarm.formation.config import with_overrides

    return with_overrides(config, seed=seed)


FaultFlags = dict  # --delay-ms, --jitter-ms, --drop, --burst, as given (None when absent)


def _with_fault_flags(config, flags: FaultFlags):
    """The config with the fault flags applied over its `faults:` section (see formation/faults_config.py)."""
    from swarm.tools.flags.overlay import faults_from_flags

    with user_errors(ValueError):
        faults = faults_from_flags(config.faults, **flags)
    return config if faults is config.faults else config.model_copy(update={"faults": faults})


def _fault_args(flags: FaultFlags) -> list[str]:
    """The fault flags again, for the bridge that `swarm up` starts."""
    names = {
        "delay_ms": "--delay-ms",
        "jitter_ms": "--jitter-ms",
        "drop": "--drop",
        "burst": "--burst",
    }
    args = []
    for key, value in flags.items():
        if value is not None:
            args += [names[key], value if isinstance(value, str) else repr(float(value))]
    return args


def _with_sensing_flags(
    config, noise: Optional[float], noise_rel: Optional[float], range_: Optional[float]
):
    """--noise, --noise-rel, --range over the config's `sensing:` section (docs/realism.md)."""
    from swarm.runtime.run_config import parse_config
    from swarm.tools.flags.overlay import sensing_from_flags

    with user_errors(ValueError):
        sensing = sensing_from_flags(config.sensing, noise, noise_rel, range_)
    if sensing is config.sensing:
        return config
    # validated again with the rest (sensor_hz against rate_hz, ...)
    return parse_config({**config.model_dump(), "sensing": sensing.model_dump()})


def _sensing_args(noise, noise_rel, range_, tolerance) -> list[str]:
    """The sensing flags and --tolerance again, for the bridge that `swarm up` starts."""
    args = []
    for flag, value in (
        ("--noise", noise),
        ("--noise-rel", noise_rel),
        ("--range", range_),
        ("--tolerance", tolerance),
    ):
        if value is not None:
            args += [flag, repr(float(value))]
    return args


def _misbehaving_agents(specs: list[str], config) -> dict[int, tuple[str, ...]]:
    """`swarm up --misbehave 3:hang` -> {3: ("--misbehave", "hang")} (chaos tests only)."""
    if not specs:
        return {}
    from swarm.agent.misbehave import check

    ids = set(config.agent_ids)
    table = {}
    for spec in specs:
        agent, _, kind = spec.partition(":")
        if not agent.isdigit() or int(agent) not in ids:
            fail(f"--misbehave: {spec!r} must be ID:KIND with an agent id of this formation")
        with user_errors(ValueError):
            table[int(agent)] = ("--misbehave", check(kind))
    return table


def _say_connected(agent_id: int, run: str, connect: Optional[list[str]], lockstep: bool) -> None:
    """On stdout, which `swarm up` discards: for agents started by hand."""
    where = ", ".join(connect) if connect else "the config's transport"
    mode = "lockstep: answering the bridge's ticks" if lockstep else "wall clock"
    print(
        f"agent {agent_id}: connected to {where} (run {run}, {mode}); Ctrl-C stops it", flush=True
    )


def warn_if_fast_start(formation) -> None:
    """One `warning:` line on stderr when the first control period would move an agent
    too far for the sampled loop (formation/sampling.py)."""
    from swarm.formation.sampling import fast_start_warning

    warning = fast_start_warning(formation)
    if warning:
        print(f"warning: {warning}", file=sys.stderr, flush=True)


def _warn_if_fast_start(config) -> None:
    from swarm.formation.graph import Formation

    warn_if_fast_start(Formation(config))


def _duration(duration: Optional[float], until_converged: bool) -> float:
    positive("--duration", duration, "number of seconds")
    if duration is not None:
        return duration
    return DEFAULT_CONVERGE_LIMIT if until_converged else DEFAULT_DURATION


class _Reporter:
    """Bridge events: JSON lines on stdout (for `swarm up`), or short human lines on stderr."""

    def __init__(self, jsonl: bool, config_path: str, agent_flags: str = ""):
        self.agent_flags = agent_flags  # more for the suggested agent command, e.g. --lockstep
        self.jsonl = jsonl
        self.config_path = config_path
        self.broken = False

    def __call__(self, event: dict) -> None:
        if self.jsonl:
            if self.broken:
                return
            try:
                print(json.dumps(event), flush=True)
            except (BrokenPipeError, OSError):
                self.broken = True  # nobody listens any more; the run and its recording go on
            return
        kind = event.get("event")
        say = lambda text: print(f"bridge: {text}", file=sys.stderr, flush=True)  # noqa: E731
        if kind == "ready":
            say(f"run {event['run']} listening on {', '.join(event['endpoints'])}")
            say(
                f"start the agents with: swarm agent {self.config_path} --id N --run {event['run']} "
                f"--connect {event['connect']}{self.agent_flags}"
            )
            if event.get("live"):
                say(f"live: open {event['live']} in Foxglove (Open connection)")
        elif kind == "waiting":
            say(f"waiting for agents ({event['alive']}/{event['n']} alive)")
        elif kind == "progress":
            from swarm.tools.launch.up import progress_text

            say(progress_text(event))
        elif kind == "falling_behind":
            from swarm.sim_bridge.realtime import warning_text

            say(warning_text(event.get("realtime") or {}, event.get("t", 0.0)))
        elif kind == "ros2_problem":
            say(f"ros2: {event.get('text', '')}")
        elif kind in ("joined", "died", "start", "stop"):
            extra = {k: v for k, v in event.items() if k not in ("event", "t")}
            say(f"{kind} at t = {event.get('t', 0):.2f} s {extra if extra else ''}".rstrip())


def bridge(
    *,
    config,
    listen,
    connect,
    zenoh_config_file,
    run,
    duration,
    until_converged,
    record,
    lockstep,
    seed,
    jsonl,
    json_out,
    start_timeout,
    finish_grace,
    lockstep_timeout,
    delay_ms,
    jitter_ms,
    drop,
    burst,
    noise,
    noise_rel,
    range_,
    tolerance,
    secure,
    live,
    live_host,
    ros2=False,
) -> int:
    from swarm.runtime.session import TransportError
    from swarm.sim_bridge.bridge import BridgeOptions, Limits
    from swarm.sim_bridge.main import NothingRan, main

    formation_config = _with_seed(load_config_or_fail(config), seed)
    formation_config = _with_fault_flags(
        formation_config, dict(delay_ms=delay_ms, jitter_ms=jitter_ms, drop=drop, burst=burst)
    )
    formation_config = _with_sensing_flags(formation_config, noise, noise_rel, range_)
    formation_config = with_zenoh_config(formation_config, zenoh_config_file)
    run_id = run_id_or_fail(run, formation_config)
    if ros2 and secure is not None:
        fail(_ROS2_SECURE)
    identity = None
    if secure is not None:
        from swarm.tools.deploy.credentials import load_secure

        secure_dir, run_id = load_secure(secure, formation_config, run)
        identity = secure_dir.identity_file("bridge")
        if listen:
            fail(
                "--listen: a secured bridge listens nowhere; "
                "it connects to the secured router (--connect)"
            )
        if not (connect or formation_config.transport.connect):
            fail("--connect: a secured bridge needs the secured router's endpoint")
    for name, value in (
        ("--start-timeout", start_timeout),
        ("--lockstep-timeout", lockstep_timeout),
    ):
        positive(name, value, "number of seconds")
    if not (finish_grace >= 0):
        fail(f"--finish-grace: must be >= 0, got {finish_grace}")
    options = BridgeOptions(
        lockstep=lockstep,
        start_timeout=start_timeout,
        finish_grace=finish_grace,
        lockstep_timeout=lockstep_timeout,
        limits=Limits(
            duration=_duration(duration, until_converged), until_converged=until_converged
        ),
    )
    if check_tolerance(tolerance) is not None:
        options.tolerance = tolerance
    check_live_port(live)
    if not jsonl:  # under `swarm up`, which has warned already
        _warn_if_fast_start(formation_config)
    agent_flags = (" --lockstep" if lockstep else "") + (" --ros2" if ros2 else "")
    reporter = _Reporter(jsonl, config, agent_flags)
    with user_errors(TransportError, NothingRan, OSError, prefix="bridge"):
        try:
            verdict = main(
                formation_config,
                run=run_id,
                report=reporter,
                listen=listen,
                connect=connect,
                record=record,
                options=options,
                identity=identity,
                live=None if live is None else (live_host, live),
                ros2=ros2,
            )
        except NothingRan:
            if jsonl:  # `swarm up` says it, from the nothing_ran event
                return EXIT_ERROR
            raise
    if json_out:
        print(json.dumps(verdict))
    elif not jsonl:  # (under `swarm up`, which prints it, the bridge does not import it)
        from swarm.tools.launch.up import print_verdict

        print_verdict(verdict)
    return int(verdict["exit_status"])


def agent(
    *,
    config,
    agent_id,
    connect,
    zenoh_config_file,
    run,
    lockstep,
    connect_timeout,
    misbehave,
    secure,
    ros2=False,
) -> int:
    from swarm.runtime.session import TransportError

    formation_config = with_zenoh_config(load_config_or_fail(config), zenoh_config_file)
    run_id = run_id_or_fail(run, formation_config)
    if ros2 and secure is not None:
        fail(_ROS2_SECURE)
    identity = None
    if secure is not None:
        from swarm.runtime.secure import agent_identity
        from swarm.tools.deploy.credentials import load_secure

        secure_dir, run_id = load_secure(secure, formation_config, run)
        identity = secure_dir.identity_file(agent_identity(agent_id))
    positive("--connect-timeout", connect_timeout, "number of seconds")
    if misbehave is not None:
        from swarm.agent.misbehave import check

        with user_errors(ValueError):
            check(misbehave)
    from swarm.agent.main import main

    with user_errors(TransportError, prefix=f"agent {agent_id}"), user_errors(ValueError):
        main(
            formation_config,
            agent_id,
            run=run_id,
            connect=connect,
            lockstep=lockstep,
            connect_timeout=connect_timeout,
            misbehave=misbehave,
            identity=identity,
            on_connected=lambda: _say_connected(agent_id, run_id, connect, lockstep),
            ros2=ros2,
        )
    return 0


def host(*, config, ids, connect, zenoh_config_file, run, lockstep, connect_timeout, secure) -> int:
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
    return 0


def up(
    *,
    config,
    duration,
    until_converged,
    record,
    lockstep,
    seed,
    json_out,
    run,
    delay_ms,
    jitter_ms,
    drop,
    burst,
    misbehave,
    hosts,
    noise,
    noise_rel,
    range_,
    tolerance,
    secure,
    live,
    agent_cmd,
    agent_cmd_for,
    ros2=False,
) -> int:
    from swarm.tools.launch import agent_fork
    from swarm.tools.launch.up import UpOptions, up

    if agent_fork.wanted():  # before the config's modules load numpy
        agent_fork.import_numpy_single_threaded()
    formation_config = _with_seed(load_config_or_fail(config), seed)
    fault_flags = dict(delay_ms=delay_ms, jitter_ms=jitter_ms, drop=drop, burst=burst)
    formation_config = _with_fault_flags(formation_config, fault_flags)
    formation_config = _with_sensing_flags(formation_config, noise, noise_rel, range_)
    check_tolerance(tolerance)
    _duration(duration, until_converged)
    if hosts < 0:
        fail(f"--hosts: must be 0 or more, got {hosts}")
    check_live_port(live)
    live_args = () if live is None else ("--live", str(live))
    if hosts and misbehave:
        fail(
            "--hosts: cannot be combined with --misbehave (misbehaving agents run one process each)"
        )
    if ros2 and secure is not None:
        fail(_ROS2_SECURE)
    if ros2 and hosts:
        fail("--hosts: not yet with --ros2 (one process per agent)")
    if ros2 and misbehave:
        fail("--misbehave: not yet with --ros2")
    secure_run = None
    if secure is not None:
        from swarm.tools.deploy.credentials import load_secure

        secure_run = load_secure(secure, formation_config, run)[1]
        if hosts:
            fail(
                "--hosts: cannot be combined with --secure "
                "(one identity per agent, one session per identity)"
            )
    options = UpOptions(
        duration=duration,
        until_converged=until_converged,
        record=record,
        lockstep=lockstep,
        seed=seed,
        json_out=json_out,
        run=run_id_or_fail(run, formation_config) if run else None,
        bridge_args=(
            *_fault_args(fault_flags),
            *_sensing_args(noise, noise_rel, range_, tolerance),
            *live_args,
            *(("--ros2",) if ros2 else ()),
        ),
        ros2=ros2,
        agent_args=_misbehaving_agents(misbehave or [], formation_config),
        hosts=hosts,
        foreign=_foreign_agents(agent_cmd, agent_cmd_for or [], formation_config, hosts, misbehave),
    )
    if secure is not None:
        if options.foreign is not None:
            fail(
                "--agent-cmd: not yet with --secure (your agents would need their identities "
                "wired in by hand); run either one"
            )
        options.secure, options.run = secure, secure_run
    _warn_if_fast_start(formation_config)  # once every flag is known good
    return up(config, formation_config, options)


_ROS2_SECURE = "--secure: not yet with --ros2 (the ACL covers the JSON keys only)"


def _foreign_agents(agent_cmd, agent_cmd_for, config, hosts: int, misbehave):
    """--agent-cmd / --agent-cmd-for as a `ForeignAgents` (or None), or one error line, exit 1."""
    if agent_cmd is None and not agent_cmd_for:
        return None
    from swarm.formation.graph import Formation
    from swarm.tools.launch.foreign_agents import ForeignAgents

    if hosts:
        fail("--hosts: cannot be combined with --agent-cmd / --agent-cmd-for")
    with user_errors(ValueError):
        foreign = ForeignAgents.parse(agent_cmd, agent_cmd_for, Formation(config).ids)
    for spec in misbehave or []:
        agent = spec.partition(":")[0]
        if agent.isdigit() and foreign.covers(int(agent)):
            fail(f"--misbehave: agent {agent} runs your command (--agent-cmd), not swarm agent")
    return foreign
