"""`swarm validate` and `swarm make-config`."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from swarm.tools.errors import fail, load_config_or_fail, positive
from swarm.tools.launch.run_verbs import warn_if_fast_start

DEFAULT_RATE_HZ = 50.0  # the config's rate_hz default, which make-config leaves as is


def validate(config: Path = typer.Argument(..., help="formation YAML file")) -> None:
    """Check a formation config; print every problem as `place: problem`."""
    formation_config = load_config_or_fail(config)
    from swarm.formation.graph import Formation

    formation = Formation(formation_config)
    warn_if_fast_start(formation)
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
    v_max: Optional[str] = typer.Option(
        None,
        "--v-max",
        metavar="SPEED",
        help="speed limit per agent, or 'none'; default 0.1 d x rate_hz (5 d at 50 Hz), "
        "which keeps each control period's step to a tenth of an edge so the sampled "
        "loop converges",
    ),
) -> None:
    """Print a generated formation config as YAML (a triangular lattice of any size)."""
    from swarm.formation.lattice import SHAPES, config_yaml, lattice_config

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
    limit = _v_max(v_max, d)
    typer.echo(config_yaml(lattice_config(n, shape, d=d, K=K, rows=rows, v_max=limit)), nl=False)


def _v_max(text: Optional[str], d: float) -> Optional[float]:
    from swarm.formation.sampling import suggested_v_max

    if text is None:
        return suggested_v_max(d, DEFAULT_RATE_HZ)
    if text.strip().lower() in ("none", "null"):
        return None
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not (value > 0 and value != float("inf")):
        fail(f"--v-max: must be a positive number or 'none', got {text!r}")
    return value


def register(app: typer.Typer) -> None:
    app.command("validate")(validate)
    app.command("make-config")(make_config)
