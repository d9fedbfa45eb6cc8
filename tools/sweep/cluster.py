"""`swarm sweep --cluster`: a sweep's runs on a Dask distributed cluster (docs/sweeps.md).

The grid, the sweep directory, resume and the results are tools/sweep/grid.py's: only
where the runs happen differs. Each pending run goes to the scheduler as one task
(`cluster_worker.run_cell`) carrying its RunSpec and its config file's text, nothing of
this machine's disk. A worker runs it whole on its own host, as a local sweep would, and
sends back the outcome and the recording's bytes (or writes the recording to a shared
directory, `share`). This process then writes both where a local sweep writes them, so
results.json, results.csv and the heatmaps are those of a local sweep of the same seeds.

Faults of the engine:
- a worker lost mid-run: the scheduler runs the task again on another worker. Every
  attempt announces itself on the sweep's event topic, so a run that started on a worker
  other than the one that finished it is reported as rerun (DIR/cluster.json, the bar and
  the last line);
- a wall-clock run whose verdict says it fell behind real time is run once more (maybe
  elsewhere) and its second outcome kept, whatever it is (`fell_behind` counts it then);
- an interrupt cancels every outstanding task, and every worker stops this sweep's runs
  and removes what they left (`cluster_worker.stop_sweep`).
"""

from __future__ import annotations

import json
import math
import os
import secrets
import threading
import time
from asyncio import CancelledError
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable, Optional

from swarm.tools.errors import UserError
from swarm.tools.sweep.cluster_worker import (
    CellResult,
    CellTask,
    end_sweep,
    probe,
    run_cell,
    run_twin_batch,
    stop_sweep,
    topic,
)
from swarm.tools.sweep.grid import RunOutcome, RunSpec, Sweep, save_outcome

LOCAL = "local"
CONNECT_TIMEOUT = 10.0  # s to reach a scheduler before `--cluster` gives up
LOCAL_START_TIMEOUT = 120.0  # s for a local cluster's workers to come up
# Runs one host takes at once by default (`--cluster local`), per core: on 2 cores the
# wall-clock paper formation (11 processes a run) stayed `kept_up` with 4 runs at once
# and turned marginal at 6; the triangle kept up with 6, marginal at 8 (docs/sweeps.md).
RUNS_PER_CORE = 2.0


def missing() -> Optional[str]:
    """Why `--cluster` cannot work in this environment, or None."""
    try:
        import distributed  # noqa: F401
    except ImportError:
        return "--cluster needs dask.distributed: pip install 'swarm-formation[cluster]'"
    return None


def default_local_workers() -> int:
    return max(1, int((os.cpu_count() or 1) * RUNS_PER_CORE))


@dataclass(frozen=True)
class Where:
    """`local:N` (a LocalCluster of N one-thread worker processes) or a scheduler's address."""

    local_workers: int = 0
    address: str = ""

    def __str__(self) -> str:
        return f"local:{self.local_workers}" if self.local_workers else self.address


def parse_where(text: str) -> Where:
    text = text.strip()
    if text == LOCAL:
        return Where(local_workers=default_local_workers())
    if text.startswith(LOCAL + ":"):
        count = text[len(LOCAL) + 1 :]
        if not count.isdigit() or int(count) < 1:
            raise UserError(f"--cluster: {text!r}: give local:N with N >= 1 worker processes")
        return Where(local_workers=int(count))
    address = text if "://" in text else f"tcp://{text}"
    scheme, _, rest = address.partition("://")
    host, _, port = rest.rpartition(":")
    if not (scheme and host and port.isdigit() and 0 < int(port) < 65536):
        raise UserError(
            f"--cluster: {text!r} is not a scheduler address (tcp://HOST:PORT) nor local:N"
        )
    return Where(address=address)


class Cluster:
    """A client on the scheduler (and the LocalCluster itself for `local:N`)."""

    def __init__(self, where: Where):
        self.where = where
        self.client = None
        self._local = None

    def open(self) -> Cluster:
        import logging

        from distributed import Client

        logging.getLogger("distributed").setLevel(logging.ERROR)  # our own lines say it
        if self.where.local_workers:
            from distributed import LocalCluster

            try:
                self._local = LocalCluster(
                    n_workers=self.where.local_workers,
                    threads_per_worker=1,  # one run per process: no threads share a session
                    processes=True,
                    host="127.0.0.1",
                    scheduler_port=0,
                    dashboard_address="127.0.0.1:0",
                    silence_logs=logging.ERROR,
                )
                self.client = Client(self._local, timeout=CONNECT_TIMEOUT)
                self.client.wait_for_workers(self.where.local_workers, timeout=LOCAL_START_TIMEOUT)
            except Exception as error:
                self.close()
                raise UserError(
                    f"--cluster {self.where}: the local cluster did not start ({_one_line(error)})"
                ) from None
        else:
            _reachable(self.where.address)
            try:
                self.client = Client(self.where.address, timeout=CONNECT_TIMEOUT)
            except (OSError, TimeoutError) as error:
                raise UserError(
                    f"--cluster: no Dask scheduler answers at {self.where.address} "
                    f"({_one_line(error)})"
                ) from None
        try:
            self.client.run(probe)  # every worker can import this package's cells
        except Exception as error:
            self.close()
            raise UserError(
                f"--cluster: a worker cannot run swarm's cells ({_one_line(error)}); "
                "install this package on every worker (pip install 'swarm-formation[cluster]')"
            ) from None
        return self

    @property
    def address(self) -> str:
        return self.client.scheduler.address

    def workers(self) -> dict[str, int]:
        """Worker address -> its threads (runs it takes at once)."""
        info = self.client.scheduler_info().get("workers", {})
        return {address: int(w.get("nthreads", 1)) for address, w in info.items()}

    def threads(self) -> int:
        return sum(self.workers().values())

    def dashboard(self) -> Optional[str]:
        services = self.client.scheduler_info().get("services", {})
        return self.client.dashboard_link if "dashboard" in services else None

    def close(self) -> None:
        if self.client is not None:
            try:
                self.client.close()
            except Exception:
                pass
            self.client = None
        if self._local is not None:
            try:
                self._local.close()
            except Exception:
                pass
            self._local = None


def _reachable(address: str) -> None:
    """A refused or unroutable tcp:// address fails at once (Dask's client would retry
    it until its timeout)."""
    import socket

    scheme, _, rest = address.partition("://")
    if scheme != "tcp":
        return
    host, _, port = rest.rpartition(":")
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=CONNECT_TIMEOUT).close()
    except OSError as error:
        why = error.strerror or _one_line(error)
        raise UserError(f"--cluster: no Dask scheduler answers at {address} ({why})") from None


@dataclass
class Tally:
    """What the progress bar shows."""

    total: int
    done: int = 0
    failed: int = 0
    retried: int = 0  # fell behind real time, run once more
    rerun: int = 0  # ran again after a worker was lost


@dataclass
class Rerun:
    run: str  # `<cell key> r<repeat>`
    lost: list[str]  # the workers it started on before
    finished_on: str


@dataclass
class Report:
    """DIR/cluster.json: where each command's runs went and what the engine did."""

    scheduler: str
    workers: dict[str, int]
    runs: int = 0
    reruns: list[Rerun] = field(default_factory=list)
    retried: list[str] = field(default_factory=list)  # fell behind, run again
    overhead_ms: list[float] = field(default_factory=list)  # per run: client's wall - worker's
    pools: dict[str, int] = field(default_factory=dict)  # with --pool: the workers' pools, summed
    tasks: dict[str, int] = field(default_factory=dict)  # worker -> tasks it finished

    def as_json(self) -> dict:
        data = asdict(self)
        data["overhead_ms"] = _quantiles(self.overhead_ms)
        return data


def _quantiles(values: list[float]) -> Optional[dict]:
    if not values:
        return None
    ordered = sorted(values)
    pick = lambda q: ordered[min(len(ordered) - 1, int(q * len(ordered)))]  # noqa: E731
    return {"runs": len(ordered), "median": round(pick(0.5), 2), "p90": round(pick(0.9), 2)}


Progress = Callable[[Tally, RunSpec, Optional[RunOutcome]], None]


def _name(spec: RunSpec) -> str:
    return f"{spec.cell.key} r{spec.repeat}"


def _one_line(error: BaseException) -> str:
    text = str(error).strip().splitlines()
    return f"{type(error).__name__}: {text[0]}" if text else type(error).__name__


class ClusterSweep:
    """Runs a Sweep's pending runs (or a twin sweep's batches) on a cluster."""

    def __init__(
        self,
        cluster: Cluster,
        job: Sweep,
        pool: bool = False,
        timeout_s: float = 600.0,
        share: Optional[Path] = None,
        retry_behind: bool = True,
    ):
        self.cluster = cluster
        self.client = cluster.client
        self.job = job
        self.pool = pool
        self.timeout_s = timeout_s
        self.share = share
        self.retry_behind = retry_behind
        self.id = secrets.token_hex(4)
        self.report = Report(cluster.address, cluster.workers())
        self._starts: dict[str, set[str]] = {}  # task key -> workers it started on
        self._lock = threading.Lock()
        self._futures: list = []
        self._submitted: dict[str, float] = {}  # task key -> time.monotonic() at submit
        self._counter = 0
        self.client.subscribe_topic(topic(self.id), self._on_start)

    # -- events -----------------------------------------------------------

    def _on_start(self, event) -> None:
        _, message = event
        if isinstance(message, dict) and message.get("key") is not None:
            with self._lock:
                self._starts.setdefault(str(message["key"]), set()).add(str(message["worker"]))

    def _lost(self, key: str, finished_on: str) -> list[str]:
        with self._lock:
            return sorted(self._starts.get(key, set()) - {finished_on})

    def _count(self, worker: str) -> None:
        with self._lock:
            self.report.tasks[worker] = self.report.tasks.get(worker, 0) + 1

    # -- tasks ------------------------------------------------------------

    def _key(self, what: str) -> str:
        with self._lock:
            self._counter += 1
            return f"swarm-{what}-{self.id}-{self._counter}"

    def task(self, spec: RunSpec) -> CellTask:
        rel = ""
        if self.share is not None:
            rel = str(Path(os.path.relpath(spec.record_path, self.job.out)))
        return CellTask(
            sweep=self.id,
            spec=spec,
            config_text=spec.config_path.read_text(),
            pool=self.pool,
            timeout_s=self.timeout_s,
            share=str(self.share) if self.share is not None else None,
            record_rel=rel,
        )

    def submit(self, spec: RunSpec):
        future = self.client.submit(run_cell, self.task(spec), key=self._key("run"))
        self._submitted[future.key] = time.monotonic()
        self._futures.append(future)
        return future

    def collect(self, future, spec: RunSpec) -> tuple[RunOutcome, Optional[CellResult]]:
        """The run's outcome, its recording written where a local sweep writes it."""
        try:
            result: CellResult = future.result()
        except (Exception, CancelledError) as error:  # KilledWorker: its workers kept dying;
            # cancelled: the scheduler went away (an asyncio CancelledError is no Exception)
            return RunOutcome(exit_code=1, error=f"cluster: {_one_line(error)}"), None
        outcome = result.outcome
        if result.recording is not None:
            spec.record_path.parent.mkdir(parents=True, exist_ok=True)
            tmp = spec.record_path.with_name(spec.record_path.name + ".tmp")
            tmp.write_bytes(result.recording)
            tmp.replace(spec.record_path)
        self._count(result.worker)
        lost = self._lost(future.key, result.worker)
        if lost:
            self.report.reruns.append(Rerun(_name(spec), lost, result.worker))
        # the client's wall for this task less the worker's: queueing behind other runs
        # counts too, so the figure means "overhead" only while no run waits for a thread
        client_wall = time.monotonic() - self._submitted.pop(future.key, time.monotonic())
        self.report.overhead_ms.append(
            max(0.0, client_wall - (result.finished - result.started)) * 1000
        )
        return outcome, result

    # -- a sweep of processes ---------------------------------------------

    def run(self, progress: Optional[Progress] = None) -> list[dict]:
        """Every pending run of the job on the cluster; then the job's results."""
        from distributed import as_completed

        from swarm.sim_bridge.realtime import fell_behind

        self.job.prepare()
        todo = self.job.pending()
        tally = Tally(total=len(todo))
        specs = {}
        for spec in todo:
            specs[self.submit(spec).key] = (spec, 0)
        try:
            queue = as_completed(list(self._futures))
            for future in queue:
                spec, attempt = specs[future.key]
                outcome, result = self.collect(future, spec)
                future.release()
                if result is not None and self._lost(future.key, result.worker):
                    tally.rerun += 1
                if (
                    self.retry_behind
                    and attempt == 0
                    and outcome.ok
                    and fell_behind(outcome.verdict)
                ):
                    retry = self.submit(spec)
                    specs[retry.key] = (spec, 1)
                    queue.add(retry)
                    tally.retried += 1
                    self.report.retried.append(_name(spec))
                    if progress is not None:
                        progress(tally, spec, None)
                    continue
                save_outcome(spec.result_path, outcome)
                tally.done += 1
                tally.failed += 0 if outcome.ok else 1
                self.report.runs += 1
                if progress is not None:
                    progress(tally, spec, outcome)
        except BaseException:
            self.stop()
            raise
        finally:
            self.finish()
        return self.job.summarize()

    def __call__(self, spec: RunSpec) -> RunOutcome:
        """One run on the cluster, waited for (a RunFn: `--check`'s runs go through it)."""
        future = self.submit(spec)
        outcome, _ = self.collect(future, spec)
        future.release()
        with self._lock:
            self.report.runs += 1
        return outcome

    # -- a twin sweep ------------------------------------------------------

    def run_twin(self, progress: Optional[Progress] = None) -> list[dict]:
        """The twin's batches (twin_engine.batches, whole cells each) spread over the
        cluster's threads; then the job's results."""
        from distributed import as_completed

        from swarm.tools.sweep.twin_engine import BATCH_RUNS, batches

        self.job.prepare()
        pending = self.job.pending()
        tally = Tally(total=len(pending))
        size = min(BATCH_RUNS, max(1, math.ceil(len(pending) / max(1, self.cluster.threads()))))
        chunks = {}
        for chunk in batches(pending, size):
            items = [(spec, spec.config_path.read_text()) for spec in chunk]
            future = self.client.submit(run_twin_batch, self.id, items, key=self._key("twin"))
            self._futures.append(future)
            chunks[future.key] = chunk
        try:
            for future in as_completed(list(self._futures)):
                chunk = chunks[future.key]
                try:
                    outcomes, worker = future.result()
                except (Exception, CancelledError) as error:
                    why = f"cluster: {_one_line(error)}"
                    outcomes, worker = [RunOutcome(exit_code=1, error=why) for _ in chunk], ""
                if worker:
                    self._count(worker)
                if worker and self._lost(future.key, worker):
                    self.report.reruns.append(
                        Rerun(f"twin batch of {len(chunk)}", self._lost(future.key, worker), worker)
                    )
                    tally.rerun += len(chunk)
                future.release()
                for spec, outcome in zip(chunk, outcomes):
                    save_outcome(spec.result_path, outcome)
                    tally.done += 1
                    tally.failed += 0 if outcome.ok else 1
                    self.report.runs += 1
                    if progress is not None:
                        progress(tally, spec, outcome)
        except BaseException:
            self.stop()
            raise
        finally:
            self.finish()
        return self.job.summarize()

    # -- the end ----------------------------------------------------------

    def stop(self) -> None:
        """Cancel every outstanding task; every worker stops this sweep's runs."""
        try:
            self.client.cancel([f for f in self._futures if not f.done()], force=True)
        except Exception:
            pass
        try:
            self.client.run(stop_sweep, self.id)
        except Exception:
            pass

    def finish(self) -> None:
        """Close this sweep's pools on every worker; write DIR/cluster.json."""
        try:
            for counts in self.client.run(end_sweep, self.id).values():
                for name, value in (counts or {}).items():
                    self.report.pools[name] = self.report.pools.get(name, 0) + value
        except Exception:
            pass
        try:
            self.client.unsubscribe_topic(topic(self.id))
        except Exception:
            pass
        self._futures = []
        self.write_report()

    def write_report(self) -> None:
        """DIR/cluster.json: one entry per command run on a cluster (a resumed sweep adds one)."""
        path = self.job.out / "cluster.json"
        try:
            history = json.loads(path.read_text())
            if not isinstance(history, list):
                history = []
        except (OSError, ValueError):
            history = []
        history.append(self.report.as_json())
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(json.dumps(history, indent=2) + "\n")
        tmp.replace(path)
