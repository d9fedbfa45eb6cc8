"""Real processes for the runtime benchmarks: a `swarm bridge`, agents, an observer.

    with Processes() as procs:
        path = procs.write_config(config)                    # a FormationConfig -> temp YAML
        bridge = procs.bridge(path, "--duration", "30")      # waits for its "ready" event
        procs.agents(path, range(1, 11), bridge)             # `swarm agent` processes
        bridge.wait_event(bridge_events.Start, timeout=30)
        session = procs.observer(config, bridge)             # a client session on the bridge

Every child runs in its own process group and dies with this process
(tools/processes.py); leaving the `with` block stops them all (SIGTERM, then SIGKILL)
and closes the observer session.
"""

from __future__ import annotations

import queue
import subprocess
import tempfile
import threading
import time
from pathlib import Path
from typing import Iterable, Optional, TypeVar

from swarm.runtime import bridge_events
from swarm.tools.errors import ToolError
from swarm.tools.processes import spawn, stop_all, swarm_command

E = TypeVar("E", bound=bridge_events.Event)


class BenchError(ToolError):
    """A benchmark could not run (a process failed to start, nothing arrived)."""


def status_spans(payloads: Iterable[bytes]) -> dict:
    """Per agent id: (its first, its last) decoded status among `payloads`, in order;
    malformed ones are skipped. Statuses are cumulative, so last minus first is the span."""
    from swarm.runtime.messages import DecodeError, decode_status

    first: dict = {}
    last: dict = {}
    for payload in payloads:
        try:
            status = decode_status(payload)
        except DecodeError:
            continue
        first.setdefault(status.id, status)
        last[status.id] = status
    return {agent: (first[agent], last[agent]) for agent in first}


class BridgeProcess:
    """A `swarm bridge --jsonl` child; its events arrive stamped with `time.monotonic()`."""

    def __init__(self, popen: subprocess.Popen):
        self.popen = popen
        self.events: queue.Queue[tuple[float, bridge_events.Event]] = queue.Queue()
        self.seen: list[tuple[float, bridge_events.Event]] = []
        self.endpoint: Optional[str] = None
        self.run: Optional[str] = None
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.popen.stdout:
            event = bridge_events.read_line(line)  # runtime/bridge_events.py; None if blank
            if event is not None:
                self.events.put((time.monotonic(), event))
        self.events.put((time.monotonic(), bridge_events.Ended()))

    def drain_events(self) -> list[tuple[float, bridge_events.Event]]:
        """Every event that arrived since the last look, without waiting."""
        out = []
        while True:
            try:
                stamped = self.events.get_nowait()
            except queue.Empty:
                return out
            self.seen.append(stamped)
            out.append(stamped)

    def wait_event(self, kind: type[E], timeout: float) -> tuple[float, E]:
        """(arrival time, event) of the next event of type `kind` (runtime.bridge_events);
        BenchError on timeout or exit."""
        deadline = time.monotonic() + timeout
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise BenchError(f"the bridge sent no {kind.name!r} event within {timeout:g} s")
            try:
                stamped = self.events.get(timeout=remaining)
            except queue.Empty:
                continue
            self.seen.append(stamped)
            event = stamped[1]
            if isinstance(event, kind):
                return stamped
            if isinstance(event, bridge_events.Ended):
                raise BenchError(
                    f"the bridge exited (status {self.popen.wait()}) before a {kind.name!r} event"
                )


class Processes:
    def __init__(self) -> None:
        self.swarm = swarm_command()
        self.children: list[subprocess.Popen] = []
        self.bridges: list[BridgeProcess] = []
        self.sessions = []
        self._dir = tempfile.TemporaryDirectory(prefix="swarm-bench-")

    def __enter__(self) -> Processes:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def directory(self) -> Path:
        return Path(self._dir.name)

    def write_config(self, config, name: str = "bench.yaml") -> str:
        """A FormationConfig (or a config dict) as a YAML file the children can load."""
        import yaml

        data = config if isinstance(config, dict) else config.model_dump(mode="json")
        path = self.directory / name
        path.write_text(yaml.safe_dump(data, sort_keys=False))
        return str(path)

    def bridge(self, config_path: str, *args: str, ready_timeout: float = 30.0) -> BridgeProcess:
        popen = spawn(
            [*self.swarm, "bridge", config_path, "--jsonl", *args],
            stdout=subprocess.PIPE,
            stdin=subprocess.DEVNULL,
            text=True,
            bufsize=1,
        )
        self.children.append(popen)
        bridge = BridgeProcess(popen)
        self.bridges.append(bridge)
        _, ready = bridge.wait_event(bridge_events.Ready, ready_timeout)
        bridge.endpoint = ready.connect
        bridge.run = ready.run or None
        if not bridge.endpoint:
            raise BenchError("the bridge announced no endpoint")
        return bridge

    def agents(
        self, config_path: str, ids: Iterable[int], bridge: BridgeProcess, *args: str
    ) -> dict[int, subprocess.Popen]:
        """One `swarm agent` process per id, connected to `bridge`."""
        started = {}
        for agent in ids:
            popen = spawn(
                [
                    *self.swarm,
                    "agent",
                    config_path,
                    "--id",
                    str(agent),
                    "--run",
                    bridge.run,
                    "--connect",
                    bridge.endpoint,
                    *args,
                ],
                stdin=subprocess.DEVNULL,
                stdout=subprocess.DEVNULL,
            )
            self.children.append(popen)
            started[agent] = popen
        return started

    def command(self, args: list[str]) -> subprocess.Popen:
        """Any other `swarm` verb as a child (e.g. `swarm host`)."""
        popen = spawn([*self.swarm, *args], stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL)
        self.children.append(popen)
        return popen

    def stop(self, children: Iterable[subprocess.Popen], grace: float = 3.0) -> None:
        children = list(children)
        stop_all(children, grace=grace)
        self.children = [child for child in self.children if child not in children]

    def observer(self, config, bridge: BridgeProcess):
        """A zenoh client session connected to the bridge, set up like an agent's."""
        from swarm.runtime.session import open_with_retry, zenoh_config

        session = open_with_retry(
            zenoh_config(config.transport, "viewer", connect=[bridge.endpoint]), timeout=10.0
        )
        self.sessions.append(session)
        return session

    def close(self) -> None:
        for session in self.sessions:
            try:
                session.close()
            except Exception:  # closing is best effort; the processes still get stopped
                pass
        self.sessions = []
        bridges = [b.popen for b in self.bridges]
        stop_all([c for c in self.children if c not in bridges])
        stop_all(bridges, grace=10.0)
        self.children = []
        self._dir.cleanup()
