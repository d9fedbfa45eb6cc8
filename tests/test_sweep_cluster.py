"""`swarm sweep --cluster`: the grid's runs on a real Dask scheduler and real workers.

A `dask scheduler` and two `dask worker` processes on loopback (free ports, their own
process groups, killed by pid at teardown) take a small lockstep grid; every cell's
`/state` (times and bytes) and verdict are those of the same grid swept locally, and so
are results.json's cells and results.csv. A worker killed mid-run (SIGKILL) has its run
rerun on the other worker, and the sweep says so; Ctrl-C stops the workers' runs and
leaves nothing behind. An unreachable scheduler is one line before anything starts.
"""

from __future__ import annotations

import json
import os
import signal
import sys
from pathlib import Path

import pytest

import harness

pytest.importorskip("distributed")

ROOT = Path(__file__).resolve().parents[1]
TRIANGLE = ROOT / "configs" / "triangle.yaml"
DASK = str(Path(sys.executable).with_name("dask"))
SAME_VERDICT = (
    "converged",
    "convergence_time",
    "final_max_edge_error",
    "flips",
    "steady_error",
    "duration",
    "stopped_by",
    "seed",
    "exit_status",
)


# -- no processes ----------------------------------------------------------------------


def test_cluster_addresses_parse_or_fail_in_one_line():
    from swarm.tools.errors import UserError
    from swarm.tools.sweep.cluster import Where, default_local_workers, parse_where

    assert parse_where("local:3") == Where(local_workers=3)
    assert parse_where("local") == Where(local_workers=default_local_workers())
    assert parse_where("tcp://10.0.0.5:8786") == Where(address="tcp://10.0.0.5:8786")
    assert parse_where("sched.lan:8786") == Where(address="tcp://sched.lan:8786")
    for bad in ("local:0", "local:x", "tcp://host", "host:port", ":8786", "tcp://h:70000"):
        with pytest.raises(UserError) as error:
            parse_where(bad)
        assert len(str(error.value).splitlines()) == 1 and "--cluster" in str(error.value)


# -- a real scheduler and workers -------------------------------------------------------


class DaskCluster:
    def __init__(self, scratch: Path, workers: int = 2, host: str = "127.0.0.1"):
        self.scratch = scratch
        port = harness.free_port()
        self.address = f"tcp://{host}:{port}"
        self.scheduler = harness.spawn(
            [DASK, "scheduler", "--host", host, "--port", str(port), "--dashboard-address",
             f"{host}:{harness.free_port()}", "--no-show"],
            timeout=280,
        )  # fmt: skip
        self.scheduler.wait_for_line(lambda line: "Scheduler at" in line, 60, stream="stderr")
        self.workers = [self.add_worker(host) for _ in range(workers)]

    def add_worker(self, host: str):
        worker = harness.spawn(
            [DASK, "worker", self.address, "--nthreads", "1", "--no-nanny", "--host", host,
             "--no-dashboard", "--local-directory", str(self.scratch)],
            timeout=280,
        )  # fmt: skip
        worker.wait_for_line(lambda line: "Registered to" in line, 60, stream="stderr")
        return worker

    def sweep_dirs(self) -> list[Path]:
        """What the sweeps' runs left in the workers' own directories."""
        return list(self.scratch.rglob("swarm-sweep-*"))

    def close(self) -> None:
        for proc in [*self.workers, self.scheduler]:
            proc.kill()  # by pid (its process group)
            try:
                proc.wait(10)
            except Exception:
                pass


@pytest.fixture
def dask_cluster(tmp_path_factory):
    cluster = DaskCluster(tmp_path_factory.mktemp("workers"))
    try:
        yield cluster
    finally:
        cluster.close()


def state_bytes(path) -> list[tuple[int, bytes]]:
    from mcap.reader import make_reader

    with open(path, "rb") as handle:
        return [
            (m.log_time, bytes(m.data))
            for _s, _c, m in make_reader(handle).iter_messages(topics=["/state"])
        ]


def sweep(out: Path, *more: str, timeout: float = 200) -> harness.Result:
    return harness.run_swarm(
        "sweep", TRIANGLE, "--delay-ms", "0,30", "--drop", "0,0.2", "--K", "20", "--lockstep",
        "--duration", "1.5", "--out", out, "--no-progress", *more, timeout=timeout,
    )  # fmt: skip


@pytest.fixture(scope="module")
def local_sweep(tmp_path_factory) -> Path:
    """The grid of `sweep()` swept locally, once: the reference both cluster tests compare
    their cells with (a lockstep sweep repeats itself to the byte, so one is enough). On a
    warm pool, which records the very bytes of fresh runs (tests/test_sweep_pool.py) in a
    third of the time; the cluster's workers run fresh processes, so both paths meet here."""
    out = tmp_path_factory.mktemp("local") / "local"
    result = sweep(out, "--pool")
    assert result.returncode == 0, result.stderr
    return out


def _children(pids: set[int], needle: str) -> list[int]:
    """Processes whose parent is one of `pids` and whose command line holds `needle`."""
    found = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
            argv = Path(f"/proc/{entry}/cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        fields = stat.rsplit(")", 1)[1].split()
        if int(fields[1]) in pids and needle.encode() in argv and fields[0] != "Z":
            found.append(int(entry))
    return found


@pytest.mark.slow
@pytest.mark.network
@pytest.mark.timeout(300)
def test_a_lockstep_grid_on_a_cluster_gives_the_cells_of_a_local_sweep_byte_for_byte(
    tmp_path, dask_cluster, local_sweep
):
    remote = sweep(tmp_path / "cluster", "--cluster", dask_cluster.address)
    assert remote.returncode == 0, remote.stderr
    assert f"cluster: {dask_cluster.address}" in remote.stderr
    assert "2 worker(s), 2 thread(s)" in remote.stderr
    assert "cluster: 4 run(s) on 2 worker(s)" in remote.stderr
    share = tmp_path / "share"  # as a mount every worker sees: the recordings go there
    pooled = sweep(
        tmp_path / "pool", "--cluster", dask_cluster.address, "--pool", "--cluster-share", share
    )
    assert pooled.returncode == 0, pooled.stderr
    assert "run(s) on warm processes, 0 fresh" in pooled.stderr

    kinds = ("cluster", "pool")
    cells = sorted(p.name for p in (local_sweep / "runs").iterdir())
    assert len(cells) == 4
    for kind in kinds:
        assert cells == sorted(p.name for p in (tmp_path / kind / "runs").iterdir())
    for cell in cells:
        local_states = state_bytes(local_sweep / "runs" / cell / "r0.mcap")
        assert len(local_states) == 76  # 1.5 s at 50 Hz, and the start
        here = json.loads((local_sweep / "runs" / cell / "r0.json").read_text())["verdict"]
        assert not (tmp_path / "pool" / "runs" / cell / "r0.mcap").exists()
        for kind in kinds:
            where = share if kind == "pool" else tmp_path / kind
            assert state_bytes(where / "runs" / cell / "r0.mcap") == local_states, (kind, cell)
            path = tmp_path / kind / "runs" / cell / "r0.json"
            there = json.loads(path.read_text())["verdict"]
            assert {k: there[k] for k in SAME_VERDICT} == {k: here[k] for k in SAME_VERDICT}
            for agent, row in here["per_agent"].items():
                for key in ("delivered", "lost", "superseded", "sense_sent", "sense_dropped"):
                    assert there["per_agent"][agent][key] == row[key], (kind, cell, key)
    local_results = json.loads((local_sweep / "results.json").read_text())
    for kind in kinds:
        results = json.loads((tmp_path / kind / "results.json").read_text())
        assert results["cells"] == local_results["cells"]
        assert (tmp_path / kind / "results.csv").read_bytes() == (
            local_sweep / "results.csv"
        ).read_bytes()
        report = json.loads((tmp_path / kind / "cluster.json").read_text())
        assert [entry["runs"] for entry in report] == [4] and report[0]["reruns"] == []
        assert len(report[0]["workers"]) == 2 and sum(report[0]["tasks"].values()) == 4
    # the workers ran the runs in directories of their own, and removed them at the end
    assert _children({w.pid for w in dask_cluster.workers}, "up") == []
    assert harness.wait_for(lambda: not dask_cluster.sweep_dirs(), 10)


@pytest.mark.slow
@pytest.mark.network
@pytest.mark.timeout(300)
def test_a_twin_sweep_spreads_its_batches_over_the_workers_and_checks_on_them(
    tmp_path, dask_cluster
):
    args = ("--delay-ms", "0,40", "--drop", "0,0.2", "--K", "10,20", "--engine", "twin")
    remote = sweep(tmp_path / "cluster", *args, "--check", "2", "--cluster", dask_cluster.address)
    assert remote.returncode == 0, remote.stderr
    assert "check: all 2 run(s) agree with the twin" in remote.stdout
    local = sweep(tmp_path / "local", *args)
    assert local.returncode == 0, local.stderr
    results = {
        kind: json.loads((tmp_path / kind / "results.json").read_text())["cells"]
        for kind in ("cluster", "local")
    }
    assert results["cluster"] == results["local"] and len(results["local"]) == 8
    twin, check = json.loads((tmp_path / "cluster" / "cluster.json").read_text())
    assert twin["runs"] == 8 and sum(twin["tasks"].values()) == 2  # two batches of 4 runs
    assert check["runs"] == 2
    # the sampled runs' recordings came back to the client
    assert len(list((tmp_path / "cluster" / "check").rglob("r0.mcap"))) == 2


@pytest.mark.slow
@pytest.mark.network
@pytest.mark.timeout(300)
def test_a_worker_killed_mid_run_has_its_run_rerun_on_another_and_the_sweep_says_so(
    tmp_path, dask_cluster
):
    out = tmp_path / "sweep"
    proc = harness.swarm(
        "sweep", TRIANGLE, "--delay-ms", "0", "--drop", "0", "--lockstep", "--duration", "20",
        "--out", out, "--no-progress", "--cluster", dask_cluster.address, timeout=250,
    )  # fmt: skip
    workers = {w.pid: w for w in dask_cluster.workers}
    running: list[int] = []
    assert harness.wait_for(lambda: running.extend(_children(set(workers), "up")) or running, 90)
    victim_up = running[0]
    victim = next(pid for pid in workers if victim_up in _children({pid}, "up"))
    os.kill(victim, signal.SIGKILL)  # the worker, mid-run; its `swarm up` dies with it
    code = proc.wait(240)
    assert code == 0, proc.stderr
    assert "1 rerun after a worker was lost: K20_delay0ms_drop0 r0" in proc.stderr
    report = json.loads((out / "cluster.json").read_text())[0]
    assert len(report["reruns"]) == 1
    rerun = report["reruns"][0]
    assert rerun["run"] == "K20_delay0ms_drop0 r0" and len(rerun["lost"]) == 1
    assert rerun["finished_on"] not in rerun["lost"]
    outcome = json.loads((out / "runs" / "K20_delay0ms_drop0" / "r0.json").read_text())
    assert outcome["verdict"]["duration"] == 20.0 and outcome["verdict"]["converged"]
    assert len(state_bytes(out / "runs" / "K20_delay0ms_drop0" / "r0.mcap")) == 1001
    # the killed worker's run went with it (PR_SET_PDEATHSIG), agents included
    assert harness.wait_for(lambda: not _alive(victim_up), 20)


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.slow
@pytest.mark.network
@pytest.mark.timeout(300)
def test_ctrl_c_stops_the_runs_on_the_workers_and_leaves_nothing_behind(tmp_path, dask_cluster):
    out = tmp_path / "sweep"
    proc = harness.swarm(
        "sweep", TRIANGLE, "--delay-ms", "0,10,20", "--drop", "0", "--lockstep", "--duration",
        "100000", "--out", out, "--no-progress", "--cluster", dask_cluster.address, timeout=200,
    )  # fmt: skip
    workers = {w.pid for w in dask_cluster.workers}
    assert harness.wait_for(lambda: len(_children(workers, "up")) == 2, 90)
    running = _children(workers, "up")
    proc.signal_leader(signal.SIGINT)
    code = proc.wait(60)
    assert code == 1
    assert "interrupted; the cluster's runs were stopped" in proc.stderr
    assert harness.wait_for(lambda: not any(_alive(pid) for pid in running), 20)
    assert _children(workers, "up") == []
    # nothing of the sweep's runs is left on the workers: no process, no directory
    tagged = set(harness.leftovers()) - workers - {dask_cluster.scheduler.pid}
    assert harness.wait_for(
        lambda: not (set(harness.leftovers()) - workers - {dask_cluster.scheduler.pid}), 20
    ), tagged
    assert dask_cluster.sweep_dirs() == []
    assert all(w.returncode is None for w in dask_cluster.workers)  # the workers live on


@pytest.mark.network
def test_an_unreachable_scheduler_is_one_line_before_anything_starts(tmp_path):
    port = harness.free_port()
    result = harness.run_swarm(
        "sweep", TRIANGLE, "--lockstep", "--out", tmp_path / "never",
        "--cluster", f"tcp://127.0.0.1:{port}", timeout=60,
    )  # fmt: skip
    assert result.returncode == 1
    assert result.stderr.strip().splitlines() == [
        f"error: --cluster: no Dask scheduler answers at tcp://127.0.0.1:{port} "
        "(Connection refused)"
    ]
    assert not (tmp_path / "never").exists()


# -- the client's bookkeeping, on an in-process cluster (the runs are stand-ins) ---------


@pytest.fixture
def in_process(tmp_path):
    from distributed import Client, LocalCluster

    from swarm.runtime.run_config import load_config
    from swarm.tools.sweep import grid
    from swarm.tools.sweep.cluster import Cluster, Where

    local = LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None)
    cluster = Cluster(Where(address=local.scheduler_address))
    cluster.client = Client(local)
    settings = grid.Settings(
        config=load_config(TRIANGLE).model_dump(mode="json"), duration=1.0, lockstep=False
    )
    job = grid.Sweep(tmp_path, settings, grid.grid([20], [0, 10], [0]), 1, None)
    try:
        yield cluster, job
    finally:
        cluster.client.close()
        local.close()


def _verdict(assessment: str) -> dict:
    return {
        "converged": True,
        "convergence_time": 2.0,
        "final_max_edge_error": 1e-3,
        "flips": 0,
        "realtime": {"assessment": assessment},
    }


# The stand-ins for the worker's run_cell live at module level: a task's function reaches
# the (in-process) worker by reference, so these share the test's state.
ATTEMPTS: list[str] = []
SWEEPS: list = []


def _falls_behind(task):
    """The first cell falls behind twice, the second once."""
    import time as clock

    from swarm.tools.sweep.cluster_worker import CellResult
    from swarm.tools.sweep.grid import RunOutcome

    name = task.spec.cell.key
    ATTEMPTS.append(name)
    behind = name.startswith("K20_delay0ms") or ATTEMPTS.count(name) == 1
    now = clock.time()
    outcome = RunOutcome(0, _verdict("fell_behind" if behind else "kept_up"))
    return CellResult(outcome, b"mcap", "w", "h", now, now)


def _started_elsewhere_first(task):
    """As if a worker "lost" had started the second cell before it died."""
    import time as clock

    from distributed import get_worker

    from swarm.tools.sweep.cluster_worker import CellResult
    from swarm.tools.sweep.grid import RunOutcome

    if task.spec.cell.key.startswith("K20_delay10ms"):
        SWEEPS[0]._on_start((0.0, {"key": get_worker().get_current_task(), "worker": "lost"}))
    now = clock.time()
    return CellResult(RunOutcome(0, _verdict("kept_up")), None, "alive", "h", now, now)


@pytest.mark.network  # Dask's worker starts a subprocess, even in-process
def test_a_run_that_fell_behind_is_run_once_more_and_its_second_outcome_kept(
    in_process, monkeypatch
):
    from swarm.tools.sweep import cluster as clusters
    from swarm.tools.sweep.grid import load_outcome

    cluster, job = in_process
    ATTEMPTS.clear()
    monkeypatch.setattr(clusters, "run_cell", _falls_behind)
    monkeypatch.setattr(clusters, "end_sweep", _no_pools)
    seen = []
    sweep = clusters.ClusterSweep(cluster, job)
    rows = sweep.run(lambda tally, spec, outcome: seen.append((tally.retried, tally.done)))
    assert sorted(ATTEMPTS) == sorted(["K20_delay0ms_drop0"] * 2 + ["K20_delay10ms_drop0"] * 2)
    assert sorted(sweep.report.retried) == ["K20_delay0ms_drop0 r0", "K20_delay10ms_drop0 r0"]
    assert seen[-1] == (2, 2)
    by_delay = {row["delay_ms"]: row for row in rows}
    assert by_delay[0.0]["fell_behind"] == 1 and by_delay[0.0]["runs"] == 0  # marked
    assert by_delay[10.0]["fell_behind"] == 0 and by_delay[10.0]["runs"] == 1  # the retry kept
    for spec in job.specs():
        assert load_outcome(spec.result_path).ok
        assert spec.record_path.read_bytes() == b"mcap"  # the recording came back


def _no_pools(sweep_id):
    return {}


@pytest.mark.network  # Dask's worker starts a subprocess, even in-process
def test_a_run_that_started_on_another_worker_first_is_reported_as_rerun(in_process, monkeypatch):
    from swarm.tools.sweep import cluster as clusters

    cluster, job = in_process
    sweep = clusters.ClusterSweep(cluster, job)
    SWEEPS[:] = [sweep]
    monkeypatch.setattr(clusters, "run_cell", _started_elsewhere_first)
    monkeypatch.setattr(clusters, "end_sweep", _no_pools)
    tallies = []
    sweep.run(lambda tally, spec, outcome: tallies.append(tally.rerun))
    SWEEPS.clear()
    assert [(r.run, r.lost, r.finished_on) for r in sweep.report.reruns] == [
        ("K20_delay10ms_drop0 r0", ["lost"], "alive")
    ]
    assert tallies[-1] == 1
    report = json.loads((job.out / "cluster.json").read_text())
    assert report[0]["reruns"] == [
        {"run": "K20_delay10ms_drop0 r0", "lost": ["lost"], "finished_on": "alive"}
    ]


# -- other hosts: the scheduler, two workers and the client in namespaces of their own ----


@pytest.mark.netns
@pytest.mark.slow
@pytest.mark.network
@pytest.mark.timeout(300)
def test_cells_run_on_workers_of_other_hosts_and_match_a_local_sweep(tmp_path, local_sweep):
    from netns import Lan, remove_orphans, unavailable_reason, wait_for_line

    reason = unavailable_reason()
    if reason:
        pytest.skip(reason)
    remove_orphans()
    swarm = harness.SWARM[0] if len(harness.SWARM) == 1 else "swarm"
    with Lan("cluster") as lan:
        scheduler, *workers = (lan.add_host(name) for name in ("sched", "w1", "w2"))
        client = lan.add_host("client")
        address = f"tcp://{scheduler.address}:8786"
        log = tmp_path / "scheduler.log"
        process = lan.spawn(
            scheduler,
            [DASK, "scheduler", "--host", scheduler.address, "--port", "8786",
             "--no-dashboard", "--no-show"],
            log,
        )  # fmt: skip
        wait_for_line(log, "Scheduler at", 60, process)
        for index, host in enumerate(workers):
            log = tmp_path / f"worker{index}.log"
            process = lan.spawn(
                host,
                [DASK, "worker", address, "--nthreads", "1", "--no-nanny", "--host",
                 host.address, "--no-dashboard", "--local-directory", str(tmp_path / host.name)],
                log,
            )  # fmt: skip
            wait_for_line(log, "Registered to", 60, process)
        log = tmp_path / "sweep.log"
        args = ("--delay-ms", "0,30", "--drop", "0,0.2", "--K", "20", "--lockstep")
        process = lan.spawn(
            client,
            [swarm, "sweep", str(TRIANGLE), *args, "--duration", "1.5", "--out",
             str(tmp_path / "cluster"), "--no-progress", "--cluster", address],
            log,
        )  # fmt: skip
        assert process.wait(200) == 0, log.read_text()[-3000:]
    report = json.loads((tmp_path / "cluster" / "cluster.json").read_text())[0]
    hosts = {w.split("://")[1].rsplit(":", 1)[0] for w in report["workers"]}
    assert hosts == {host.address for host in workers}  # the runs went to the other hosts
    assert set(report["tasks"]) <= set(report["workers"]) and sum(report["tasks"].values()) == 4
    for cell in sorted(p.name for p in (local_sweep / "runs").iterdir()):
        assert state_bytes(tmp_path / "cluster" / "runs" / cell / "r0.mcap") == state_bytes(
            local_sweep / "runs" / cell / "r0.mcap"
        ), cell


def _sweep_error(tmp_path, *args) -> str:
    from typer.testing import CliRunner

    from swarm.tools.cli.main import app

    out = tmp_path / "never"
    result = CliRunner().invoke(
        app, ["sweep", str(TRIANGLE), "--lockstep", "--out", str(out), *map(str, args)]
    )
    assert result.exit_code == 1, result.output
    assert "Traceback" not in result.output and not out.exists()
    (line,) = result.stderr.splitlines()
    return line


def test_bad_cluster_flags_are_one_line_each_before_anything_starts(tmp_path):
    assert _sweep_error(tmp_path, "--cluster", "local:0") == (
        "error: --cluster: 'local:0': give local:N with N >= 1 worker processes"
    )
    assert _sweep_error(tmp_path, "--cluster", "local:2", "--jobs", "2") == (
        "error: --jobs: with --cluster the workers' threads decide how many runs go at once"
    )
    assert _sweep_error(tmp_path, "--cluster", "local:1", "--cluster-share", "rel/dir") == (
        "error: --cluster-share: rel/dir: give an absolute path, the same on every worker"
    )
    assert _sweep_error(tmp_path, "--cluster-share", tmp_path) == (
        "error: --cluster-share: the recordings' shared directory is for --cluster"
    )
