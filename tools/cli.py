"""The `swarm` command line. Each group of verbs lives in its own module and
registers itself here; heavy imports stay inside the commands so that spawning
a `swarm agent` process stays cheap."""

from __future__ import annotations

import sys

import typer

from tools import (
    cmd_bench,
    cmd_certify,
    cmd_conformance,
    cmd_config,
    cmd_deploy,
    cmd_host,
    cmd_offline,
    cmd_record,
    cmd_run,
    cmd_schema,
    cmd_sweep,
)
from tools.errors import EXIT_ERROR, UserError


class OneLineErrors(typer.core.TyperGroup):
    """Usage errors (bad option values, unknown verbs) as one `error: ...` line, exit 1."""

    def main(self, *args, standalone_mode: bool = True, **kwargs):
        try:  # recent typer vendors click as typer._click
            from typer._click import exceptions
        except ImportError:
            from click import exceptions

        try:
            result = super().main(*args, standalone_mode=False, **kwargs)
        except exceptions.NoArgsIsHelpError as error:
            error.show()  # `swarm` alone prints its help
            sys.exit(EXIT_ERROR)
        except exceptions.ClickException as error:
            where = error.ctx.command_path if getattr(error, "ctx", None) else "swarm"
            message = " ".join(error.format_message().split())
            print(f"error: {where}: {message}", file=sys.stderr)
            sys.exit(EXIT_ERROR)
        except typer.Abort:
            print("error: aborted", file=sys.stderr)
            sys.exit(EXIT_ERROR)
        if not standalone_mode:
            return result
        sys.exit(result if isinstance(result, int) else 0)


app = typer.Typer(
    name="swarm",
    cls=OneLineErrors,
    help="Deployment-style testing of reflection-free formation control over zenoh.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

for module in (cmd_config, cmd_offline, cmd_run, cmd_host, cmd_record, cmd_certify, cmd_sweep, cmd_deploy, cmd_bench):
    module.register(app)
for module in (cmd_schema, cmd_conformance):  # the agent protocol (docs/protocol.md)
    module.register(app)


def main() -> None:
    try:
        app()
    except UserError as error:
        for line in error.lines:
            print(f"error: {line}", file=sys.stderr)
        sys.exit(EXIT_ERROR)
