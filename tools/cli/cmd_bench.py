"""`swarm bench [--only NAME] [--json]`: the speed targets, measured against baselines
in the same run (never as timed tests)."""

from __future__ import annotations

import json
from typing import Optional

import typer

from swarm.tools import bench as registry  # names only; each benchmark imports its module when run
from swarm.tools.errors import fail


def bench(
    only: Optional[str] = typer.Option(
        None,
        "--only",
        metavar="NAME",
        help=f"run just this benchmark: {', '.join(registry.BENCHMARKS)}",
    ),
    as_json: bool = typer.Option(False, "--json", help="print the results as one JSON object"),
) -> None:
    """Run the benchmarks (see tools/bench) and print what they measured."""
    BENCHMARKS = registry.BENCHMARKS  # looked up now: tests replace the registry
    if only is not None and only not in BENCHMARKS:
        fail(f"--only: unknown benchmark {only!r} (known: {', '.join(BENCHMARKS)})")
    names = [only] if only else list(BENCHMARKS)
    results: dict = {}
    for name in names:
        measured = BENCHMARKS[name]()
        results.update(measured)
        if not as_json:
            typer.echo(f"{name}:")
            for line in _lines(measured, "  "):
                typer.echo(line)
    if as_json:
        typer.echo(json.dumps(results, indent=2))


def _lines(value, indent: str):
    for key, item in value.items():
        if isinstance(item, dict):
            yield f"{indent}{key}:"
            yield from _lines(item, indent + "  ")
        elif isinstance(item, float):
            yield f"{indent}{key}: {item:.4g}"
        else:
            yield f"{indent}{key}: {item}"


def register(app: typer.Typer) -> None:
    app.command("bench")(bench)
