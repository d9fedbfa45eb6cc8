"""The `swarm` command line. Each group of verbs lives in its own module and
registers itself here; heavy imports stay inside the commands so that spawning
a `swarm agent` process stays cheap."""

from __future__ import annotations

import sys

import typer

from tools import (
    cmd_bench,
    cmd_certify,
    cmd_config,
    cmd_deploy,
    cmd_offline,
    cmd_record,
    cmd_run,
    cmd_sweep,
)
from tools.errors import EXIT_ERROR, UserError

app = typer.Typer(
    name="swarm",
    help="Deployment-style testing of reflection-free formation control over zenoh.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

for module in (cmd_config, cmd_offline, cmd_run, cmd_record, cmd_certify, cmd_sweep, cmd_deploy, cmd_bench):
    module.register(app)


def main() -> None:
    try:
        app()
    except UserError as error:
        for line in error.lines:
            print(f"error: {line}", file=sys.stderr)
        sys.exit(EXIT_ERROR)
