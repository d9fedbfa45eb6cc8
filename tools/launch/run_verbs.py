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

from swarm.runtime import bridge_events
from swarm.runtime.exit_codes import EXIT_ERROR, EXIT_OK
from swarm.tools.errors import fail, load_config_or_fail, positive, run_id_or_fail, user_errors
from swarm.tools.flags.values import check_live_port, check_tolerance

DEFAULT_DURATION = 10.0  # plant s, without --until-converged
DEFAULT_CONVERGE_LIMIT = 60.0  # plant s, with --until-converged


def _finished_config(path: str, **flags):
    """The config at `path` with every flag that changes it laid over it in one pass
    (tools/flags/overlay.py), or one error line, exit 1."""
    from swarm.tools.flags.overlay import overlay

    with user_errors(ValueError):
        return overlay(load_config_or_fail(path), **flags)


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
    """Bridge events (runtime/bridge_events.py): JSON lines on stdout (for `swarm up`), or
    short human lines on stderr, each kind by its handler."""

    def __init__(self, jsonl: bool, config_path: str, agent_flags: str = ""):
        self.agent_flags = agent_flags  # more for the suggested agent command, e.g. --lockstep
        self.jsonl = jsonl
        self.config_path = config_path
        self.broken = False
        self.human = bridge_events.Handlers(
            {
                bridge_events.Ready: self._ready,
                bridge_events.Waiting: self._waiting,
                bridge_events.Progress: self._progress,
                bridge_events.FallingBehind: self._falling_behind,
                bridge_events.Joined: self._happened,
                bridge_events.Died: self._happened,
                bridge_events.Start: self._happened,
                bridge_events.Stop: self._happened,
                bridge_events.Ros2Problem: self._ros2_problem,
            }
        )

    def __call__(self, event: bridge_events.Event) -> None:
        if not self.jsonl:
            self.human.dispatch(event)
        elif not self.broken:
            try:
                print(event.encode(), flush=True)
            except (BrokenPipeError, OSError):
                self.broken = True  # nobody listens any more; the run and its recording go on

    @staticmethod
    def _say(text: str) -> None:
        print(f"bridge: {text}", file=sys.stderr, flush=True)

    def _ready(self, event: bridge_events.Ready) -> None:
        self._say(f"run {event.run} listening on {', '.join(event.endpoints)}")
        self._say(
            f"start the agents with: swarm agent {self.config_path} --id N --run {event.run} "
            f"--connect {event.connect}{self.agent_flags}"
        )
        if event.live:
            self._say(f"live: open {event.live} in Foxglove (Open connection)")

    def _waiting(self, event: bridge_events.Waiting) -> None:
        self._say(f"waiting for agents ({event.alive}/{event.n} alive)")

    def _progress(self, event: bridge_events.Progress) -> None:
        from swarm.tools.launch.up import progress_text

        self._say(progress_text(event))

    def _falling_behind(self, event: bridge_events.FallingBehind) -> None:
        from swarm.sim_bridge.realtime import warning_text

        self._say(warning_text(event.realtime or {}, event.t))

    def _happened(self, event) -> None:  # joined, died, start, stop
        extra = {k: v for k, v in event.to_dict().items() if k not in ("event", "t")}
        self._say(f"{event.name} at t = {event.t:.2f} s {extra if extra else ''}".rstrip())

    def _ros2_problem(self, event: bridge_events.Ros2Problem) -> None:
        self._say(f"ros2: {event.text}")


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
    exchange,
    ros2=False,
) -> int:
    from swarm.runtime.session import TransportError
    from swarm.sim_bridge.bridge import BridgeOptions, Limits
    from swarm.sim_bridge.main import NothingRan, main

    formation_config = _finished_config(
        config,
        seed=seed,
        delay_ms=delay_ms,
        jitter_ms=jitter_ms,
        drop=drop,
        burst=burst,
        noise=noise,
        noise_rel=noise_rel,
        range_=range_,
        zenoh_config_file=zenoh_config_file,
        exchange=exchange,
    )
    run_id = run_id_or_fail(run, formation_config)
    check_ros2(ros2, formation_config, secure)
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
    _check_scenario(formation_config, _duration(duration, until_converged))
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
    exchange,
    ros2=False,
) -> int:
    from swarm.runtime.session import TransportError

    formation_config = _finished_config(
        config, zenoh_config_file=zenoh_config_file, exchange=exchange
    )
    run_id = run_id_or_fail(run, formation_config)
    check_ros2(ros2, formation_config, secure)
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
    return EXIT_OK


def host(
    *,
    config,
    ids,
    connect,
    zenoh_config_file,
    run,
    lockstep,
    connect_timeout,
    secure,
    exchange,
    ros2=False,
) -> int:
    from swarm.runtime.session import TransportError

    formation_config = _finished_config(
        config, zenoh_config_file=zenoh_config_file, exchange=exchange
    )
    run_id = run_id_or_fail(run, formation_config)
    check_ros2(ros2, formation_config, secure)
    positive("--connect-timeout", connect_timeout, "number of seconds")
    from swarm.agent.host import main, parse_ids

    with user_errors(ValueError):
        agent_ids = parse_ids(ids, len(formation_config.agent_ids))
    identities = None
    if secure is not None:
        # The ACL gives each agent its own identity, and a session has exactly one: a
        # secured host opens one session per agent (agent/driver.py).
        from swarm.runtime.secure import agent_identity
        from swarm.tools.deploy.credentials import load_secure

        secure_dir, run_id = load_secure(secure, formation_config, run)
        identities = {a: secure_dir.identity_file(agent_identity(a)) for a in agent_ids}
    with user_errors(TransportError, prefix=f"host {ids}"), user_errors(ValueError):
        main(
            formation_config,
            agent_ids,
            run=run_id,
            connect=connect,
            lockstep=lockstep,
            connect_timeout=connect_timeout,
            identities=identities,
            ros2=ros2,
        )
    return EXIT_OK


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
    hosts_netns,
    impair,
    transport,
    exchange,
    ros2=False,
) -> int:
    from swarm.tools.launch import agent_fork
    from swarm.tools.launch.up import UpOptions, up

    netns = _netns_hosts(hosts_netns, impair, transport, seed, lockstep, hosts, secure)
    if netns is not None:
        hosts = netns.groups

    if agent_fork.wanted():  # before the config's modules load numpy
        agent_fork.import_numpy_single_threaded()
    fault_and_sensing = dict(
        delay_ms=delay_ms,
        jitter_ms=jitter_ms,
        drop=drop,
        burst=burst,
        noise=noise,
        noise_rel=noise_rel,
        range_=range_,
    )
    formation_config = _finished_config(config, seed=seed, exchange=exchange, **fault_and_sensing)
    check_tolerance(tolerance)
    _check_scenario(formation_config, _duration(duration, until_converged))
    if hosts and _has_process_events(formation_config):
        fail("--hosts: not yet with the scenario's process events (one process per agent)")
    if hosts < 0:
        fail(f"--hosts: must be 0 or more, got {hosts}")
    agents = len(formation_config.agent_ids)
    if hosts > agents:
        fail(f"--hosts: {hosts} hosts for {agents} agents; at most one host per agent")
    if record:
        check_record_path(record)
    check_live_port(live)
    if hosts and misbehave:
        fail(
            "--hosts: cannot be combined with --misbehave (misbehaving agents run one process each)"
        )
    check_ros2(ros2, formation_config, secure)
    secure_run = None
    if secure is not None:
        from swarm.tools.deploy.credentials import load_secure

        secure_run = load_secure(secure, formation_config, run)[1]
    options = UpOptions(
        duration=duration,
        until_converged=until_converged,
        record=record,
        lockstep=lockstep,
        seed=seed,
        json_out=json_out,
        run=run_id_or_fail(run, formation_config) if run else None,
        # the bridge lays the same flags over the same file (tools/flags/table.py writes them)
        bridge_flags=dict(
            **fault_and_sensing, tolerance=tolerance, live=live, exchange=exchange, ros2=ros2
        ),
        ros2=ros2,
        agent_args=_misbehaving_agents(misbehave or [], formation_config),
        hosts=hosts,
        foreign=_foreign_agents(agent_cmd, agent_cmd_for or [], formation_config, hosts, misbehave),
    )
    if secure is not None:
        # a foreign agent gets its identity as {zenoh_config} (tools/launch/foreign_agents.py)
        options.secure, options.run = secure, secure_run
    options.netns, options.transport = netns, transport
    if netns is not None and (agent_cmd is not None or agent_cmd_for):
        fail("--hosts-netns: not yet with --agent-cmd / --agent-cmd-for")
    if transport == "quic" and (agent_cmd is not None or agent_cmd_for):
        fail("--transport quic: not yet with --agent-cmd / --agent-cmd-for (no TLS config)")
    if exchange is not None:
        if options.foreign is not None:
            fail(
                "--exchange: not yet with --agent-cmd (your agents read the config file); "
                "set exchange: in the config instead"
            )
        options.exchange = exchange  # every agent and host reads the config as the bridge does
    _warn_if_fast_start(formation_config)  # once every flag is known good
    return up(config, formation_config, options)


def _check_scenario(config, duration: float) -> None:
    """An event the run would never reach: one line, exit 1."""
    from swarm.formation.scenario import duration_errors

    for line in duration_errors(config, duration):
        fail(line)


def _has_process_events(config) -> bool:
    from swarm.formation.scenario import process_events

    return bool(process_events(config))


def _netns_hosts(hosts_netns, impair, transport, seed, lockstep, hosts, secure):
    """--hosts-netns, --impair, --transport as a `NetnsHosts` (or None), checked before
    anything starts: one error line, exit 1 (docs/network.md)."""
    from swarm.tools.launch.netns_hosts import TRANSPORTS

    if transport not in TRANSPORTS:
        fail(f"--transport: {transport!r}: one of {', '.join(TRANSPORTS)}")
    if transport == "quic" and secure is not None:
        fail("--transport quic: not yet with --secure (its router is TCP)")
    if hosts_netns is None:
        if impair is not None:
            fail("--impair: needs --hosts-netns N (the impairments are on the namespace links)")
        return None
    if hosts_netns < 1:
        fail(f"--hosts-netns: must be 1 or more, got {hosts_netns}")
    if hosts:
        fail("--hosts-netns: replaces --hosts (the agents run in N `swarm host` processes)")
    if secure is not None:
        fail("--hosts-netns: not yet with --secure")
    if lockstep and impair is not None:
        fail(
            "--impair: not with --lockstep (a real link's delay is wall-clock time; "
            "lockstep's plant time would hide it)"
        )
    from swarm.tools.launch.impair_spec import Impairment, parse
    from swarm.tools.launch.netns_hosts import NetnsHosts

    impairment, backend = Impairment(), "ours"
    if impair is not None:
        text = impair
        terms = text.split()
        if "backend=netem" in terms:
            backend, text = "netem", " ".join(t for t in terms if t != "backend=netem")
        with user_errors(ValueError, prefix="--impair"):
            impairment = parse(text)
    netns = NetnsHosts(
        groups=hosts_netns, impairment=impairment, transport=transport, backend=backend, seed=seed
    )
    netns.check()
    return netns


def check_record_path(record) -> None:
    """A recording that cannot be written, said before anything starts (the bridge would
    find out only once it had started, and word it as its own failure)."""
    import os
    from pathlib import Path

    path = Path(record)
    if path.is_dir():
        fail(f"--record {record}: is a directory; give a file name")
    for parent in path.parents:
        if parent.exists():
            if not parent.is_dir():
                fail(f"--record {record}: {parent} is not a directory")
            if not os.access(parent, os.W_OK | os.X_OK):
                fail(f"--record {record}: cannot write in {parent}")
            return


def check_ros2(ros2: bool, formation_config, secure=None) -> None:
    """--ros2 --secure in peer mode needs a directory whose ACL has the ROS 2 face's peer
    rules (runtime/ros2_acl.py): one made before them is refused in one line."""
    if ros2 and secure is not None and formation_config.exchange == "peer":
        from swarm.runtime.secure import SecureError
        from swarm.tools.deploy.credentials import check_ros2_peer_rules

        with user_errors(SecureError):
            check_ros2_peer_rules(secure)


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
