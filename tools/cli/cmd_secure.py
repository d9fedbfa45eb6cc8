"""`swarm secure init CONFIG --out DIR`: the identities and the access control of one run
(docs/security.md); the helpers the other verbs use for `--secure DIR` are
tools/deploy/credentials.py."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from swarm.tools.cli.options import ConfigFile
from swarm.tools.errors import cannot_write, fail, load_config_or_fail, run_id_or_fail

secure_app = typer.Typer(
    help="Identities and access control for a secured run (docs/security.md).", no_args_is_help=True
)


@secure_app.command("init")
def init_command(
    config: ConfigFile,
    out: Annotated[Path, typer.Option("--out", help="directory to write (created; mode 0700)")],
    run: Annotated[
        Optional[str], typer.Option(help="run id the credentials are for (default: config name)")
    ] = None,
) -> None:
    """Credentials per agent, bridge, viewer and router, and the router's zenoh config with
    access control (default deny), generated from the formation.

    Running it again over the same directory rotates every password.
    """
    from swarm.formation.graph import Formation
    from swarm.runtime.secure import write_directory

    formation_config = load_config_or_fail(config)
    formation = Formation(formation_config)
    run_id = run_id_or_fail(run, formation_config)
    if out.exists() and not out.is_dir():
        fail(f"--out {out}: exists and is not a directory")
    with cannot_write(f"--out {out}"):
        parents = {a: formation.sensed_neighbours(a) for a in formation.ids}
        names = write_directory(out, run_id, formation_config.name, list(formation.ids), parents)
    # Only names and paths: the passwords stay in the files.
    typer.echo(
        f"wrote {out}: {len(names)} identities ({', '.join(names[:3])}, ...) for run {run_id}; "
        f"router config {out / 'router.json5'}",
        err=True,
    )


def register(app: typer.Typer) -> None:
    app.add_typer(secure_app, name="secure")
