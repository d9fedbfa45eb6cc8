"""`swarm validate` and `swarm make-config`."""

from __future__ import annotations

from pathlib import Path

import typer

from tools.errors import load_config_or_fail, not_yet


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
    n: int = typer.Option(..., "--n", help="number of agents"),
    shape: str = typer.Option("hex", "--shape", help="strip or hex"),
) -> None:
    """Print a generated formation config as YAML."""
    not_yet("swarm make-config")


def register(app: typer.Typer) -> None:
    app.command("validate")(validate)
    app.command("make-config")(make_config)
