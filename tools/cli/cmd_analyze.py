"""`swarm analyze` and `swarm plot`: a run's verdict and pictures from its recording alone."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import typer

from swarm.runtime.exit_codes import EXIT_NOT_CONVERGED, EXIT_OK
from swarm.tools.cli.options import JsonVerdict, Tolerance, check_tolerance
from swarm.tools.errors import cannot_write, fail


def register(app: typer.Typer) -> None:
    app.command("analyze")(analyze)
    app.command("plot")(plot)


def _read(path: Path, agent_messages: bool = False):
    from swarm.tools.recording.reader import read_run

    run = read_run(path, agent_messages=agent_messages)
    if len(run.times) == 0:
        fail(
            f"{path}: no /state samples recorded"
            + (
                f" ({run.reason})"
                if run.reason
                else " (the run stopped before its first plant step)"
            )
        )
    return run


def _warn_if_truncated(run) -> None:
    if run.truncated:
        last = run.times[-1]
        print(
            f"warning: {run.path}: incomplete recording, read up to t = {last:.3f} s "
            f"({len(run.times)} /state samples): {run.reason}",
            file=sys.stderr,
        )


def analyze(
    recording: Path = typer.Argument(..., help="a run's .mcap file", show_default=False),
    as_json: JsonVerdict = False,
    tolerance: Tolerance = None,
) -> None:
    """Recompute a run's verdict from its recording (exit 0 converged, 3 not, 1 error).

    With a `sensing:` model it also reports the measurement error actually applied.
    """
    from swarm.formation.metrics import EDGE_TOL
    from swarm.formation.verdict import verdict_from_states
    from swarm.tools.recording.reader import read_run

    check_tolerance(tolerance)
    run = _read(recording)
    _warn_if_truncated(run)
    verdict = verdict_from_states(
        run.formation, run.times, run.positions, tol=EDGE_TOL if tolerance is None else tolerance
    )
    recorded = run.verdict
    differences = [] if recorded is None else verdict_differences(recorded, verdict)
    matches = None if recorded is None else not differences
    from swarm.sim_bridge.realtime import from_recording

    realtime = from_recording(
        run.info.get("mode", "?"),
        recorded,
        run.status,
        run.events,
        run.config.rate_hz,
        run.config.plant_hz,
    )
    measurement = None
    if run.config.sensing is not None:
        from swarm.tools.recording.measurement_report import measurement_report

        sense = read_run(recording, agent_messages=True).sense
        measurement = measurement_report(sense, run.config.sensing)
    if as_json:
        report = {
            **verdict,
            "file": str(recording),
            "run": run.run_id,
            "truncated": run.truncated,
            "truncation": run.reason or None,
            "matches_recorded_verdict": matches,
            "differences_from_recorded": differences,
            "realtime": realtime,
        }
        if measurement is not None:
            report["measurement_error"] = measurement
        print(json.dumps(report))
    else:
        _print_verdict(run, verdict, matches, differences)
        _print_realtime(realtime)
        if measurement is not None:
            _print_measurement(measurement)
    raise typer.Exit(EXIT_OK if verdict["converged"] else EXIT_NOT_CONVERGED)


def verdict_differences(recorded: dict, computed: dict) -> list[str]:
    """`key: recorded R, from the file C` for each verdict field that differs. A recording
    older than a verdict field (e.g. steady_error) is compared on the fields it has."""
    return [
        f"{key}: recorded {recorded[key]!r}, from the file {value!r}"
        for key, value in computed.items()
        if key in recorded and recorded[key] != value
    ]


def _print_verdict(run, verdict: dict, matches: bool | None, differences: list[str] = ()) -> None:
    config = run.config
    mode = run.info.get("mode", "?")
    print(f"{run.path}: run {run.run_id}, {config.name}, {run.formation.n} agents, {mode} mode")
    error = verdict["final_max_edge_error"]
    error_text = "n/a" if error is None else f"{100 * error:.3g} %"
    if verdict["converged"]:
        head = f"converged at t = {verdict['convergence_time']:.3f} s"
    else:
        head = "did NOT converge" + (f" ({verdict['reason']})" if verdict.get("reason") else "")
    from swarm.tools.wording import flips_text

    print(
        f"{head}; final max edge error {error_text}; {flips_text(verdict)}; "
        f"{verdict['samples']} samples over {verdict['duration']:.3f} s"
    )
    if verdict["flipped_cliques"]:
        print("flipped at the end: " + ", ".join(str(tuple(c)) for c in verdict["flipped_cliques"]))
    from swarm.tools.recording.mission_lines import mission_lines

    for line in mission_lines(verdict):
        print(line)
    if matches is None:
        print(
            "no verdict recorded at close"
            + (" (the recording is incomplete)" if run.truncated else "")
        )
    else:
        missing = " (the file has parts missing)" if run.truncated else ""
        print(
            "the recorded verdict " + ("matches" if matches else "DIFFERS from this one" + missing)
        )
        for line in differences:
            print(f"  {line}")


def _print_realtime(realtime: dict | None) -> None:
    from swarm.sim_bridge.realtime import verdict_lines

    for line in verdict_lines(realtime):
        print(
            line
            + (
                " (partial: from what was recorded before the run broke off)"
                if realtime.get("partial") and line.startswith("real time")
                else ""
            )
        )


def _print_measurement(report: dict) -> None:
    if not report["measurements"]:
        print(
            f"measurement error: no measurements recorded ({report['out_of_range']} out of range)"
        )
        return
    mean, std = report["mean"], report["std"]
    outliers = report.get("outlier_rate")
    print(
        f"measurement error over {report['measurements']} measured vectors: mean "
        f"[{mean[0]:.3g}, {mean[1]:.3g}], std [{std[0]:.3g}, {std[1]:.3g}], "
        f"rms {report['rms']:.3g}"
        + ("" if outliers is None else f", outliers {100 * outliers:.2f} %")
        + f"; {report['out_of_range']} neighbours out of range"
    )


def plot(
    recording: Path = typer.Argument(..., help="a run's .mcap file", show_default=False),
    output: Path = typer.Option(
        ...,
        "-o",
        "--output",
        show_default=False,
        help="the figure to write (PNG, JPEG, SVG, PDF, ...: by its suffix)",
    ),
) -> None:
    """Draw trajectories, edge error over time (log scale) and the final formation."""
    from swarm.tools.plots.formats import check_figure_path

    check_figure_path(output, "-o")
    run = _read(recording)
    _warn_if_truncated(run)
    from swarm.tools.plots.run import plot_run

    with cannot_write(output):
        plot_run(run, output)
    print(f"wrote {output}")
