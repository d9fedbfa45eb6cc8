"""`swarm sweep`: the robustness map over delay x drop x K (see tools/sweep/grid.py)."""

from __future__ import annotations

import math
from contextlib import contextmanager
from pathlib import Path
from typing import Optional

import typer

from swarm.tools.errors import fail, load_config_or_fail, positive


def parse_list(
    text: str, option: str, low: float = 0.0, high: float = math.inf, low_open: bool = False
) -> list[float]:
    """`0,25,50` -> [0.0, 25.0, 50.0], or one error line naming the option."""
    values = []
    for part in text.split(","):
        part = part.strip()
        try:
            value = float(part)
        except ValueError:
            fail(f"{option}: {part!r} is not a number (give a comma-separated list like 0,0.1,0.3)")
        below = value <= low if low_open else value < low
        if not math.isfinite(value) or below or value > high:
            bound = f"> {low:g}" if low_open else f">= {low:g}"
            if math.isfinite(high):
                bound = f"in [{low:g}, {high:g}]"
            fail(f"{option}: {part} must be {bound}")
        values.append(value)
    if len(set(values)) != len(values):
        fail(f"{option}: {text} repeats a value")
    return values


def sweep(
    config: Path = typer.Argument(..., help="formation YAML file"),
    delay_ms: str = typer.Option(
        "0,25,50,100,200", "--delay-ms", help="one-way delays per message, ms"
    ),
    drop: str = typer.Option(
        "0,0.1,0.3,0.5", "--drop", help="i.i.d. loss probabilities per message"
    ),
    K: Optional[str] = typer.Option(
        None, "--K", help="signed-area gains (default: the config's K)"
    ),
    repeats: int = typer.Option(1, "--repeats", help="runs per cell (seeds and starts differ)"),
    lockstep: bool = typer.Option(False, "--lockstep", help="virtual time: fast and deterministic"),
    duration: float = typer.Option(10.0, "--duration", help="plant seconds per run"),
    jobs: int = typer.Option(1, "--jobs", help="runs in parallel"),
    out: Path = typer.Option(..., "--out", help="sweep directory (resumed if it exists)"),
    jitter_ms: float = typer.Option(0.0, "--jitter-ms", help="normal jitter on every delay, ms"),
    v_max: Optional[float] = typer.Option(
        None, "--v-max", help="speed saturation for every run (default: the config's)"
    ),
    until_converged: bool = typer.Option(
        False, "--until-converged", help="stop each run once converged"
    ),
    run_timeout: Optional[float] = typer.Option(
        None, "--run-timeout", help="s before a run is killed"
    ),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="show a progress bar"),
    set_axes: Optional[list[str]] = typer.Option(
        None, "--set", help="FIELD=v1,v2: sweep any config field too (repeatable)"
    ),
    noise: Optional[str] = typer.Option(None, "--noise", help="sensor noise std devs"),
    noise_rel: Optional[str] = typer.Option(None, "--noise-rel", help="range-proportional noise"),
    range_: Optional[str] = typer.Option(None, "--range", help="sensor ranges"),
    plant_tau: Optional[str] = typer.Option(None, "--plant-tau", help="first_order taus, s"),
    tolerance: Optional[float] = typer.Option(
        None, "--tolerance", help="relative edge error that counts as converged (0.01)"
    ),
    engine: str = typer.Option(
        "processes",
        "--engine",
        help="processes (real agents over zenoh) or twin (the offline twin, docs/twin.md)",
    ),
    check: int = typer.Option(
        0, "--check", help="with --engine twin: also run N random runs through processes"
    ),
    pool: bool = typer.Option(
        False,
        "--pool/--no-pool",
        help="reuse warm bridge and agent processes from run to run (docs/sweeps.md)",
    ),
    cluster: Optional[str] = typer.Option(
        None,
        "--cluster",
        help="run the cells on a Dask cluster: tcp://HOST:PORT of its scheduler, or local:N "
        "worker processes here (docs/sweeps.md#on-a-cluster)",
    ),
    cluster_share: Optional[Path] = typer.Option(
        None,
        "--cluster-share",
        help="with --cluster: workers write the recordings under this directory (the same "
        "path on every host) instead of sending them back",
    ),
    exchange: Optional[str] = typer.Option(
        None,
        "--exchange",
        help="sensed or peer: override the config's exchange: (docs/exchange.md); in peer "
        "mode the delays and drops go on the agent-to-agent links",
    ),
) -> None:
    """Run the grid in parallel; write results.json, results.csv and one heatmap per K."""
    from swarm.tools.sweep import grid as sweeps

    if engine == "processes":  # the runs compute in processes of their own, not here
        from swarm.tools.launch import agent_fork

        if agent_fork.wanted():  # before the config's modules load numpy: to fork the
            agent_fork.import_numpy_single_threaded()  # pool's members and the painter
    base = load_config_or_fail(config)
    if exchange is not None:
        if exchange not in ("sensed", "peer"):
            fail(f"--exchange: must be sensed or peer, got {exchange!r}")
        from swarm.formation.config import with_overrides

        base = with_overrides(base, exchange=exchange)
    if v_max is not None:
        positive("--v-max", v_max)
        from swarm.formation.config import with_overrides

        base = with_overrides(base, v_max=v_max)
    delays = parse_list(delay_ms, "--delay-ms")
    drops = parse_list(drop, "--drop", high=1.0)
    gains = parse_list(K, "--K", low_open=True) if K is not None else [base.K]
    if repeats < 1:
        fail(f"--repeats: {repeats} must be >= 1")
    if jobs < 1:
        fail(f"--jobs: {jobs} must be >= 1")
    positive("--duration", duration, "number of seconds")
    if not (math.isfinite(jitter_ms) and jitter_ms >= 0):
        fail(f"--jitter-ms: {jitter_ms:g} must be >= 0")
    if out.exists() and not out.is_dir():
        fail(f"--out: {out} exists and is not a directory")
    if tolerance is not None and not (math.isfinite(tolerance) and tolerance > 0):
        fail(f"--tolerance: {tolerance:g} must be > 0")
    extras, axis_fields = _extra_axes(base, set_axes or [], noise, plant_tau, noise_rel, range_)
    if base.scenario:
        _check_scenarios(base, extras, duration, pool)

    settings = sweeps.Settings(
        config=base.model_dump(mode="json"),
        duration=duration,
        lockstep=lockstep,
        jitter_ms=jitter_ms,
        until_converged=until_converged,
        tolerance=tolerance,
    )
    if pool and engine != "processes":
        fail("--pool: warm processes are for --engine processes")
    where = None
    if cluster is not None or cluster_share is not None:
        from swarm.tools.cli import sweep_cluster

        where = sweep_cluster.check_options(cluster, cluster_share, jobs)
    runner = _runner(pool, run_timeout or 3 * duration + 60)
    job = sweeps.Sweep(out, settings, sweeps.grid(gains, delays, drops, extras), repeats, runner)
    _check_engine(engine, check, lockstep, base, out, extras, tolerance)
    if where is not None:  # connects first: an unreachable scheduler fails before anything
        mode = "twin" if engine == "twin" else ("lockstep" if lockstep else "wall clock")
        sweep_cluster.sweep(
            job,
            where,
            share=cluster_share,
            engine=engine,
            pool=pool,
            timeout_s=run_timeout or 3 * duration + 60,
            progress=progress,
            check=check,
            base=base,
            axis_fields=axis_fields,
            mode=mode,
        )
        return
    job.prepare()
    _mark_engine(out, engine)
    painter = None
    if engine == "processes" and len(axis_fields) <= 1:  # heatmaps to draw at the end
        from swarm.tools.sweep.painter import Painter

        painter = Painter.start()  # before any thread, and the sooner the better
    total = len(job.specs())
    todo = len(job.pending())
    typer.echo(
        f"sweep: {total} runs in {len(job.cells)} cells, {total - todo} done before, {todo} to run",
        err=True,
    )
    if engine == "twin":
        _twin_sweep(job, jobs, progress, runner, check, base, axis_fields)
        return

    failed = []
    ran = False  # once the runs are done, the pool closes beside the drawing, below
    try:
        if pool and todo:  # before any thread starts: its members can be forked from here
            runner.prestart(job.pending()[0], min(jobs, todo))
        if painter is None and todo and len(axis_fields) <= 1:  # heatmaps to draw at the end
            sweeps.preload_plotting()
        if progress:
            rows = _run_with_bar(job, jobs, todo, runner, failed)
        else:
            rows = job.run(jobs, progress=lambda spec, o: failed.append(spec) if not o.ok else None,
                           on_interrupt=runner.kill_all)  # fmt: skip
        ran = True
    except KeyboardInterrupt:
        fail(f"interrupted; finished runs are kept in {out}, run the same command again to resume")
    finally:
        if not ran:
            if pool:
                runner.close()
            if painter is not None:
                painter.close()
    # The pool's processes stop (mostly waiting on them) while this thread draws the
    # heatmaps: a short sweep's end is then the longer of the two, not their sum.
    closing = _closing(runner) if pool else None
    try:
        pictures = _draw(
            job, rows, base, "lockstep" if lockstep else "wall clock", axis_fields, painter
        )
    finally:
        if closing is not None:
            closing.join()
    if pool:
        typer.echo(
            f"sweep: {runner.pools_started} pool(s) started, "
            f"{runner.pool_runs} run(s) on warm processes, "
            f"{runner.fresh_runs} fresh",
            err=True,
        )
    _list(job, rows, pictures)
    if failed:
        fail(f"{len(failed)} run(s) failed (see {out}/runs/*/r*.json); run again to retry them")


def _check_scenarios(base, extras: list, duration: float, pool: bool) -> None:
    """Each cell's scenario within the runs' duration; process events need `swarm up`'s
    supervisor, which a warm pool does not have."""
    from swarm.formation.scenario import duration_errors, process_events
    from swarm.runtime.run_config import parse_config
    from swarm.tools.sweep.axes import set_fields

    if pool and process_events(base):
        fail("--pool: not yet with the scenario's process events (use --no-pool)")
    data = base.model_dump(mode="json")
    for extra in extras or [()]:
        for line in duration_errors(parse_config(set_fields(data, extra)), duration):
            where = ", ".join(f"{field}={value}" for field, value in extra)
            fail(f"{line}{f' (with {where})' if where else ''}")


def _runner(pool: bool, timeout_s: float):
    if pool:
        from swarm.tools.sweep.warm_pool import PoolRunner

        return PoolRunner(timeout_s)
    from swarm.tools.sweep.grid import SwarmUpRunner

    return SwarmUpRunner(timeout_s)


def _extra_axes(
    base,
    specs: list[str],
    noise: Optional[str],
    plant_tau: Optional[str],
    noise_rel: Optional[str] = None,
    range_: Optional[str] = None,
):
    """The `--set`, `--noise`, `--noise-rel`, `--range`, `--plant-tau` axes.

    Returns (every combination, the axes' fields)."""
    from swarm.tools.sweep import axes as sweep_axes

    axes = [sweep_axes.parse_set(spec) for spec in specs]
    if noise is not None:
        axes.append(("sensing.noise.sigma", parse_list(noise, "--noise")))
    if noise_rel is not None:
        axes.append(("sensing.noise.rel", parse_list(noise_rel, "--noise-rel")))
    if range_ is not None:
        axes.append(("sensing.range", parse_list(range_, "--range", low_open=True)))
    if plant_tau is not None:
        axes.append(("plant.tau", parse_list(plant_tau, "--plant-tau", low_open=True)))
    extras = sweep_axes.products(axes)
    if axes:
        sweep_axes.check_combinations(base.model_dump(mode="json"), extras)
    return extras, [field for field, _ in axes]


ENGINES = ("processes", "twin")


def _check_engine(
    engine: str,
    check: int,
    lockstep: bool,
    base,
    out: Path,
    extras=((),),
    tolerance: Optional[float] = None,
) -> None:
    if engine not in ENGINES:
        fail(f"--engine: {engine!r} is not one of {', '.join(ENGINES)}")
    if check < 0:
        fail(f"--check: {check} must be >= 0")
    if check and engine != "twin":
        fail("--check compares the twin with processes; give it with --engine twin")
    if engine == "twin":
        from swarm.formation.twin import unsupported

        if not lockstep:
            fail("--engine twin reproduces lockstep runs; add --lockstep (docs/twin.md)")
        if tolerance is not None:
            fail(
                "--engine twin: --tolerance is not yet supported by the twin (it judges at "
                "the default 0.01); use --engine processes"
            )
        problem = unsupported(base) or _unsupported_axis(base, extras, unsupported)
        if problem:
            fail(f"--engine twin: {problem}")
    marker = out / "engine.txt"
    theirs = (
        marker.read_text().strip()
        if marker.exists()
        else ("processes" if (out / "sweep.json").exists() else engine)
    )
    if theirs != engine:
        fail(f"{out}: holds a sweep run by --engine {theirs}; use another --out")


def _unsupported_axis(base, extras, unsupported) -> Optional[str]:
    """Why the twin cannot model some cell of the `--set`/`--noise`/... axes, or None."""
    from swarm.runtime.run_config import parse_config
    from swarm.tools.sweep.axes import set_fields

    data = base.model_dump(mode="json")
    for extra in extras:
        if extra:
            problem = unsupported(parse_config(set_fields(data, extra)))
            if problem:
                return problem
    return None


def _mark_engine(out: Path, engine: str) -> None:
    marker = out / "engine.txt"
    if engine == "twin" and not marker.exists():
        marker.write_text(engine + "\n")


def _twin_sweep(job, jobs, progress, runner, check, base, axis_fields) -> None:
    from swarm.tools.sweep import twin_engine as sweep_twin

    failed = []
    todo = len(job.pending())
    try:
        if progress:
            rows = _with_bar(
                todo, failed, lambda advance: sweep_twin.run_sweep(job, jobs, progress=advance)
            )
        else:
            rows = sweep_twin.run_sweep(
                job, jobs, progress=lambda spec, o: failed.append(spec) if not o.ok else None
            )
    except KeyboardInterrupt:
        fail(
            f"interrupted; finished runs are kept in {job.out}, "
            "run the same command again to resume"
        )
    _report(job, rows, base, "twin", axis_fields)
    if failed:
        fail(f"{len(failed)} run(s) failed (see {job.out}/runs/*/r*.json); run again to retry them")
    if check:
        count = min(check, len(job.cells))
        typer.echo(f"check: {count} run(s) through real processes in lockstep", err=True)
        results = sweep_twin.check(job, check, runner, jobs)
        for result in results:
            typer.echo(f"check: {result.line}")
        disagree = [r for r in results if not r.agree]
        if disagree:
            fail(
                f"check: {len(disagree)} of {len(results)} run(s) disagree with the twin "
                f"(see {job.out}/check)"
            )
        typer.echo(f"check: all {len(results)} run(s) agree with the twin")


def _closing(runner):
    """`runner.close()` on a thread of its own, started; join it before the process ends."""
    import threading

    thread = threading.Thread(target=runner.close, name="pool-close")
    thread.start()
    return thread


def _report(job, rows, base, mode: str, axis_fields: list[str]) -> None:
    """The heatmaps, then the paths of everything written."""
    _list(job, rows, _draw(job, rows, base, mode, axis_fields))


def _draw(job, rows, base, mode: str, axis_fields: list[str], painter=None) -> list:
    """The heatmaps (their paths): drawn by `painter` (tools/sweep/painter.py) where it
    answers, else here."""
    from swarm.tools.sweep import grid as sweeps

    saturation = "no speed limit" if base.v_max is None else f"v_max = {base.v_max:g}"
    label = f"{base.name} ({saturation}, {mode})"
    if not axis_fields:
        pictures = painter and painter.draw("heatmaps", job.out, rows, label)
        pictures = pictures or sweeps.heatmaps(job.out, rows, label=label)
    elif len(axis_fields) == 1:
        from swarm.tools.sweep.axes import axis_heatmaps

        pictures = painter and painter.draw("axis_heatmaps", job.out, rows, axis_fields[0], label)
        pictures = pictures or axis_heatmaps(job.out, rows, axis_fields[0], label=label)
    else:
        pictures = []
        typer.echo("sweep: no heatmap with more than one --set/--noise/--plant-tau axis", err=True)
    return pictures


def _list(job, rows, pictures) -> None:
    """What fell behind real time, then the paths of everything written."""
    behind = sum(row.get("fell_behind", 0) for row in rows)
    if behind:
        from swarm.sim_bridge.realtime import ADVICE

        typer.echo(
            f"sweep: {behind} run(s) fell behind real time and are left out of the success "
            f"rates (column fell_behind); {ADVICE}",
            err=True,
        )
    typer.echo(f"{job.out / 'results.json'}\n{job.out / 'results.csv'}")
    for picture in pictures:
        typer.echo(str(picture))


@contextmanager
def sweep_bar(todo: int):
    """One progress bar over a sweep's runs, on stderr with the other talk (stdout carries
    only the paths of what was written); yields `update(status, **bar_update)`. The local
    sweep and the cluster's (tools/cli/sweep_cluster.py) share it."""
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    columns = (
        TextColumn("[bold]sweep"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[status]}"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
    )
    with Progress(*columns, transient=False, console=Console(stderr=True)) as bar:
        task = bar.add_task("runs", total=todo, status="")
        yield lambda status, **update: bar.update(task, status=status, **update)


def _with_bar(todo, failed, work):
    with sweep_bar(todo) as update:

        def advance(spec, outcome):
            if not outcome.ok:
                failed.append(spec)
            status = f"last: {spec.cell.key} r{spec.repeat}"
            status += f", {len(failed)} failed" if failed else ""
            update(status, advance=1)

        return work(advance)


def _run_with_bar(job, jobs, todo, runner, failed):
    return _with_bar(
        todo, failed, lambda advance: job.run(jobs, progress=advance, on_interrupt=runner.kill_all)
    )


def register(app: typer.Typer) -> None:
    app.command("sweep")(sweep)
