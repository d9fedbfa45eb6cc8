"""`swarm sweep --pool`: a sweep's runs on warm processes (docs/sweeps.md).

A pool is one `swarm pool-bridge` process and one `swarm pool-agent` process per agent
(the layout of `swarm up`), started once and reused run after run. Each run goes to the
pool as one message carrying what the fresh path's `swarm up` command line would carry
(`request_for`); every member builds the run's objects afresh on the run's own keys and
reports on `done/<member>`. A member that dies, or a run that times out, fails that run
with one clear error; the pool is then stopped and the next run gets a new one. A run the
pool cannot take (another set of agent ids, another transport) runs the fresh way.
"""

from __future__ import annotations

import collections
import dataclasses
import json
import os
import queue
import secrets
import subprocess
import threading
import time
from pathlib import Path
from typing import Optional

from swarm.runtime import bridge_events
from swarm.runtime.heap import uncollected_then_frozen
from swarm.tools.errors import ToolError
from swarm.tools.flags.table import argv
from swarm.tools.launch.up import AGENT_GRACE  # s the bridge waits for the agents' final statuses
from swarm.tools.sweep.grid import RunOutcome, RunSpec, SwarmUpRunner

READY_TIMEOUT = 60.0  # s for a new pool's members to listen
STRAGGLER_GRACE = 5.0  # s after the bridge's verdict before members still running are reset
TAIL = 5  # stderr lines kept per member, for error messages


class PoolError(ToolError, RuntimeError):
    """A pool could not start or a run on it failed; `str(error)` is one line."""


def request_for(spec: RunSpec, run: str):
    """The run request of `spec`: the config and options the bridge of the fresh path
    (`SwarmUpRunner`'s `swarm up` command line, then `swarm up`'s bridge) would hold."""
    from swarm.runtime.pool_messages import RunRequest
    from swarm.runtime.run_config import load_config
    from swarm.tools.flags.overlay import faults_from_flags

    s = spec.settings
    config = load_config(spec.config_path)
    # the fresh path passes these through `--flag {value:g}` and then repr(float(...))
    faults = faults_from_flags(
        config.faults,
        delay_ms=float(f"{spec.cell.delay_ms:g}"),
        jitter_ms=float(f"{s.jitter_ms:g}") if s.jitter_ms else None,
        drop=float(f"{spec.cell.drop:g}"),
        peer=config.exchange == "peer",  # the flags' faults go on the agent-to-agent links
    )
    if faults is not config.faults:
        config = config.model_copy(update={"faults": faults})
    request = RunRequest(
        run=run,
        config=config.model_dump(mode="json"),
        lockstep=s.lockstep,
        duration=float(f"{s.duration:g}"),
        until_converged=s.until_converged,
        tolerance=s.tolerance,
        seed=None,
        record=str(spec.record_path),
        finish_grace=AGENT_GRACE,
    )
    return request, config


class _Member:
    """One process of a pool (a subprocess.Popen, or a forked agent_fork.ForkedAgent: the
    same calls), its stderr tail drained on a thread once `drain()` is called."""

    def __init__(self, name: str, popen, stderr):
        self.name = name
        self.popen = popen
        self.tail: collections.deque[str] = collections.deque(maxlen=TAIL)
        self._stderr = stderr
        self._drainer: Optional[threading.Thread] = None

    def drain(self) -> None:
        if self._drainer is None and self._stderr is not None:
            self._drainer = threading.Thread(target=self._drain, args=(self._stderr,), daemon=True)
            self._drainer.start()

    def _drain(self, stream) -> None:
        with stream:
            for line in stream:
                if line.strip():
                    self.tail.append(line.strip())

    def forget_output(self) -> None:
        """Close its stderr if it was never drained (a pool that never got going)."""
        if self._drainer is None and self._stderr is not None:
            self._stderr.close()
            self._stderr = None

    def death(self) -> Optional[str]:
        code = self.popen.poll()
        if code is None:
            return None
        if self._drainer is not None:
            self._drainer.join(timeout=0.5)  # its last words, if it had any
        last = f": {self.tail[-1]}" if self.tail else ""
        return f"pool member {self.name} (pid {self.popen.pid}) exited with status {code}{last}"


def _start_member(args: list[str], verb_at: int, fork: bool, name: str, stdout: bool = False):
    """(process, its stdout as text or None, its stderr as text): `args` forked from this
    process where `fork` and agent_fork allows it now, else spawned."""
    from swarm.tools.launch import agent_fork
    from swarm.tools.processes import spawn

    if not (fork and agent_fork.usable(args, verb_at)):
        popen = spawn(
            args,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE if stdout else subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
            bufsize=1 if stdout else -1,
        )
        return popen, popen.stdout, popen.stderr
    pipes = [os.pipe() for _ in range(2 if stdout else 1)]  # (read, write): stderr, stdout
    try:
        child = agent_fork.fork_agent(
            args,
            verb_at,
            stdout=pipes[1][1] if stdout else None,
            stderr=pipes[0][1],
            name=name,
        )
    except BaseException:
        for read, write in pipes:
            os.close(read)
            os.close(write)
        raise
    for _, write in pipes:
        os.close(write)  # the child's copies are its own
    streams = [open(read, encoding=None) for read, _ in pipes]
    return child, streams[1] if stdout else None, streams[0]


class Pool:
    """One warm pool: its processes, and a client session on its bridge."""

    def __init__(self, config_path: Path, config):
        from swarm.formation.graph import Formation
        from swarm.runtime.keys import PoolKeys

        self.id = f"pool-{secrets.token_hex(4)}"
        self.keys = PoolKeys(self.id)
        self.config_path = Path(config_path)
        self.ids = tuple(Formation(config).ids)
        self.transport = config.transport
        self.members: dict[str, _Member] = {}
        self.present: set[str] = set()  # members whose liveliness token is up
        self._presence = threading.Event()  # set when `present` changes
        self.done: queue.SimpleQueue = queue.SimpleQueue()
        self.session = None
        self.healthy = True
        self.runs = 0
        self._entities: list = []
        self._bridge_out = None

    def fits(self, config) -> bool:
        from swarm.formation.graph import Formation

        return tuple(Formation(config).ids) == self.ids and config.transport == self.transport

    # ---- start and stop -------------------------------------------------------------------

    def start(self, timeout: float = READY_TIMEOUT) -> None:
        self.launch()
        self.wait_ready(timeout)

    def launch(self, fork: bool = False) -> None:
        """Start the pool's processes, each forked from this process where `fork` and
        tools/launch/agent_fork.py allow it (then this process must have imported
        `agent_fork.POOL_MODULES`), else spawned. Starts no thread, so that the members of
        several pools can be forked one after another."""
        from swarm.agent.pool_agent import member_name
        from swarm.tools.processes import swarm_command

        swarm = swarm_command()
        # a port chosen here, so that every member starts at once (the agents retry until
        # the bridge listens); if another process takes it first, the bridge fails to
        # start and so does this pool, with that error
        listen = f"tcp/127.0.0.1:{_free_port()}"
        bridge, self._bridge_out, stderr = _start_member(
            [*swarm, *argv("pool-bridge", str(self.config_path), pool=self.id, listen=[listen])],
            len(swarm),
            fork,
            "p-bridge",
            stdout=True,
        )
        self.members["bridge"] = _Member("bridge", bridge, stderr)
        for agent in self.ids:
            name = member_name([agent])
            args = [
                *swarm,
                *argv(
                    "pool-agent",
                    str(self.config_path),
                    pool=self.id,
                    ids=str(agent),
                    connect=[listen],
                ),
            ]
            process, _, stderr = _start_member(args, len(swarm), fork, f"p-agent {agent}")
            self.members[name] = _Member(name, process, stderr)

    def wait_ready(self, timeout: float = READY_TIMEOUT) -> None:
        """Once launched: connect to the bridge and wait until every member listens."""
        deadline = time.monotonic() + timeout
        self.drain()
        endpoint = self._endpoint(self.members["bridge"], deadline)
        self._connect(endpoint)
        while True:
            self._presence.clear()
            if not set(self.members) - self.present:
                return
            dead = self._dead()
            if dead:
                raise PoolError(f"could not start: {dead}")
            if time.monotonic() > deadline:
                missing = ", ".join(sorted(set(self.members) - self.present))
                raise PoolError(f"could not start: {missing} not listening after {timeout:g} s")
            # woken by the last token (a 20 ms sleep had the first run start 10 ms late
            # on average), still polled for a member's death
            self._presence.wait(0.02)

    def drain(self) -> None:
        """Read the members' stderr from now on (threads)."""
        for member in self.members.values():
            member.drain()

    def _endpoint(self, bridge: _Member, deadline: float) -> str:
        events: queue.SimpleQueue = queue.SimpleQueue()
        stream, self._bridge_out = self._bridge_out, None

        def read() -> None:
            with stream:
                for line in stream:  # drained to the end: a full pipe would block the bridge
                    events.put(bridge_events.read_line(line))  # runtime/bridge_events.py

        threading.Thread(target=read, daemon=True).start()
        while time.monotonic() < deadline:
            try:
                event = events.get(timeout=0.1)
            except queue.Empty:
                dead = bridge.death()
                if dead:
                    raise PoolError(f"could not start: {dead}") from None
                continue
            if isinstance(event, bridge_events.Ready) and event.connect:
                return event.connect
        raise PoolError("could not start: the pool's bridge announced no endpoint in time")

    def _connect(self, endpoint: str) -> None:
        import zenoh

        from swarm.runtime.pool_messages import PoolMessageError, decode_done
        from swarm.runtime.session import open_session, zenoh_config

        self.session = open_session(zenoh_config(self.transport, "agent", connect=[endpoint]))

        def on_done(sample) -> None:
            try:
                self.done.put(decode_done(sample.payload.to_bytes()))
            except PoolMessageError:
                pass  # only the pool's own members publish there

        def on_member(sample) -> None:
            name = self.keys.member_of(str(sample.key_expr))
            if name is None:
                return
            if sample.kind == zenoh.SampleKind.PUT:
                self.present.add(name)
            else:
                self.present.discard(name)
            self._presence.set()

        self._run = self.session.declare_publisher(self.keys.run)
        self._reset = self.session.declare_publisher(self.keys.reset)
        self._entities = [
            self._run,
            self._reset,
            self.session.declare_subscriber(self.keys.every_done, on_done),
            self.session.liveliness().declare_subscriber(
                self.keys.every_member, on_member, history=True
            ),
        ]

    def close(self) -> None:
        from swarm.tools.processes import stop_all

        self.healthy = False
        for entity in self._entities:
            try:
                entity.undeclare()
            except Exception:  # the session may be gone already
                pass
        self._entities = []
        if self.session is not None:
            self.session.close()
            self.session = None
        stop_all([member.popen for member in self.members.values()], grace=AGENT_GRACE)
        for member in self.members.values():
            member.forget_output()
        if self._bridge_out is not None:  # never read
            self._bridge_out.close()
            self._bridge_out = None

    def _dead(self) -> Optional[str]:
        for member in self.members.values():
            death = member.death()
            if death:
                return death
        for name in self.members:  # alive, but its session is gone
            if self.runs and name not in self.present:
                return f"pool member {name} (pid {self.members[name].popen.pid}) left the pool"
        return None

    # ---- a run ----------------------------------------------------------------------------

    def run(self, request, timeout_s: float) -> RunOutcome:
        """One run on the pool; the pool is marked unhealthy if it cannot take another."""
        from swarm.runtime.pool_messages import encode_request, encode_run_id

        start = time.monotonic()
        self.runs += 1
        dead = self._dead()
        if dead:
            self.healthy = False
            return RunOutcome(exit_code=1, error=f"{dead} before run {request.run}")
        while True:  # what is left of an earlier run
            try:
                self.done.get_nowait()
            except queue.Empty:
                break
        self._run.put(encode_request(request))
        waiting = set(self.members)
        verdict, errors = None, []
        bridge_done_at = None
        reset_sent = False
        while waiting:
            now = time.monotonic()
            try:
                done = self.done.get(timeout=0.05)
            except queue.Empty:
                dead = self._dead()
                if dead or now - start > timeout_s:
                    self._reset.put(encode_run_id(request.run))
                    self.healthy = False
                    why = (
                        f"{dead} during run {request.run}"
                        if dead
                        else f"timed out after {timeout_s:g} s"
                    )
                    return RunOutcome(exit_code=1, error=f"pool: {why}", wall_s=now - start)
                late = bridge_done_at is not None and now - bridge_done_at > STRAGGLER_GRACE
                if late and not reset_sent:
                    self._reset.put(encode_run_id(request.run))  # a member missed the end
                    reset_sent = True
                continue
            if done.run != request.run or done.member not in waiting:
                continue
            waiting.discard(done.member)
            if done.error:
                errors.append(f"{done.member}: {done.error}")
                if not reset_sent:  # the others stop too
                    self._reset.put(encode_run_id(request.run))
                    reset_sent = True
            if done.member == "bridge":
                verdict, bridge_done_at = done.verdict, time.monotonic()
        wall = time.monotonic() - start
        if errors or verdict is None:
            return RunOutcome(
                exit_code=1, wall_s=wall, error="pool: " + ("; ".join(errors) or "no verdict")
            )
        verdict["interrupted"] = False  # as `swarm up` says of a run it was not asked to stop
        return RunOutcome(
            exit_code=int(verdict.get("exit_status", 1)), verdict=verdict, wall_s=wall
        )


class PoolRunner:
    """Runs a sweep's runs on warm pools, at most one per worker (`--jobs`), reused run
    after run; a run no pool can take runs fresh, through `SwarmUpRunner`."""

    def __init__(self, timeout_s: float):
        self.timeout_s = timeout_s
        self.fresh = SwarmUpRunner(timeout_s)
        self.pools_started = 0
        self.pool_runs = 0  # runs handed to a pool (whatever their outcome)
        self.fresh_runs = 0
        self._idle: list[Pool] = []
        self._busy: set[Pool] = set()
        self._lock = threading.Lock()
        self._closed = False

    def prestart(self, spec: RunSpec, count: int = 1) -> None:
        """Start `count` pools for runs like `spec` now, from the thread that forks: call it
        before this process starts any thread (the sweep's workers, a progress bar), and
        the members are forked from this process, their imports done once, here
        (tools/launch/agent_fork.py, SWARM_AGENT_START), else spawned. A pool that fails to start
        here is dropped; the run that needs one then starts its own, and says why if that
        fails too. Nothing starts for a run that no pool would take."""
        from swarm.formation.errors import ConfigError
        from swarm.tools.launch import agent_fork

        try:
            request, config = request_for(spec, "pending")
        except (ConfigError, ValueError, OSError):
            return
        if not _survives_json(config, request.config):
            return
        with uncollected_then_frozen():
            fork = agent_fork.wanted() and agent_fork.warm(
                modules=agent_fork.POOL_MODULES, optional=agent_fork.POOL_OPTIONAL_MODULES
            )
        pools = []  # busy while they start: close() stops them, on an interrupt too
        try:
            for _ in range(count):
                pool = Pool(spec.config_path, config)
                pools.append(pool)
                with self._lock:
                    self._busy.add(pool)
                    self.pools_started += 1
                pool.launch(fork)
            for pool in pools:
                pool.drain()
        except Exception:  # e.g. out of processes: the runs try again
            for pool in pools:
                self._drop(pool)
            return
        for pool in pools:
            try:
                pool.wait_ready()
            except Exception:
                self._drop(pool)
                continue
            self._give_back(pool)

    def _drop(self, pool: Pool) -> None:
        pool.close()
        with self._lock:
            self._busy.discard(pool)

    def __call__(self, spec: RunSpec) -> RunOutcome:
        from swarm.formation.errors import ConfigError
        from swarm.runtime.keys import run_id_from_name

        try:
            request, config = request_for(spec, "pending")
            run = run_id_from_name(config.name, suffix=f"-{secrets.token_hex(3)}")  # as `swarm up`
            request = dataclasses.replace(request, run=run)
        except (ConfigError, ValueError, OSError):
            return self._fresh(spec)  # the fresh path says what is wrong, as it always has
        if not _survives_json(config, request.config):
            return self._fresh(spec)
        try:
            pool = self._take(spec, config)
        except PoolError as error:
            return RunOutcome(exit_code=1, error=f"pool: {error}")
        if pool is None:
            return self._fresh(spec)
        spec.record_path.parent.mkdir(parents=True, exist_ok=True)
        with self._lock:
            self.pool_runs += 1
        try:
            outcome = pool.run(request, self.timeout_s)
        except Exception as error:  # the controller's own session failed: this pool is done
            pool.healthy = False
            why = "the sweep was stopped" if self._closed else f"{type(error).__name__}: {error}"
            outcome = RunOutcome(exit_code=1, error=f"pool: {why}")
        if self._closed and not outcome.ok:
            outcome.error = "pool: the sweep was stopped during this run"
        self._give_back(pool)
        return outcome

    def _fresh(self, spec: RunSpec) -> RunOutcome:
        with self._lock:
            self.fresh_runs += 1
        return self.fresh(spec)

    def _take(self, spec: RunSpec, config) -> Optional[Pool]:
        with self._lock:
            if self._closed:
                raise PoolError("the sweep is stopping")
            for pool in self._idle:
                if pool.fits(config):
                    self._idle.remove(pool)
                    self._busy.add(pool)
                    return pool
            others, self._idle = self._idle, []
        for pool in others:  # of another formation or transport: make room
            pool.close()
        pool = Pool(spec.config_path, config)
        with self._lock:
            self._busy.add(pool)
            self.pools_started += 1
        try:
            pool.start()
        except Exception as error:
            self._drop(pool)
            raise PoolError(str(error)) from None
        return pool

    def _give_back(self, pool: Pool) -> None:
        with self._lock:
            self._busy.discard(pool)
            keep = pool.healthy and not self._closed
            if keep:
                self._idle.append(pool)
        if not keep:
            pool.close()

    def close(self) -> None:
        """Stop every pool (idle or busy) and every fresh run in flight."""
        with self._lock:
            self._closed = True
            pools, self._idle = [*self._idle, *self._busy], []
        self.fresh.kill_all()
        for pool in pools:
            pool.close()

    kill_all = close  # what `Sweep.run` calls on an interrupt


def _free_port() -> int:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def _survives_json(config, data: dict) -> bool:
    """Whether the members, parsing `data`, hold the very config of the fresh path."""
    from swarm.runtime.run_config import parse_config

    try:
        return parse_config(json.loads(json.dumps(data))) == config
    except Exception:
        return False
