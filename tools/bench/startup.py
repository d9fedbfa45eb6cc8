"""Benchmark `startup_s`: how long a run takes to start, and `swarm --help`.

- `up_s`: wall time from starting `swarm up configs/paper-fig1.yaml` (wall-clock mode,
  as a user runs it) to the plant's first step. The bridge publishes the ground truth on
  `swarm/<run>/state` right after its first plant step, so this process opens a zenoh
  peer listening on a free loopback port, subscribes there, and the config it hands to
  `swarm up` makes the bridge connect to it (`transport.connect`; the agents still connect
  to the bridge). The first sample's arrival is the first step; its plant time `t` says
  that no earlier sample was missed (`first_state_t` = 1 / plant_hz).
  `up_cpu_s` is the CPU time of every process of that run (`swarm up` waits for its
  children), which the load of a shared machine changes much less than wall time: on
  C cores no start-up can take less than `up_cpu_s / C` of wall time.
- `help_s`: wall time of `swarm --help`.
- the floor, measured alternately in the same run: `python -c "import zenoh"` (every
  process of a run pays at least this) and `python -c pass`.
- `imports`: what each kind of process spends importing, read from `-X importtime` of
  real processes, started one at a time so that they do not share the cores: the bridge,
  then `swarm agent` processes one by one (each waits for the previous one to join), the
  last agent in a `swarm host`; and `swarm up` itself.

Every figure is a median of `REPEATS` alternating rounds, with the load average before and
after. Python's bytecode cache matters here: with `PYTHONDONTWRITEBYTECODE` set and no
cache, every process compiles the project's modules again (`bytecode_cached` says which).
`agent_start` says whether `swarm up` forked its agents or spawned them (SWARM_AGENT_START).

    python -m swarm.tools.bench.startup [--repeats 3]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Optional

from swarm.runtime import bridge_events
from swarm.tools.bench.settings import PAPER, ROOT

REPEATS = 3
HELP_RUNS = 3  # `swarm --help` and the floors, per round
UP_DURATION = 0.1  # plant s of each timed run: it ends soon after its start
FIRST_STATE_TIMEOUT = 120.0  # wall s
GOALS = {"up_s": 1.5, "help_s": 0.3}


def _load() -> float:
    return round(os.getloadavg()[0], 2)


def _free_endpoint() -> str:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{sock.getsockname()[1]}"


def _swarm() -> list[str]:
    from swarm.tools.processes import swarm_command

    return swarm_command()


def _python_swarm(*flags: str) -> list[str]:
    """`swarm` run by this interpreter with interpreter `flags` (e.g. -X importtime)."""
    command = _swarm()
    if command[0] == sys.executable:  # the `python -c ...` form
        return [sys.executable, *flags, *command[1:]]
    return [sys.executable, *flags, *command]


def bytecode_cached() -> bool:
    """Whether the project's modules have an up-to-date bytecode cache (else each process
    compiles them from source)."""
    import importlib.util

    source = ROOT / "tools" / "cli.py"
    cache = Path(importlib.util.cache_from_source(str(source)))
    return cache.exists() and cache.stat().st_mtime >= source.stat().st_mtime


def _forks_agents() -> bool:
    from swarm.tools.launch.agent_fork import wanted

    return wanted()


def timed(args: list[str]) -> tuple[float, float]:
    """(wall s, CPU s) of a command run to completion; CalledProcessError if it fails."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    began = time.perf_counter()
    subprocess.run(
        args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=True, cwd=ROOT, timeout=60
    )
    wall = time.perf_counter() - began
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def _paper_config_with(config: Path = PAPER, **transport) -> dict:
    import yaml

    data = yaml.safe_load(Path(config).read_text())
    data["transport"] = {**(data.get("transport") or {}), **transport}
    return data


def _write(directory: Path, data: dict, name: str) -> str:
    import yaml

    path = directory / name
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return str(path)


class FirstState:
    """A zenoh peer listening on `endpoint`, noting when the first `/state` of `run` arrives."""

    def __init__(self, endpoint: str, run: str):
        from swarm.runtime.keys import Keys
        from swarm.runtime.run_config import TransportConfig
        from swarm.runtime.session import open_session, zenoh_config

        self.arrived = threading.Event()
        self.at: Optional[float] = None
        self.t: Optional[float] = None
        self.session = open_session(zenoh_config(TransportConfig(), "bridge", listen=[endpoint]))
        self.subscriber = self.session.declare_subscriber(Keys(run).state, self._on_sample)

    def _on_sample(self, sample) -> None:
        if self.at is None:
            self.at = time.monotonic()
            from swarm.runtime.messages import DecodeError, decode_state

            try:
                self.t = decode_state(sample.payload.to_bytes()).t
            except DecodeError:
                self.t = None
            self.arrived.set()

    def close(self) -> None:
        try:
            self.subscriber.undeclare()
        finally:
            self.session.close()


def up_to_first_step(directory: Path, index: int, config: Path = PAPER) -> dict:
    """One `swarm up` (of the paper formation): wall s to the first /state, and in all."""
    from swarm.tools.processes import spawn, stop_all

    endpoint = _free_endpoint()
    run = f"bench-startup-{os.getpid()}-{index}"
    path = _write(directory, _paper_config_with(config, connect=[endpoint]), f"up-{index}.yaml")
    watcher = FirstState(endpoint, run)
    up = None
    try:
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        began = time.monotonic()
        up = spawn(
            [*_swarm(), "up", path, "--run", run, "--duration", repr(UP_DURATION)],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            cwd=ROOT,
        )
        if not watcher.arrived.wait(FIRST_STATE_TIMEOUT):
            raise RuntimeError(f"no /state within {FIRST_STATE_TIMEOUT:g} s of `swarm up`")
        first = watcher.at - began
        status = up.wait(timeout=FIRST_STATE_TIMEOUT)
        total = time.monotonic() - began
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        if status not in (0, 3):
            raise RuntimeError(f"`swarm up` exited with status {status}")
        # every process of the run (up waits for its children): what the start-up costs
        cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
        return {"up_s": first, "first_state_t": watcher.t, "up_total_s": total, "up_cpu_s": cpu}
    finally:
        if up is not None:
            stop_all([up])
        watcher.close()


def _import_log(directory: Path, name: str):
    return open(directory / f"{name}.importtime", "w")


def _read_imports(directory: Path, name: str) -> dict:
    from swarm.tools.bench.importtime import heavy_loaded, parse, summary

    imports = parse((directory / f"{name}.importtime").read_text().splitlines())
    return {**summary(imports), "heavy": heavy_loaded(imports)}


def process_imports(directory: Path) -> dict:
    """Import time of each kind of process, started one at a time on the paper formation."""
    from swarm.runtime.run_config import load_config
    from swarm.tools.bench.procs import BridgeProcess
    from swarm.tools.processes import spawn, stop_all

    config = load_config(PAPER)
    ids = list(config.agent_ids)
    path = _write(directory, _paper_config_with(), "imports.yaml")
    run = f"bench-imports-{os.getpid()}"
    env = dict(os.environ, PYTHONPROFILEIMPORTTIME="1")
    children = []
    try:
        with _import_log(directory, "bridge") as log:
            popen = spawn(
                [
                    *_swarm(),
                    "bridge",
                    path,
                    "--run",
                    run,
                    "--jsonl",
                    "--duration",
                    "0.5",
                    "--start-timeout",
                    "600",
                ],
                stdin=subprocess.DEVNULL,
                stdout=subprocess.PIPE,
                stderr=log,
                text=True,
                bufsize=1,
                env=env,
                cwd=ROOT,
            )
        children.append(popen)
        bridge = BridgeProcess(popen)
        _, ready = bridge.wait_event(bridge_events.Ready, 60)
        connect = ["--run", run, "--connect", ready.connect]
        for agent in ids:
            name = f"agent-{agent}" if agent != ids[-1] else "host"
            verb = (
                ["agent", path, "--id", str(agent)]
                if agent != ids[-1]
                else ["host", path, "--ids", str(agent)]
            )
            with _import_log(directory, name) as log:
                children.append(
                    spawn(
                        [*_swarm(), *verb, *connect],
                        stdin=subprocess.DEVNULL,
                        stdout=subprocess.DEVNULL,
                        stderr=log,
                        env=env,
                        cwd=ROOT,
                    )
                )
            bridge.wait_event(bridge_events.Joined, 60)  # the next one starts on an idle machine
        bridge.wait_event(bridge_events.Start, 60)
    finally:
        stop_all(children)
    agents = [_read_imports(directory, f"agent-{agent}") for agent in ids[:-1]]
    agents.sort(key=lambda row: row["import_ms"])
    median = agents[len(agents) // 2]
    return {
        "bridge": _read_imports(directory, "bridge"),
        "agent": {**median, "import_ms_all": [row["import_ms"] for row in agents]},
        "host": _read_imports(directory, "host"),
    }


def up_imports(directory: Path) -> dict:
    """Import time of the `swarm up` process itself (its children run without the flag)."""
    with _import_log(directory, "up") as log:
        subprocess.run(
            [
                *_python_swarm("-X", "importtime"),
                "up",
                _write(directory, _paper_config_with(), "up-imports.yaml"),
                "--duration",
                "0.5",
            ],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=log,
            cwd=ROOT,
            timeout=180,
        )
    return _read_imports(directory, "up")


def _median(values: list[float]) -> float:
    return round(statistics.median(values), 3)


def startup(repeats: int = REPEATS) -> dict:
    load_before = _load()
    cores = os.cpu_count() or 1
    rounds: dict[str, list[float]] = {
        key: []
        for key in (
            "up_s",
            "up_total_s",
            "up_cpu_s",
            "help_s",
            "help_cpu_s",
            "import_zenoh_s",
            "python_s",
        )
    }
    first_state_t = []
    with tempfile.TemporaryDirectory(prefix="swarm-bench-startup-") as name:
        directory = Path(name)
        for index in range(repeats):
            for _ in range(HELP_RUNS):
                wall, cpu = timed([*_swarm(), "--help"])
                rounds["help_s"].append(wall)
                rounds["help_cpu_s"].append(cpu)
                rounds["import_zenoh_s"].append(timed([sys.executable, "-c", "import zenoh"])[0])
                rounds["python_s"].append(timed([sys.executable, "-c", "pass"])[0])
            run = up_to_first_step(directory, index)
            rounds["up_s"].append(run["up_s"])
            rounds["up_total_s"].append(run["up_total_s"])
            rounds["up_cpu_s"].append(run["up_cpu_s"])
            first_state_t.append(run["first_state_t"])
        imports = process_imports(directory)
        imports["up"] = up_imports(directory)
    load_after = _load()
    result = {key: _median(values) for key, values in rounds.items()}
    result.update(
        {
            "config": str(PAPER.relative_to(ROOT)),
            "mode": "wall",
            "up_s_all": [round(value, 3) for value in rounds["up_s"]],
            "help_s_all": [round(value, 3) for value in rounds["help_s"]],
            "first_state_t": first_state_t,
            # in units of the floor, which the load moves about as much as the figures
            "ratio_to_floor": {
                key: round(result[key] / result["import_zenoh_s"], 2) for key in ("up_s", "help_s")
            },
            "goals": GOALS,
            "met": {key: result[key] <= goal for key, goal in GOALS.items()},
            "imports": imports,
            "bytecode_cached": bytecode_cached(),
            # how `swarm up` started the agents (tools/launch/agent_fork.py, SWARM_AGENT_START)
            "agent_start": "fork" if _forks_agents() else "spawn",
            "dont_write_bytecode": bool(os.environ.get("PYTHONDONTWRITEBYTECODE")),
            "load_average_before": load_before,
            "load_average_after": load_after,
            "loaded": max(load_before, load_after) > cores,
            "cores": cores,
        }
    )
    return {"startup_s": result}


def run() -> dict:
    return startup()


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=REPEATS)
    args = parser.parse_args()
    print(json.dumps(startup(args.repeats), indent=2))
