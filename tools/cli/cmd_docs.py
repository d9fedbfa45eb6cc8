"""`swarm docs`: the documentation generated from the code (today: the config reference)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from swarm.tools.errors import cannot_write

docs = typer.Typer(
    help="Generate the documentation that is derived from the code.", no_args_is_help=True
)


@docs.command("config")
def config_reference(
    out: Optional[Path] = typer.Option(
        None, "-o", "--out", help="write here (docs/config.md) instead of printing"
    ),
) -> None:
    """The config reference (docs/config.md), from the models' field descriptions."""
    from swarm.tools.cli.config_doc import render

    text = render()
    if out is None:
        typer.echo(text, nl=False)
        return
    with cannot_write(out):
        out.write_text(text, encoding="utf-8")
    typer.echo(f"wrote {out}", err=True)


def register(app: typer.Typer) -> None:
    app.add_typer(
        docs,
        name="docs",
        help="Generate the documentation derived from the code "
        "(`swarm docs config -o docs/config.md`).",
    )
