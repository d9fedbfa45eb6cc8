"""`swarm up`: the bridge and one real `swarm agent` process per agent, then the verdict.

The bridge picks a free loopback port and announces it (with progress, the end of
the run and the verdict) as JSON lines on its stdout; agents are started once it
is ready. When the bridge reports the run finished, the agents are stopped (they
publish a final status first), the bridge closes the recording with the verdict
and exits. SIGINT / SIGTERM to `swarm up` ends the run the same way; nothing is
left behind in any case (see tools/processes.py).
"""

from __future__ import annotations

import json
import os
import queue
import secrets
import select
import shutil
import signal
import subprocess
import sys
import time
from collections import deque
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Optional

from swarm.runtime import bridge_events
from swarm.runtime.bridge_events import Handlers
from swarm.runtime.exit_codes import EXIT_ERROR
from swarm.runtime.signals import StopFlag, on_stop_signals
from swarm.tools.errors import UserError, drop_stdout
from swarm.tools.flags.table import argv
from swarm.tools.launch import agent_fork
from swarm.tools.processes import signal_group, spawn, stop_all, swarm_command

NOTHING_RAN = "interrupted before the run started: nothing ran, nothing was recorded"

if TYPE_CHECKING:
    from swarm.tools.launch.foreign_agents import ForeignAgents
    from swarm.tools.launch.netns_hosts import NetnsHosts

READY_TIMEOUT = 30.0  # s for the bridge to announce its endpoint
BRIDGE_GRACE = 10.0  # s for the bridge to finish (final statuses, verdict, recording) once stopped
AGENT_GRACE = 3.0  # s for an agent to exit after SIGTERM


@dataclass
class UpOptions:
    duration: Optional[float] = None
    until_converged: bool = False
    record: Optional[str] = None
    lockstep: bool = False
    seed: Optional[int] = None
    json_out: bool = False
    run: Optional[str] = None
    # more `swarm bridge` flags, by keyword (the fault and sensing flags, --tolerance, --live)
    bridge_flags: dict = field(default_factory=dict)
    agent_args: Optional[dict] = (
        None  # agent id -> more `swarm agent` flags (chaos tests' --misbehave)
    )
    hosts: int = (
        0  # > 0: the agents run in this many `swarm host` processes instead of one process each
    )
    secure: Optional[str] = None  # `swarm secure init` directory: all through a secured router
    foreign: Optional[ForeignAgents] = (
        None  # agents of the user's own (tools/launch/foreign_agents.py)
    )
    fork_agents: bool = False  # set by up(): fork our own agents where possible
    # --hosts-netns: the bridge and `hosts` groups of agents on namespace hosts, maybe
    # impaired (tools/launch/netns_hosts.py); --transport: tcp, udp (docs/network.md)
    netns: Optional[NetnsHosts] = None
    transport: str = "tcp"
    client_zenoh_config: Optional[str] = None  # set by up() for quic: the CA to check with
    quic_folder: Optional[str] = None  # set by up() for quic: the run's CA, for the mesh's hosts
    exchange: Optional[str] = None  # --exchange for every agent and host (docs/exchange.md)
    ros2: bool = False  # the ROS 2 face (docs/ros2.md): our agents get --ros2 too


class BridgeEvents:
    """The bridge's JSON lines as typed events (runtime/bridge_events.py), read as they come,
    on this thread: `swarm up`
    keeps a single thread so that it can fork its agents (tools/launch/agent_fork.py)."""

    def __init__(self, stream):
        self.fd = stream.fileno()
        self.buffer = b""
        self.ready: deque[bridge_events.Event] = deque()
        self.ended = False

    def get(self, timeout: float) -> bridge_events.Event:
        """The next event; queue.Empty if none came within `timeout` s."""
        deadline = time.monotonic() + timeout
        while not self.ready:
            if self.ended:
                raise queue.Empty
            remaining = deadline - time.monotonic()
            if remaining <= 0 or not select.select([self.fd], [], [], remaining)[0]:
                raise queue.Empty
            chunk = os.read(self.fd, 65536)
            if not chunk:
                self._add(self.buffer)
                self.ready.append(bridge_events.Ended())
                self.ended = True
                continue
            *lines, self.buffer = (self.buffer + chunk).split(b"\n")
            for line in lines:
                self._add(line)
        return self.ready.popleft()

    def _add(self, raw: bytes) -> None:
        event = bridge_events.read_line(raw)  # None for a blank line; Text for a non-event
        if event is not None:
            self.ready.append(event)


class Progress:
    """One live line on stderr while the run goes (plain lines when stderr is not a terminal).

    Written by hand: a console library would cost `swarm up` a large import before it can
    start the bridge, on the path of every run's start-up."""

    CLEAR = "\r\x1b[2K"  # to the start of the line, and erase it

    def __init__(self, n: int, stream=None):
        self.stream = stream or sys.stderr
        self.n = n
        self.live = self.stream.isatty()
        self._showing = ""  # the live line now on the terminal
        self._last_plain = 0.0

    def show(self, text: str) -> None:
        if self.live:
            text = text[: shutil.get_terminal_size().columns - 1]  # a wrapped line cannot be erased
            self.stream.write(self.CLEAR + text)
            self.stream.flush()
            self._showing = text
        elif time.monotonic() - self._last_plain >= 1.0:
            self._last_plain = time.monotonic()
            print(text, file=self.stream, flush=True)

    def note(self, text: str) -> None:
        """One whole line (logs and tests grep it), above the live line."""
        showing = self._showing
        self._erase()
        print(text, file=self.stream, flush=True)
        if showing:
            self.show(showing)

    def close(self) -> None:
        self._erase()

    def _erase(self) -> None:
        if self._showing:
            self.stream.write(self.CLEAR)
            self.stream.flush()
            self._showing = ""


def progress_text(event: bridge_events.Progress) -> str:
    error = event.max_edge_error
    error_text = "-" if error is None else f"{100 * error:.2f} %"
    return (
        f"t = {event.t:7.2f} s   max edge error {error_text:>9}   "
        f"agents alive {event.alive}/{event.n}"
    )


def up(config_path: str, config, options: UpOptions) -> int:
    """Run the swarm; return the exit status (0 converged, 3 not converged), or raise
    UserError (`up: ...`) when it could not run."""
    from swarm.formation.graph import Formation
    from swarm.runtime.keys import run_id_from_name

    formation = Formation(config)
    run = options.run or run_id_from_name(config.name, suffix=f"-{secrets.token_hex(3)}")
    swarm = swarm_command()
    bridge_flags = dict(
        run=run,
        jsonl=True,
        finish_grace=AGENT_GRACE,
        lockstep=options.lockstep,
        until_converged=options.until_converged,
        duration=options.duration,
        record=options.record,
        seed=options.seed,
        **options.bridge_flags,
    )
    netns = options.netns
    if netns is not None:
        bridge_flags["listen"] = [netns.listen_endpoint()]
    elif options.transport != "tcp":
        bridge_flags["listen"] = [f"{options.transport}/127.0.0.1:0"]
    quic_folder = None
    if options.transport == "quic":  # TLS: a throw-away CA and certificate for this run
        import tempfile
        from pathlib import Path

        from swarm.tools.launch.netns_hosts import SUBNET
        from swarm.tools.launch.quic_certs import quic_configs

        quic_folder = Path(tempfile.mkdtemp(prefix="swarm-quic-"))
        try:
            bridge_file, client_file = quic_configs(
                quic_folder, f"{SUBNET}.1" if netns is not None else "127.0.0.1"
            )
        except BaseException:
            shutil.rmtree(quic_folder, ignore_errors=True)
            raise
        bridge_flags["zenoh_config_file"] = str(bridge_file)
        options.client_zenoh_config = str(client_file)
        options.quic_folder = str(quic_folder)
    interrupted = StopFlag()  # set from a signal handler: no locks (runtime/signals.py)
    restore_signals = on_stop_signals(interrupted.set)  # from here on, a signal is a stop
    router = None
    if options.secure:
        from swarm.tools.deploy.secure_router import start_router

        try:
            router, endpoint_or_error = start_router(swarm, options.secure, interrupted.is_set)
        finally:
            if router is None:
                restore_signals()
                if quic_folder is not None:
                    shutil.rmtree(quic_folder, ignore_errors=True)
        if router is None:
            raise UserError(f"up: {NOTHING_RAN if interrupted.is_set() else endpoint_or_error}")
        bridge_flags.update(secure=options.secure, connect=[endpoint_or_error])
    bridge_args = [*swarm, *argv("bridge", config_path, **bridge_flags)]
    if options.foreign is not None:
        options.foreign.prepare(config, options.record, options.secure)
    progress = Progress(formation.n)
    foreign = options.foreign
    # fork our own agents (tools/launch/agent_fork.py) unless told not to, or none is ours
    forking = (
        agent_fork.wanted()
        and netns is None  # a fork stays in this namespace
        and not (foreign is not None and all(foreign.covers(agent) for agent in formation.ids))
    )
    bridge_env = None
    if netns is not None or options.transport != "tcp":
        network = (
            netns.describe()
            if netns is not None
            else {"hosts": "loopback", "transport": options.transport, "impair": "none"}
        )
        # the recording's `network` metadata (sim_bridge/main.py, docs/network.md)
        bridge_env = {**os.environ, "SWARM_RUN_NETWORK": json.dumps(network)}
    if netns is not None:
        progress.note(
            f"up: netns: building {netns.groups + 1} hosts ({netns.describe()['impair']})"
        )
        try:
            netns.build()
        except BaseException:
            restore_signals()
            if quic_folder is not None:
                shutil.rmtree(quic_folder, ignore_errors=True)
            raise
        bridge_args = netns.wrap(netns.bridge, bridge_args)
    progress.note("up: starting the bridge")  # each phase has its line (tests signal on them)
    try:
        bridge = spawn(
            bridge_args, stdout=subprocess.PIPE, stdin=subprocess.DEVNULL, env=bridge_env
        )
    except BaseException:
        if netns is not None:
            netns.close()
        restore_signals()
        if quic_folder is not None:
            shutil.rmtree(quic_folder, ignore_errors=True)
        raise
    events = BridgeEvents(bridge.stdout)
    agents: list = []  # subprocess.Popen, or agent_fork.ForkedAgent (the same calls)
    verdict: Optional[dict] = None
    error: Optional[str] = None
    # while the bridge starts: import what the agents run, to fork them
    options.fork_agents = forking and agent_fork.warm(hosts=options.hosts > 0)
    try:
        verdict, error = _supervise(
            config_path,
            formation,
            run,
            options,
            swarm,
            bridge,
            agents,
            events,
            interrupted,
            progress,
        )
    finally:
        progress.close()
        stop_all(agents, grace=AGENT_GRACE)
        stop_all([bridge], grace=BRIDGE_GRACE)
        if router is not None:
            stop_all([router], grace=AGENT_GRACE)
        try:
            if netns is not None:
                netns.close()
        finally:
            restore_signals()
            if quic_folder is not None:
                shutil.rmtree(quic_folder, ignore_errors=True)

    if verdict is None:
        raise UserError(f"up: {error or 'the bridge ended without a verdict'}")
    verdict["interrupted"] = interrupted.is_set()
    if netns is not None:
        verdict["network"] = {**netns.describe(), **netns.stats}
        from swarm.tools.launch.netns_hosts import stats_lines

        for line in stats_lines(netns):
            progress.note(f"up: netns: {line}")
    if options.foreign is not None:
        verdict["agent_logs"] = {
            str(agent): str(path) for agent, path in options.foreign.logs.items()
        }
    try:
        print_verdict(verdict, file=sys.stderr if options.json_out else sys.stdout)
        if options.json_out:
            print(json.dumps(verdict))
        sys.stdout.flush()
    except BrokenPipeError:  # `swarm up ... | head -1`: the run's outcome is still its status
        drop_stdout()
    return int(verdict.get("exit_status", EXIT_ERROR))


def direct_peer(config, options: UpOptions) -> bool:
    """Whether the agents carry their broadcasts themselves (exchange: peer, peer_carriage:
    direct; docs/exchange.md)."""
    exchange = options.exchange or config.exchange
    return exchange == "peer" and config.peer_carriage == "direct"


def agent_commands(
    config_path, formation, run, endpoint, options: UpOptions, swarm
) -> list[tuple[str, list[str]]]:
    """(label, command line) of each agent process: one `swarm agent` per agent, or with
    `options.hosts` that many `swarm host` processes sharing the agents out in id order."""
    # each agent picks its own identity from the directory
    common = dict(
        run=run,
        connect=[endpoint],
        lockstep=options.lockstep,
        secure=options.secure,
        exchange=options.exchange,
    )
    if options.client_zenoh_config is not None:
        common["zenoh_config_file"] = options.client_zenoh_config
    if options.hosts > 0:
        from swarm.agent.host import format_ids, split_ids

        ros2 = options.ros2  # every hosted agent a node of its own (agent/ros2_bus.py)

        netns = options.netns
        # direct peer carriage across namespace hosts: each host a zenoh peer of the others
        mesh = (
            netns.mesh_files(options.quic_folder)
            if netns is not None and direct_peer(formation.config, options)
            else None
        )
        return [
            (
                f"host {format_ids(ids)}",
                [*swarm, *argv("host", config_path, ids=format_ids(ids), ros2=ros2, **common)]
                if netns is None
                else netns.wrap(
                    netns.agent_hosts[index],
                    [
                        *swarm,
                        *argv(
                            "host",
                            config_path,
                            ids=format_ids(ids),
                            ros2=ros2,
                            **{
                                **common,
                                **(
                                    {}
                                    if mesh is None
                                    else {
                                        "zenoh_config_file": mesh[index],
                                        "connect": [endpoint, *netns.mesh_connect(index)],
                                    }
                                ),
                            },
                        ),
                    ],
                ),
            )
            for index, ids in enumerate(split_ids(list(formation.ids), options.hosts))
        ]
    foreign = options.foreign
    return [
        (
            f"agent {agent_id}",
            foreign.args(
                agent_id,
                run=run,
                connect=endpoint,
                rate_hz=formation.config.rate_hz,
                lockstep=options.lockstep,
            )
            if foreign is not None and foreign.covers(agent_id)
            else [
                *swarm,
                *argv("agent", config_path, agent_id=agent_id, ros2=options.ros2, **common),
                *(options.agent_args or {}).get(agent_id, ()),
            ],
        )
        for agent_id in formation.ids
    ]


def _spawn_agent(label: str, args: list[str], options: UpOptions, swarm: list[str]):
    """One agent process, forked where it can be (tools/launch/agent_fork.py), else spawned; a
    foreign one writes its stdout and stderr to its log file."""
    foreign = options.foreign
    agent = int(label.split()[-1]) if label.startswith("agent ") else None
    if foreign is None or agent is None or not foreign.covers(agent):
        verb_at = len(swarm)
        if options.fork_agents and args[:verb_at] == swarm and agent_fork.usable(args, verb_at):
            return agent_fork.fork_agent(args, verb_at)
        return spawn(args, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL)
    output = foreign.output(agent)
    try:
        return spawn(args, stdin=subprocess.DEVNULL, **output)
    finally:
        output["stdout"].close()  # the child has its own copy


def _supervise(
    config_path, formation, run, options, swarm, bridge, agents, events, interrupted, progress
):
    """The event loop of `up`. Returns (verdict or None, error text or None)."""
    return _Supervisor(
        config_path, formation, run, options, swarm, bridge, agents, events, interrupted, progress
    ).supervise()


class _Supervisor:
    """The event loop of `up`: each of the bridge's events goes to the handler of its type
    (runtime/bridge_events.py), as ROS 2 launch hands its typed events to their handlers.
    A handler returns None to go on, or the outcome (verdict or None, error text or None)."""

    def __init__(
        self,
        config_path,
        formation,
        run,
        options,
        swarm,
        bridge,
        agents,
        events,
        interrupted,
        progress,
    ):
        self.config_path, self.formation, self.run, self.options = (
            config_path,
            formation,
            run,
            options,
        )
        self.swarm, self.bridge, self.agents, self.events = swarm, bridge, agents, events
        self.interrupted, self.progress = interrupted, progress
        self.began = time.monotonic()
        self.endpoint: Optional[str] = None
        self.nothing_ran = False
        self.stopping_since: Optional[float] = None
        self.agents_stopped = False
        self.verdict: Optional[dict] = None
        self.exited_reported: set[int] = set()
        self.labels: list[str] = []  # what each of `agents` runs, for messages
        self.started = False  # the plant has started
        self.index_of: dict[int, int] = {}  # agent id -> its process's place in `agents`
        from swarm.formation.scenario import added_agents

        # agents the scenario adds: started when the bridge says so, not at once
        self.later = added_agents(getattr(formation, "config", None))
        self.handlers = Handlers(
            {
                bridge_events.Starting: self.on_starting,
                bridge_events.Ready: self.on_ready,
                bridge_events.Start: self.on_start,
                bridge_events.NothingRan: self.on_nothing_ran,
                bridge_events.Progress: self.on_progress,
                bridge_events.FallingBehind: self.on_falling_behind,
                bridge_events.Died: self.on_died,
                bridge_events.Finished: self.on_finished,
                bridge_events.Verdict: self.on_verdict,
                bridge_events.Text: self.on_text,
                bridge_events.Ros2Problem: self.on_ros2_problem,
                bridge_events.AgentKill: self.on_agent_kill,
                bridge_events.AgentStop: self.on_agent_stop,
                bridge_events.AgentContinue: self.on_agent_continue,
                bridge_events.AgentStart: self.on_agent_start,
                bridge_events.GustStart: self.on_scenario_event,
                bridge_events.FaultStart: self.on_scenario_event,
                bridge_events.BlindStart: self.on_scenario_event,
                bridge_events.WaypointChange: self.on_scenario_event,
                bridge_events.Ended: self.on_ended,
            }
        )

    def supervise(self) -> tuple[Optional[dict], Optional[str]]:
        while True:
            outcome = self._on_time()
            if outcome is not None:
                return outcome
            try:
                event = self.events.get(timeout=0.1)
            except queue.Empty:
                outcome = self._note_exited_agents()
                if outcome is not None:
                    return outcome
                continue
            outcome = self.handlers.dispatch(event)
            if outcome is not None:
                return outcome

    def _on_time(self):
        """Stop on a signal; give up when the bridge takes too long to get ready or to end."""
        if self.interrupted.is_set() and self.stopping_since is None:
            self.stopping_since = time.monotonic()
            self.progress.note("up: stopping (signal) ...")
            signal_group(self.bridge, signal.SIGTERM)
            self._stop_agents()
        if (
            self.stopping_since is not None
            and time.monotonic() - self.stopping_since > BRIDGE_GRACE
        ):
            return self.verdict, "the bridge did not finish in time"
        if self.endpoint is None and time.monotonic() > self.began + READY_TIMEOUT:
            return None, f"the bridge did not get ready within {READY_TIMEOUT:g} s"
        return None

    def _stop_agents(self) -> None:
        netns = self.options.netns
        if netns is not None and self.started and not self.agents_stopped:
            try:  # which hosts hold links with which, while every session is still up
                netns.stats["sessions"] = netns.sessions()
            except (OSError, subprocess.SubprocessError):
                pass
        for proc in self.agents:
            signal_group(proc, signal.SIGTERM)
            signal_group(proc, signal.SIGCONT)  # a scenario's stopped agent must hear it
        self.agents_stopped = True

    def _note_exited_agents(self):
        """Say which agents exited; one that exits before the plant started ends the run
        at once, naming it (there is no run to blame on the law)."""
        if self.agents_stopped:
            return None
        for index, proc in enumerate(self.agents):
            code = proc.poll()
            if code is not None and index not in self.exited_reported:
                self.exited_reported.add(index)
                self.progress.note(f"up: {self.labels[index]} exited with status {code}")
                if not self.started:
                    return None, _died_before_start(self.labels[index], code, self.options)
        return None

    # ---- the handlers, one per event type ------------------------------------------------------

    def on_starting(self, event: bridge_events.Starting) -> None:
        self.progress.note("up: bridge process running, opening its zenoh session")

    def on_ready(self, event: bridge_events.Ready):
        self.endpoint = event.connect
        if not self.endpoint:
            return None, "the bridge announced no endpoint"
        if event.live:
            self.progress.note(f"up: live: open {event.live} in Foxglove (Open connection)")
        if self.stopping_since is not None:
            return None
        self.progress.note(f"up: bridge ready; starting {len(self.formation.ids)} agents")
        for agent, (label, args) in zip(self._ids(), self._commands()):
            if agent in self.later:
                continue
            self._launch(agent, label, args)
        return None

    def _ids(self) -> list:
        """The agent of each of `agent_commands`' lines (None for a `swarm host`'s)."""
        return [None] * self.options.hosts if self.options.hosts > 0 else list(self.formation.ids)

    def _commands(self):
        return agent_commands(
            self.config_path, self.formation, self.run, self.endpoint, self.options, self.swarm
        )

    def _launch(self, agent, label: str, args: list) -> None:
        if agent is not None:
            self.index_of[agent] = len(self.agents)
        self.labels.append(label)
        self.agents.append(_spawn_agent(label, args, self.options, self.swarm))

    def on_start(self, event: bridge_events.Start) -> None:
        self.started = True
        if self.options.netns is not None:
            self.options.netns.start_loss()  # loss from the plant's start (netns_hosts.py)
        n = len(self.formation.ids)
        alive = n - len(event.missing or []) - len(self.later)  # the scenario adds some later
        self.progress.note(
            f"up: plant started, {alive}/{n} agents alive, "
            f"{time.monotonic() - self.began:.2f} s after the bridge was started"
        )

    def on_nothing_ran(self, event: bridge_events.NothingRan) -> None:
        self.nothing_ran = True

    def on_progress(self, event: bridge_events.Progress) -> None:
        self.progress.show(progress_text(event))

    def on_falling_behind(self, event: bridge_events.FallingBehind) -> None:
        from swarm.sim_bridge.realtime import warning_text

        self.progress.note(f"up: {warning_text(event.realtime or {}, event.t)}")

    def on_died(self, event: bridge_events.Died) -> None:
        if not self.agents_stopped:
            self.progress.note(
                f"up: agent {event.agent} died ({event.reason}) at t = {event.t:.2f} s"
            )

    # ---- the scenario's process events: the bridge says when, this acts on the process ----

    def _process(self, agent: int):
        index = self.index_of.get(agent)
        return None if index is None else self.agents[index]

    def on_agent_kill(self, event: bridge_events.AgentKill) -> None:
        proc = self._process(event.agent)
        if proc is not None and proc.poll() is None:
            signal_group(proc, signal.SIGKILL)
            try:
                proc.wait(timeout=AGENT_GRACE)
            except subprocess.TimeoutExpired:
                pass
        self.exited_reported.add(self.index_of.get(event.agent, -1))
        code = None if proc is None else proc.poll()
        self.progress.note(
            f"up: scenario[{event.index}]: SIGKILL agent {event.agent} at t = {event.t:.2f} s"
            + ("" if code is None else f" (its process exited with status {code})")
        )

    def on_agent_stop(self, event: bridge_events.AgentStop) -> None:
        proc = self._process(event.agent)
        if proc is not None:
            signal_group(proc, signal.SIGSTOP)
        self.progress.note(
            f"up: scenario[{event.index}]: SIGSTOP agent {event.agent} at t = {event.t:.2f} s"
        )

    def on_agent_continue(self, event: bridge_events.AgentContinue) -> None:
        proc = self._process(event.agent)
        if proc is not None:
            signal_group(proc, signal.SIGCONT)
        self.progress.note(
            f"up: scenario[{event.index}]: SIGCONT agent {event.agent} at t = {event.t:.2f} s"
        )

    def on_agent_start(self, event: bridge_events.AgentStart) -> None:
        if self.agents_stopped or self.endpoint is None:
            return
        old = self.index_of.get(event.agent)
        commands = dict(zip(self._ids(), self._commands()))
        label, args = commands[event.agent]
        self._launch(event.agent, label, args)
        if old is not None:
            self.exited_reported.add(old)  # the old process was killed: no news
        self.progress.note(
            f"up: scenario[{event.index}]: a new process for agent {event.agent} at t = {event.t:.2f} s"
        )

    def on_scenario_event(self, event) -> None:
        self.progress.note(f"up: scenario[{event.index}]: {event.name} at t = {event.t:.2f} s")

    def on_ros2_problem(self, event: bridge_events.Ros2Problem) -> None:
        self.progress.note(f"up: ros2: {event.text}")

    def on_finished(self, event: bridge_events.Finished) -> None:
        if not self.agents_stopped:
            self._stop_agents()

    def on_verdict(self, event: bridge_events.Verdict) -> None:
        self.verdict = event.verdict

    def on_text(self, event: bridge_events.Text) -> None:
        self.progress.note(event.text)

    def on_ended(self, event: bridge_events.Ended):
        code = self.bridge.wait()
        if self.verdict is None:
            if (self.nothing_ran or self.endpoint is None) and self.interrupted.is_set():
                return None, NOTHING_RAN
            return None, f"the bridge exited with status {code} before its verdict"
        return self.verdict, None


def _died_before_start(label: str, code: int, options: UpOptions) -> str:
    """Why the run ends before its start: one of its agent processes exited."""
    text = f"{label} exited with status {code} before the run started"
    logs = {} if options.foreign is None else options.foreign.logs
    agent = int(label.split()[-1]) if label.startswith("agent ") else None
    if agent in logs:
        return f"{text}; its log: {logs[agent]}"
    return f"{text} (its output is above)"


def _before(verdict: dict) -> bool:
    """Whether the last quarter of the run began before it converged."""
    when, duration = verdict.get("convergence_time"), verdict.get("duration") or 0.0
    return when is not None and when > 0.75 * duration


def print_verdict(verdict: dict, file=sys.stdout) -> None:
    converged = verdict.get("converged")
    when = verdict.get("convergence_time")
    error = verdict.get("final_max_edge_error")
    head = "converged" if converged else "NOT converged"
    if verdict.get("reason"):  # bodies collided (formation/bodies.py)
        head += f" ({verdict['reason']})"
    if converged and when is not None:
        head += f" at t = {when:.2f} s"
    error_text = "n/a" if error is None else f"{100 * error:.3f} %"
    from swarm.tools.wording import flips_text

    print(
        f"{head}; final max edge error {error_text}; {flips_text(verdict)}; "
        f"flipped now {verdict.get('flipped_cliques')}; {verdict.get('duration', 0):.2f} s "
        f"({verdict.get('mode')}, stopped by {verdict.get('stopped_by')})",
        file=file,
    )
    steady = verdict.get("steady_error") or {}
    if steady.get("median") is not None:
        # The window is the run's last quarter, whatever happened in it: under
        # --until-converged most of it comes before convergence, so it says so.
        duration = verdict.get("duration") or 0.0
        print(
            f"max edge error over the last 25 % of the run (t = {0.75 * duration:.2f} to "
            f"{duration:.2f} s{', partly before convergence' if _before(verdict) else ''}): "
            f"median {100 * steady['median']:.3f} %, p95 {100 * steady['p95']:.3f} % "
            f"(tolerance {100 * verdict.get('edge_tol', 0.01):g} %)",
            file=file,
        )
    from swarm.sim_bridge.realtime import verdict_lines

    for line in verdict_lines(verdict.get("realtime")):
        print(line, file=file)
    if verdict.get("out_of_range_ticks"):
        print(
            f"out of sensor range: {verdict['out_of_range_ticks']} agent-ticks held still "
            f"(agents {verdict.get('agents_out_of_range')})",
            file=file,
        )
    from swarm.tools.recording.mission_lines import mission_lines

    for line in mission_lines(verdict):
        print(line, file=file)
    table = verdict.get("per_agent") or {}
    if table:
        print(
            f"{'agent':>5} {'alive':>5} {'overruns':>8} {'stale':>6} {'sent':>7} {'delivered':>9} "
            f"{'superseded':>10} {'lost':>6} {'malformed':>9}",
            file=file,
        )
        for agent, row in table.items():

            def cell(key, row=row):
                value = row.get(key)
                return "-" if value is None else str(value)

            print(
                f"{agent:>5} {('yes' if row.get('alive') else 'no'):>5} {cell('overruns'):>8} "
                f"{cell('stale_ticks'):>6} {cell('sent'):>7} {cell('delivered'):>9} "
                f"{cell('superseded'):>10} {cell('lost'):>6} {cell('malformed'):>9}",
                file=file,
            )
    for agent, path in (verdict.get("agent_logs") or {}).items():
        print(f"agent {agent} (--agent-cmd) log: {path}", file=file)
