"""What a Dask worker runs for `swarm sweep --cluster` (the client side: tools/sweep/cluster.py).

A task carries a run's RunSpec (the client's paths) and its config file's text; nothing
of the client's disk is read here. The worker writes the config into a directory of
its own for the sweep, runs the run whole on this host exactly as a local sweep would
(`swarm up` over loopback zenoh, or this worker's warm pool with `--pool`), and sends
back the outcome and, unless the recordings go to a shared directory, the recording.

Per worker process and sweep there is one `_WorkerSweep`: its directory, its warm pool
runner and the `swarm up` runs in flight, so that `stop_sweep` (Ctrl-C on the client)
stops exactly this sweep's runs, and `end_sweep` closes its pools. Every child is tied
to the worker's life (PR_SET_PDEATHSIG, tools/processes.py): a worker that dies takes
its runs with it, and the scheduler runs the task again elsewhere.
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import tempfile
import threading
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Optional

from swarm.tools.sweep.grid import RunOutcome, RunSpec, SwarmUpRunner

TOPIC = "swarm-sweep"  # events: one per attempt of a task, on TOPIC-<sweep id>
STOP_GRACE = 10.0  # s for this sweep's runs to stop after SIGTERM before SIGKILL


def topic(sweep: str) -> str:
    return f"{TOPIC}-{sweep}"


@dataclass(frozen=True)
class CellTask:
    """One run, as it goes over the wire."""

    sweep: str  # the sweep's id (a new one per `swarm sweep` command)
    spec: RunSpec  # its paths are the client's: only their names are used here
    config_text: str  # the run's config file, as the client wrote it
    pool: bool
    timeout_s: float
    share: Optional[str] = None  # recordings to share/record_rel on this host; None: sent back
    record_rel: str = ""


@dataclass
class CellResult:
    outcome: RunOutcome
    recording: Optional[bytes]  # None: shared, or the run recorded nothing
    worker: str  # the worker's address
    host: str
    started: float  # time.time() on the worker
    finished: float


class _TiedRunner(SwarmUpRunner):
    """`swarm up` in its own process group, terminated if this worker process dies."""

    def start(self, args: list[str]):
        import subprocess

        from swarm.tools.processes import spawn

        return spawn(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


class _WorkerSweep:
    """One sweep's state in one worker process."""

    def __init__(self, sweep: str):
        base = _local_directory()
        self.dir = Path(tempfile.mkdtemp(prefix=f"swarm-sweep-{sweep}-", dir=base))
        self.stopped = False
        self.active = 0
        self.fresh: set[_TiedRunner] = set()
        self.pool_runner = None
        self.lock = threading.Lock()

    def runner(self, pool: bool, timeout_s: float):
        with self.lock:
            if not pool:
                runner = _TiedRunner(timeout_s)
                self.fresh.add(runner)
                return runner
            if self.pool_runner is None:
                from swarm.tools.sweep.warm_pool import PoolRunner

                self.pool_runner = PoolRunner(timeout_s)
                # the pool's `swarm up` fallback, for runs no pool takes, dies with us too
                self.pool_runner.fresh = _TiedRunner(timeout_s)
            return self.pool_runner

    def done_with(self, runner) -> None:
        with self.lock:
            self.fresh.discard(runner)

    def config(self, name: str, text: str) -> Path:
        """The run's config file here (configs are shared by runs: written atomically)."""
        path = self.dir / "configs" / name
        if not (path.exists() and path.read_text() == text):
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_name(f".{name}.{threading.get_ident()}.tmp")
            tmp.write_text(text)
            tmp.replace(path)
        return path

    def stop(self, sig: int = signal.SIGTERM) -> None:
        with self.lock:
            self.stopped = True
            fresh, pools = list(self.fresh), self.pool_runner
        for runner in fresh:
            with runner._lock:
                pids = list(runner._running)
            for pid in pids:
                try:
                    os.killpg(pid, sig)
                except (ProcessLookupError, PermissionError):
                    pass
        if pools is not None:
            pools.close()

    def remove(self) -> None:
        shutil.rmtree(self.dir, ignore_errors=True)


_SWEEPS: dict[str, _WorkerSweep] = {}
_ENDED: set[str] = (
    set()
)  # sweeps stopped or over here: a task of theirs that starts late runs nothing
_LOCK = threading.Lock()


def _local_directory() -> Optional[str]:
    try:
        from distributed import get_worker

        return get_worker().local_directory
    except (ImportError, ValueError, AttributeError):
        return None


def _state(sweep: str) -> Optional[_WorkerSweep]:
    with _LOCK:
        if sweep in _ENDED:
            return None
        state = _SWEEPS.get(sweep)
        if state is None:
            state = _SWEEPS[sweep] = _WorkerSweep(sweep)
        return state


def _announce(sweep: str) -> str:
    """Tell the client this attempt started here (a rerun after a lost worker shows as a
    second start); returns this worker's address."""
    from distributed import get_worker

    worker = get_worker()
    worker.log_event(
        topic(sweep),
        {"key": worker.get_current_task(), "worker": worker.address, "pid": os.getpid()},
    )
    return worker.address


def run_cell(task: CellTask) -> CellResult:
    """One whole run on this worker."""
    address = _announce(task.sweep)
    started = time.time()
    state = _state(task.sweep)
    if state is None:
        outcome = RunOutcome(exit_code=1, error="cluster: the sweep was stopped")
        return CellResult(outcome, None, address, socket.gethostname(), started, time.time())
    with state.lock:
        state.active += 1
    workdir = Path(tempfile.mkdtemp(prefix="run-", dir=state.dir))
    runner = None
    try:
        if state.stopped:
            outcome = RunOutcome(exit_code=1, error="cluster: the sweep was stopped")
            return CellResult(outcome, None, address, socket.gethostname(), started, time.time())
        config = state.config(task.spec.config_path.name, task.config_text)
        if task.share:
            record = Path(task.share) / task.record_rel
        else:
            record = workdir / "run.mcap"
        spec = replace(
            task.spec, config_path=config, record_path=record, result_path=workdir / "run.json"
        )
        runner = state.runner(task.pool, task.timeout_s)
        begin = time.monotonic()
        try:
            outcome = runner(spec)
        except Exception as error:  # a broken run is a result, as in a local sweep
            outcome = RunOutcome(exit_code=1, error=f"{type(error).__name__}: {error}")
        outcome.wall_s = outcome.wall_s or time.monotonic() - begin
        if state.stopped and not outcome.ok:
            outcome.error = "cluster: the sweep was stopped during this run"
        data = None
        if not task.share and record.exists():
            data = record.read_bytes()
        return CellResult(outcome, data, address, socket.gethostname(), started, time.time())
    finally:
        if runner is not None and not task.pool:
            state.done_with(runner)
        shutil.rmtree(workdir, ignore_errors=True)
        with state.lock:
            state.active -= 1


def run_twin_batch(sweep: str, items: list[tuple[RunSpec, str]]) -> tuple[list[RunOutcome], str]:
    """A batch of twin runs (tools/sweep/twin_engine.py) on this worker: (outcomes, worker)."""
    from swarm.tools.sweep.twin_engine import _timed_batch

    address = _announce(sweep)
    state = _state(sweep)
    if state is None:
        return [
            RunOutcome(exit_code=1, error="cluster: the sweep was stopped") for _ in items
        ], address
    specs = [
        replace(spec, config_path=state.config(spec.config_path.name, text)) for spec, text in items
    ]
    return _timed_batch(specs), address


async def stop_sweep(sweep: str) -> int:
    """Stop this sweep's runs here and remove what they left; returns how many were running.

    Runs on the worker's event loop (`Client.run`), beside the task threads it stops."""
    import asyncio

    with _LOCK:
        state = _SWEEPS.get(sweep)
        _ENDED.add(sweep)
    if state is None:
        return 0
    running = state.active
    state.stop()
    deadline = time.monotonic() + STOP_GRACE
    while state.active and time.monotonic() < deadline:
        await asyncio.sleep(0.05)
    if state.active:
        state.stop(signal.SIGKILL)
        while state.active and time.monotonic() < deadline + 5:
            await asyncio.sleep(0.05)
    end_sweep(sweep)
    return running


def end_sweep(sweep: str) -> dict:
    """The sweep is over: close its pools here and remove its directory. Returns what the
    pools did here (as `swarm sweep --pool` reports it), or {} without a pool."""
    with _LOCK:
        state = _SWEEPS.pop(sweep, None)
        _ENDED.add(sweep)
    if state is None:
        return {}
    with state.lock:
        pools, state.pool_runner = state.pool_runner, None
    counts = {}
    if pools is not None:
        pools.close()
        counts = {
            "pools_started": pools.pools_started,
            "pool_runs": pools.pool_runs,
            "fresh_runs": pools.fresh_runs,
        }
    state.remove()
    return counts


def probe() -> dict:
    """What the client checks of a worker before the sweep starts."""
    import sys

    from swarm.tools.sweep import grid

    return {
        "host": socket.gethostname(),
        "python": ".".join(map(str, sys.version_info[:2])),
        "swarm": str(Path(grid.__file__).resolve().parents[2]),
    }
