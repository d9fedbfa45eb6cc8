"""`swarm validate` and `swarm make-config`."""

from __future__ import annotations

from pathlib import Path

import typer

from tools.errors import fail, load_config_or_fail, positive


def validate(config: Path = typer.Argument(..., help="formation YAML file")) -> None:
    """Check a formation config; print every problem as `place: problem`."""
    formation_config = load_config_or_fail(config)
    from formation.graph import Formation

    formation = Formation(formation_config)
    typer.echo(
        f"{config}: ok ({formation.n} agents, {len(formation.edges)} edges, "
        f"{len(formation.cliques)} cliques)"
    )


def make_config(
    kind: str = typer.Argument(..., help="lattice"),
    n: int = typer.Option(..., "--n", help="number of agents (at least 3)"),
    shape: str = typer.Option("hex", "--shape", help="hex (a hexagonal patch) or strip (a band)"),
    rows: int = typer.Option(2, "--rows", help="height of a strip, in rows"),
    d: float = typer.Option(1.0, "--d", help="edge length"),
    K: float = typer.Option(20.0, "--K", help="area gain"),
) -> None:
    """Print a generated formation config as YAML (a triangular lattice of any size)."""
    from formation.lattice import SHAPES, config_yaml, lattice_config

    if kind != "lattice":
        fail(f"make-config: unknown kind {kind!r} (known: lattice)")
    if shape not in SHAPES:
        fail(f"--shape: unknown shape {shape!r} (known: {', '.join(SHAPES)})")
    if n < 3:
        fail(f"--n: a lattice formation needs at least 3 agents, got {n}")
    if shape == "strip" and rows < 2:
        fail(f"--rows: a strip needs at least 2 rows, got {rows}")
    for option, value in (("--d", d), ("--K", K)):
        positive(option, value)
    typer.echo(config_yaml(lattice_config(n, shape, d=d, K=K, rows=rows)), nl=False)


def register(app: typer.Typer) -> None:
    app.command("validate")(validate)
    app.command("make-config")(make_config)
