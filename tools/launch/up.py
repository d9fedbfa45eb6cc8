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
from dataclasses import dataclass
from typing import TYPE_CHECKING, Optional

from swarm.runtime.exit_codes import EXIT_ERROR
from swarm.runtime.signals import StopFlag, on_stop_signals
from swarm.tools.errors import UserError
from swarm.tools.launch import agent_fork
from swarm.tools.processes import signal_group, spawn, stop_all, swarm_command

NOTHING_RAN = "interrupted before the run started: nothing ran, nothing was recorded"

if TYPE_CHECKING:
    from swarm.tools.launch.foreign_agents import ForeignAgents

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
    bridge_args: tuple[str, ...] = ()  # more `swarm bridge` flags (the fault flags)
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
    ros2: bool = False  # the ROS 2 face (docs/ros2.md): our agents get --ros2 too


class BridgeEvents:
    """The bridge's JSON lines as events, read as they come, on this thread: `swarm up`
    keeps a single thread so that it can fork its agents (tools/launch/agent_fork.py)."""

    def __init__(self, stream):
        self.fd = stream.fileno()
        self.buffer = b""
        self.ready: deque[dict] = deque()
        self.ended = False

    def get(self, timeout: float) -> dict:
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
                self.ready.append({"event": "eof"})
                self.ended = True
                continue
            *lines, self.buffer = (self.buffer + chunk).split(b"\n")
            for line in lines:
                self._add(line)
        return self.ready.popleft()

    def _add(self, raw: bytes) -> None:
        line = raw.decode(errors="replace").strip()
        if not line:
            return
        try:
            self.ready.append(json.loads(line))
        except ValueError:
            self.ready.append({"event": "text", "text": line})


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


def progress_text(event: dict) -> str:
    error = event.get("max_edge_error")
    error_text = "-" if error is None else f"{100 * error:.2f} %"
    return (
        f"t = {event.get('t', 0.0):7.2f} s   max edge error {error_text:>9}   "
        f"agents alive {event.get('alive', 0)}/{event.get('n', 0)}"
    )


def up(config_path: str, config, options: UpOptions) -> int:
    """Run the swarm; return the exit status (0 converged, 3 not converged), or raise
    UserError (`up: ...`) when it could not run."""
    from swarm.formation.graph import Formation
    from swarm.runtime.keys import run_id_from_name

    formation = Formation(config)
    run = options.run or f"{run_id_from_name(config.name)}-{secrets.token_hex(3)}"
    swarm = swarm_command()
    bridge_args = [
        *swarm,
        "bridge",
        config_path,
        "--run",
        run,
        "--jsonl",
        "--finish-grace",
        str(AGENT_GRACE),
    ]
    if options.lockstep:
        bridge_args.append("--lockstep")
    if options.until_converged:
        bridge_args.append("--until-converged")
    if options.duration is not None:
        bridge_args += ["--duration", repr(float(options.duration))]
    if options.record:
        bridge_args += ["--record", options.record]
    if options.seed is not None:
        bridge_args += ["--seed", str(options.seed)]
    bridge_args += list(options.bridge_args)

    router = None
    if options.secure:
        from swarm.tools.deploy.secure_router import start_router

        router, endpoint_or_error = start_router(swarm, options.secure)
        if router is None:
            raise UserError(f"up: {endpoint_or_error}")
        bridge_args += ["--secure", options.secure, "--connect", endpoint_or_error]
    if options.foreign is not None:
        options.foreign.prepare(config, options.record)
    progress = Progress(formation.n)
    foreign = options.foreign
    # fork our own agents (tools/launch/agent_fork.py) unless told not to, or none is ours
    forking = agent_fork.wanted() and not (
        foreign is not None and all(foreign.covers(agent) for agent in formation.ids)
    )
    interrupted = StopFlag()  # set from a signal handler: no locks (runtime/signals.py)
    restore_signals = on_stop_signals(interrupted.set)
    progress.note("up: starting the bridge")  # each phase has its line (tests signal on them)
    bridge = spawn(bridge_args, stdout=subprocess.PIPE, stdin=subprocess.DEVNULL)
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
        restore_signals()

    if verdict is None:
        raise UserError(f"up: {error or 'the bridge ended without a verdict'}")
    verdict["interrupted"] = interrupted.is_set()
    if options.foreign is not None:
        verdict["agent_logs"] = {
            str(agent): str(path) for agent, path in options.foreign.logs.items()
        }
    print_verdict(verdict, file=sys.stderr if options.json_out else sys.stdout)
    if options.json_out:
        print(json.dumps(verdict))
    return int(verdict.get("exit_status", EXIT_ERROR))


def agent_commands(
    config_path, formation, run, endpoint, options: UpOptions, swarm
) -> list[tuple[str, list[str]]]:
    """(label, command line) of each agent process: one `swarm agent` per agent, or with
    `options.hosts` that many `swarm host` processes sharing the agents out in id order."""
    lockstep = ["--lockstep"] if options.lockstep else []
    # each agent picks its own identity from the directory
    lockstep += ["--secure", options.secure] if options.secure else []
    lockstep += ["--ros2"] if options.ros2 else []
    if options.hosts > 0:
        from swarm.agent.host import format_ids, split_ids

        return [
            (
                f"host {format_ids(ids)}",
                [
                    *swarm,
                    "host",
                    config_path,
                    "--ids",
                    format_ids(ids),
                    "--run",
                    run,
                    "--connect",
                    endpoint,
                    *lockstep,
                ],
            )
            for ids in split_ids(list(formation.ids), options.hosts)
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
                "agent",
                config_path,
                "--id",
                str(agent_id),
                "--run",
                run,
                "--connect",
                endpoint,
                *lockstep,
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
    began = time.monotonic()
    ready_by = began + READY_TIMEOUT
    endpoint = None
    nothing_ran = False
    stopping_since: Optional[float] = None
    agents_stopped = False
    verdict = None
    exited_reported: set[int] = set()
    labels: list[str] = []  # what each of `agents` runs, for messages
    while True:
        if interrupted.is_set() and stopping_since is None:
            stopping_since = time.monotonic()
            progress.note("up: stopping (signal) ...")
            signal_group(bridge, signal.SIGTERM)
            for proc in agents:
                signal_group(proc, signal.SIGTERM)
            agents_stopped = True
        if stopping_since is not None and time.monotonic() - stopping_since > BRIDGE_GRACE:
            return verdict, "the bridge did not finish in time"
        if endpoint is None and time.monotonic() > ready_by:
            return None, f"the bridge did not get ready within {READY_TIMEOUT:g} s"
        try:
            event = events.get(timeout=0.1)
        except queue.Empty:
            for index, proc in enumerate(agents):
                code = proc.poll()
                if code is not None and index not in exited_reported and not agents_stopped:
                    exited_reported.add(index)
                    progress.note(f"up: {labels[index]} exited with status {code}")
            continue
        kind = event.get("event")
        if kind == "ready":
            endpoint = event.get("connect")
            if not endpoint:
                return None, "the bridge announced no endpoint"
            if event.get("live"):
                progress.note(f"up: live: open {event['live']} in Foxglove (Open connection)")
            if stopping_since is None:
                progress.note(f"up: bridge ready; starting {len(formation.ids)} agents")
            if stopping_since is None:
                for label, args in agent_commands(
                    config_path, formation, run, endpoint, options, swarm
                ):
                    labels.append(label)
                    agents.append(_spawn_agent(label, args, options, swarm))
        elif kind == "starting":
            progress.note("up: bridge process running, opening its zenoh session")
        elif kind == "start":
            alive = len(formation.ids) - len(event.get("missing") or [])
            progress.note(
                f"up: plant started, {alive}/{len(formation.ids)} agents alive, "
                f"{time.monotonic() - began:.2f} s after the bridge was started"
            )
        elif kind == "nothing_ran":
            nothing_ran = True
        elif kind == "progress":
            progress.show(progress_text(event))
        elif kind == "falling_behind":
            from swarm.sim_bridge.realtime import warning_text

            progress.note(f"up: {warning_text(event.get('realtime') or {}, event.get('t', 0.0))}")
        elif kind == "died" and not agents_stopped:
            progress.note(
                f"up: agent {event.get('agent')} died ({event.get('reason')}) at t = {event.get('t', 0):.2f} s"
            )
        elif kind == "finished":
            if not agents_stopped:
                for proc in agents:
                    signal_group(proc, signal.SIGTERM)
                agents_stopped = True
        elif kind == "verdict":
            verdict = event.get("verdict")
        elif kind == "text":
            progress.note(event.get("text", ""))
        elif kind == "ros2_problem":
            progress.note(f"up: ros2: {event.get('text', '')}")
        elif kind == "eof":
            code = bridge.wait()
            if verdict is None and (nothing_ran or endpoint is None) and interrupted.is_set():
                return None, NOTHING_RAN
            if verdict is None:
                return None, f"the bridge exited with status {code} before its verdict"
            return verdict, None


def print_verdict(verdict: dict, file=sys.stdout) -> None:
    converged = verdict.get("converged")
    when = verdict.get("convergence_time")
    error = verdict.get("final_max_edge_error")
    head = "converged" if converged else "NOT converged"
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
        print(
            f"steady error (last 25 %): median {100 * steady['median']:.3f} %, "
            f"p95 {100 * steady['p95']:.3f} % "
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
