"""`swarm docs`: the documentation generated from the code: the config reference and the
field tables of the protocol."""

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


@docs.command("protocol")
def protocol_tables(
    out: Optional[Path] = typer.Option(
        None,
        "-o",
        "--out",
        help="the protocol document to update in place (docs/protocol.md); without it, print "
        "the tables",
    ),
) -> None:
    """The field tables of docs/protocol.md, from the wire message models (the prose around
    them is written by hand; the tables between its markers are rewritten)."""
    from swarm.tools.conformance.protocol_doc import MODELS, render, table
    from swarm.tools.errors import fail

    if out is None:
        typer.echo("\n\n".join(f"{name}\n\n" + "\n".join(table(name)) for name in MODELS))
        return
    try:
        text = out.read_text(encoding="utf-8")
    except OSError as error:
        fail(f"{out}: cannot read ({error.strerror or error})")
    try:
        rendered = render(text)
    except ValueError as error:
        fail(str(error))
    with cannot_write(out):
        out.write_text(rendered, encoding="utf-8")
    typer.echo(f"wrote {out}", err=True)


def register(app: typer.Typer) -> None:
    app.add_typer(
        docs,
        name="docs",
        help="Generate the documentation derived from the code "
        "(`swarm docs config -o docs/config.md`, `swarm docs protocol -o docs/protocol.md`).",
    )
