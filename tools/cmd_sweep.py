"""`swarm sweep`: the robustness map over delay x drop x K (see tools/sweep.py)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Optional

import typer

from tools.errors import fail, load_config_or_fail, positive


def parse_list(text: str, option: str, low: float = 0.0, high: float = math.inf, low_open: bool = False) -> list[float]:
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
    delay_ms: str = typer.Option("0,25,50,100,200", "--delay-ms", help="one-way delays per message, ms"),
    drop: str = typer.Option("0,0.1,0.3,0.5", "--drop", help="i.i.d. loss probabilities per message"),
    K: Optional[str] = typer.Option(None, "--K", help="signed-area gains (default: the config's K)"),
    repeats: int = typer.Option(1, "--repeats", help="runs per cell (seeds and starts differ)"),
    lockstep: bool = typer.Option(False, "--lockstep", help="virtual time: fast and deterministic"),
    duration: float = typer.Option(10.0, "--duration", help="plant seconds per run"),
    jobs: int = typer.Option(1, "--jobs", help="runs in parallel"),
    out: Path = typer.Option(..., "--out", help="sweep directory (resumed if it exists)"),
    jitter_ms: float = typer.Option(0.0, "--jitter-ms", help="normal jitter on every delay, ms"),
    v_max: Optional[float] = typer.Option(None, "--v-max", help="speed saturation for every run (default: the config's)"),
    until_converged: bool = typer.Option(False, "--until-converged", help="stop each run once converged"),
    run_timeout: Optional[float] = typer.Option(None, "--run-timeout", help="s before a run is killed"),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="show a progress bar"),
    set_axes: Optional[list[str]] = typer.Option(
        None, "--set", help="FIELD=v1,v2: sweep any config field too (repeatable)"),
    noise: Optional[str] = typer.Option(None, "--noise", help="sensor noise std devs"),
    noise_rel: Optional[str] = typer.Option(None, "--noise-rel", help="range-proportional noise"),
    range_: Optional[str] = typer.Option(None, "--range", help="sensor ranges"),
    plant_tau: Optional[str] = typer.Option(None, "--plant-tau", help="first_order taus, s"),
    tolerance: Optional[float] = typer.Option(
        None, "--tolerance", help="relative edge error that counts as converged (0.01)"),
) -> None:
    """Run the grid in parallel; write results.json, results.csv and one heatmap per K."""
    from tools import sweep as sweeps

    base = load_config_or_fail(config)
    if v_max is not None:
        positive("--v-max", v_max)
        from formation.config import with_overrides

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

    settings = sweeps.Settings(
        config=base.model_dump(mode="json"),
        duration=duration,
        lockstep=lockstep,
        jitter_ms=jitter_ms,
        until_converged=until_converged,
        tolerance=tolerance,
    )
    runner = sweeps.SwarmUpRunner(timeout_s=run_timeout or 3 * duration + 60)
    job = sweeps.Sweep(out, settings, sweeps.grid(gains, delays, drops, extras), repeats, runner)
    try:
        job.prepare()
    except sweeps.UserError as error:
        fail(*error.lines)
    total = len(job.specs())
    todo = len(job.pending())
    typer.echo(f"sweep: {total} runs in {len(job.cells)} cells, {total - todo} done before, {todo} to run", err=True)

    failed = []
    try:
        if progress:
            rows = _run_with_bar(job, jobs, todo, runner, failed)
        else:
            rows = job.run(jobs, progress=lambda spec, o: failed.append(spec) if not o.ok else None,
                           on_interrupt=runner.kill_all)  # fmt: skip
    except KeyboardInterrupt:
        fail(f"interrupted; finished runs are kept in {out}, run the same command again to resume")
    saturation = "no speed limit" if base.v_max is None else f"v_max = {base.v_max:g}"
    label = f"{base.name} ({saturation}, {'lockstep' if lockstep else 'wall clock'})"
    if not axis_fields:
        pictures = sweeps.heatmaps(out, rows, label=label)
    elif len(axis_fields) == 1:
        from tools.sweep_axes import axis_heatmaps

        pictures = axis_heatmaps(out, rows, axis_fields[0], label=label)
    else:
        pictures = []
        typer.echo("sweep: no heatmap with more than one --set/--noise/--plant-tau axis", err=True)
    behind = sum(row.get("fell_behind", 0) for row in rows)
    if behind:
        from sim_bridge.realtime import ADVICE

        typer.echo(f"sweep: {behind} run(s) fell behind real time and are left out of the success "
                   f"rates (column fell_behind); {ADVICE}", err=True)
    typer.echo(f"{out / 'results.json'}\n{out / 'results.csv'}")
    for picture in pictures:
        typer.echo(str(picture))
    if failed:
        fail(f"{len(failed)} run(s) failed (see {out}/runs/*/r*.json); run again to retry them")


def _extra_axes(base, specs: list[str], noise: Optional[str], plant_tau: Optional[str],
                noise_rel: Optional[str] = None, range_: Optional[str] = None):
    """The `--set`, `--noise`, `--noise-rel`, `--range`, `--plant-tau` axes.

    Returns (every combination, the axes' fields)."""
    from tools import sweep_axes

    try:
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
    except sweep_axes.UserError as error:
        fail(*error.lines)
    return extras, [field for field, _ in axes]


def _run_with_bar(job, jobs, todo, runner, failed):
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
    with Progress(*columns, transient=False) as bar:
        task = bar.add_task("runs", total=todo, status="")

        def advance(spec, outcome):
            if not outcome.ok:
                failed.append(spec)
            status = f"last: {spec.cell.key} r{spec.repeat}" + (f", {len(failed)} failed" if failed else "")
            bar.update(task, advance=1, status=status)

        return job.run(jobs, progress=advance, on_interrupt=runner.kill_all)


def register(app: typer.Typer) -> None:
    app.command("sweep")(sweep)
