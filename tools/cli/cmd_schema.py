"""`swarm schema`: the JSON Schemas of the wire messages (docs/protocol.md, "Messages")."""

from __future__ import annotations

from typing import Annotated

import typer

from swarm.tools.errors import fail


def schema_command(
    out: Annotated[
        str, typer.Option("--out", help="folder to write <message>.json into (created if missing)")
    ],
) -> None:
    """Write the JSON Schema (draft 2020-12) of every wire message: sense, cmd, status, tick, state.

    They are generated from the message models the runtime validates with; the MCAP
    recordings embed the same ones. Exit status: 0 written, 1 error.
    """
    from swarm.runtime.schemas import write_schemas

    try:
        paths = write_schemas(out)
    except OSError as error:
        fail(f"--out {out}: {error.strerror or error}")
    for path in paths:
        print(path)


def register(app: typer.Typer) -> None:
    app.command("schema")(schema_command)
