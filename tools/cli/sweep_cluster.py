"""`swarm sweep --cluster`: the face of tools/sweep/cluster.py (docs/sweeps.md#on-a-cluster).

Connects before anything starts (a scheduler that cannot be reached is one line, exit 1),
says where the runs go and the dashboard's address, then runs the grid with one bar over
it (done, failed, retried, rerun, time left) and reports as a local sweep does.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from swarm.tools.errors import fail


def check_options(cluster: str, share: Optional[Path], jobs: int):
    """The parsed `--cluster` (a Where), or one error line."""
    from swarm.tools.sweep import cluster as engine

    if share is not None and cluster is None:
        fail("--cluster-share: the recordings' shared directory is for --cluster")
    problem = engine.missing()
    if problem:
        fail(problem)
    if jobs != 1:
        fail("--jobs: with --cluster the workers' threads decide how many runs go at once")
    if share is not None and not share.is_absolute():
        fail(f"--cluster-share: {share}: give an absolute path, the same on every worker")
    return engine.parse_where(cluster)


def sweep(
    job,
    where,
    *,
    share: Optional[Path],
    engine: str,
    pool: bool,
    timeout_s: float,
    progress: bool,
    check: int,
    base,
    axis_fields: list[str],
    mode: str,
) -> None:
    from swarm.tools.cli.cmd_sweep import _report
    from swarm.tools.sweep import cluster as clusters

    cluster = clusters.Cluster(where).open()
    failed = []
    try:
        workers = cluster.workers()
        line = (
            f"cluster: {cluster.address} ({where}), {len(workers)} worker(s), "
            f"{sum(workers.values())} thread(s)"
        )
        dashboard = cluster.dashboard()
        typer.echo(line + (f"; dashboard {dashboard}" if dashboard else ""), err=True)
        if not workers:
            typer.echo("cluster: no worker yet; the runs wait for one", err=True)
        job.prepare()
        _mark(job, engine)
        total, todo = len(job.specs()), len(job.pending())
        typer.echo(
            f"sweep: {total} runs in {len(job.cells)} cells, {total - todo} done before, "
            f"{todo} to run",
            err=True,
        )
        runner = clusters.ClusterSweep(
            cluster, job, pool=pool, timeout_s=timeout_s, share=share, retry_behind=True
        )
        work = runner.run_twin if engine == "twin" else runner.run
        try:
            if progress:
                rows = _with_bar(todo, failed, work)
            else:
                rows = work(
                    lambda tally, spec, o: (
                        failed.append(spec) if o is not None and not o.ok else None
                    )
                )
        except KeyboardInterrupt:
            fail(
                f"interrupted; the cluster's runs were stopped, finished runs are kept in "
                f"{job.out}, run the same command again to resume"
            )
        _report(job, rows, base, mode, axis_fields)
        _summary(runner.report)
        if failed:
            fail(
                f"{len(failed)} run(s) failed (see {job.out}/runs/*/r*.json); run again to retry them"
            )
        if check:
            _check(job, check, cluster, pool, timeout_s, share)
    finally:
        cluster.close()


def _mark(job, engine: str) -> None:
    from swarm.tools.cli.cmd_sweep import _mark_engine

    _mark_engine(job.out, engine)


def _check(job, check: int, cluster, pool: bool, timeout_s: float, share) -> None:
    """`--check N` of a twin sweep, its process runs on the cluster (the same sampling)."""
    from swarm.tools.sweep import cluster as clusters
    from swarm.tools.sweep import twin_engine

    count = min(check, len(job.cells))
    typer.echo(
        f"check: {count} run(s) through real processes in lockstep, on the cluster", err=True
    )
    runner = clusters.ClusterSweep(cluster, job, pool=pool, timeout_s=timeout_s, share=share)
    try:
        results = twin_engine.check(job, check, runner, max(1, cluster.threads()))
    except BaseException:
        runner.stop()
        raise
    finally:
        runner.finish()
    for result in results:
        typer.echo(f"check: {result.line}")
    disagree = [r for r in results if not r.agree]
    if disagree:
        fail(
            f"check: {len(disagree)} of {len(results)} run(s) disagree with the twin "
            f"(see {job.out}/check)"
        )
    typer.echo(f"check: all {len(results)} run(s) agree with the twin")


def _summary(report) -> None:
    parts = [f"cluster: {report.runs} run(s) on {len(report.workers)} worker(s)"]
    if report.reruns:
        names = ", ".join(f"{r.run} (lost {', '.join(r.lost)})" for r in report.reruns)
        parts.append(f"{len(report.reruns)} rerun after a worker was lost: {names}")
    if report.pools:
        pools = report.pools
        parts.append(
            f"{pools.get('pools_started', 0)} pool(s) started, "
            f"{pools.get('pool_runs', 0)} run(s) on warm processes, "
            f"{pools.get('fresh_runs', 0)} fresh"
        )
    if report.retried:
        parts.append(f"{len(report.retried)} retried after falling behind real time")
    typer.echo("; ".join(parts), err=True)


def _with_bar(todo: int, failed: list, work):
    from swarm.tools.cli.cmd_sweep import sweep_bar

    with sweep_bar(todo) as update:

        def advance(tally, spec, outcome):
            if outcome is not None and not outcome.ok:
                failed.append(spec)
            status = f"{tally.failed} failed, {tally.retried} retried, {tally.rerun} rerun"
            update(status, completed=tally.done)

        return work(advance)
