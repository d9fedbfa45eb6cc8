"""The `swarm` command line as a typer app: every verb's flags, help and usage errors.

tools/cli/main.py builds it for a verb's command line, unless tools/launch/lean_entry.py reads that line
without typer (a well-formed line of a verb whose processes `swarm up` starts).
"""

from __future__ import annotations

import importlib
import sys
from contextlib import contextmanager
from typing import Iterator, Optional

import typer

from swarm.runtime.exit_codes import EXIT_ERROR, EXIT_OK
from swarm.tools.cli.main import VERBS, interrupted
from swarm.tools.errors import one_line_errors


class OneLineErrors(typer.core.TyperGroup):
    """Errors as `error: ...` lines on stderr and exit 1: usage errors (bad option values,
    unknown verbs) here, every layer's errors through the one reporter
    (tools.errors.one_line_errors, which the lean path uses too)."""

    def main(self, *args, standalone_mode: bool = True, **kwargs):
        try:  # recent typer vendors click as typer._click
            from typer._click import exceptions
        except ImportError:
            from click import exceptions

        try:
            with one_line_errors():
                result = super().main(*args, standalone_mode=False, **kwargs)
        except exceptions.NoArgsIsHelpError as error:
            error.show()  # `swarm` alone prints its help
            sys.exit(EXIT_ERROR)
        except exceptions.ClickException as error:
            where = error.ctx.command_path if getattr(error, "ctx", None) else "swarm"
            message = " ".join(error.format_message().split())
            print(f"error: {where}: {message}", file=sys.stderr)
            sys.exit(EXIT_ERROR)
        except typer.Abort:  # a Ctrl-C before a verb took over its signals (below)
            interrupted()
        if not standalone_mode:
            return result
        sys.exit(result if isinstance(result, int) else EXIT_OK)

    # typer turns a KeyboardInterrupt into a silent exit 130 (typer.Exit), which a verb's
    # own status could not be told from: a Ctrl-C is made an Abort before typer sees it,
    # both while the command line is read and while the verb runs.
    def make_context(self, *args, **kwargs):
        with _interrupt_as_abort():
            return super().make_context(*args, **kwargs)

    def invoke(self, ctx):
        with _interrupt_as_abort():
            return super().invoke(ctx)


@contextmanager
def _interrupt_as_abort() -> Iterator[None]:
    try:
        yield
    except KeyboardInterrupt as interrupt:
        raise typer.Abort() from interrupt


def _usage_name(argument) -> str:
    """An argument on the usage line as CONFIG or [CONFIG] (typer writes {config})."""
    name = (argument.metavar or argument.name or "").upper()
    name = name if argument.required else f"[{name}]"
    return name + ("..." if argument.nargs != 1 else "")


if hasattr(typer.core.TyperArgument, "_usage_display_name"):
    typer.core.TyperArgument._usage_display_name = _usage_name


def _root() -> None:
    """Deployment-style testing of reflection-free formation control over zenoh."""


def build_app(verb: Optional[str] = None) -> typer.Typer:
    """The `swarm` app with every verb; for a known `verb`, only the verbs of its module."""
    app = typer.Typer(
        name="swarm",
        cls=OneLineErrors,
        # Plain help: rich would cost a large import on every --help, read `[x, y]` in help
        # texts as markup and show flags as `<bool>`.
        rich_markup_mode=None,
        no_args_is_help=True,
        add_completion=False,
        pretty_exceptions_enable=False,
    )
    # a callback keeps the app a group even with one verb (`swarm host ...` names its verb)
    app.callback()(_root)
    modules = [VERBS[verb]] if verb in VERBS else list(dict.fromkeys(VERBS.values()))
    for module in modules:
        importlib.import_module(module).register(app)
    return app
