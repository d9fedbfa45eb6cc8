"""The `swarm` command line. Each group of verbs lives in its own module and
registers itself here. A process imports only the module of its own verb, and heavy
imports stay inside the commands, so that spawning a `swarm agent` process stays cheap
(docs/performance.md, "Start-up")."""

from __future__ import annotations

import importlib
import sys
from typing import Optional

import typer

from swarm.formation.errors import FormationError
from swarm.runtime.errors import SwarmRuntimeError
from swarm.runtime.exit_codes import EXIT_ERROR
from swarm.sim_bridge.errors import BridgeError
from swarm.tools.errors import ToolError, error_lines

# Every layer's base (docs/design.md, "Errors and exit codes"): one of these reaching the
# command line is a problem to report in one line each, never a traceback.
LAYER_ERRORS = (FormationError, SwarmRuntimeError, BridgeError, ToolError)

# verb -> the module that registers it, in the order `swarm --help` lists them
VERBS = {
    "validate": "swarm.tools.cmd_config",
    "make-config": "swarm.tools.cmd_config",
    "simulate": "swarm.tools.cmd_offline",
    "plot-basin": "swarm.tools.cmd_offline",
    "bridge": "swarm.tools.cmd_run",
    "agent": "swarm.tools.cmd_run",
    "up": "swarm.tools.cmd_run",
    "host": "swarm.tools.cmd_host",
    "analyze": "swarm.tools.cmd_analyze",
    "plot": "swarm.tools.cmd_analyze",
    "certify": "swarm.tools.cmd_certify",
    "sweep": "swarm.tools.cmd_sweep",
    "pool-bridge": "swarm.tools.cmd_pool",  # hidden: the processes `swarm sweep --pool` keeps warm
    "pool-agent": "swarm.tools.cmd_pool",
    "router": "swarm.tools.cmd_deploy",
    "compose": "swarm.tools.cmd_deploy",
    "bench": "swarm.tools.cmd_bench",
    "schema": "swarm.tools.cmd_schema",  # the agent protocol (docs/protocol.md)
    "conformance": "swarm.tools.cmd_conformance",
    "docs": "swarm.tools.cmd_docs",
    "secure": "swarm.tools.secure",
}


class OneLineErrors(typer.core.TyperGroup):
    """The one place errors become `error: ...` lines on stderr and exit 1: usage errors
    (bad option values, unknown verbs) and every layer's errors (LAYER_ERRORS)."""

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
        except typer.Abort:  # click's form of a Ctrl-C before a verb took over its signals
            print("error: interrupted", file=sys.stderr)
            sys.exit(EXIT_ERROR)
        except LAYER_ERRORS as error:
            for line in error_lines(error):
                print(f"error: {line}", file=sys.stderr)
            sys.exit(EXIT_ERROR)
        if not standalone_mode:
            return result
        sys.exit(result if isinstance(result, int) else 0)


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


def __getattr__(name: str):
    if name == "app":  # every verb, built on first use (tests drive it with CliRunner)
        app = globals()["app"] = build_app()
        return app
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def with_live_port(argv: list[str]) -> list[str]:
    """`--live` without a port means Foxglove's default port (click has no optional values)."""
    out = []
    for index, arg in enumerate(argv):
        out.append(arg)
        if arg == "--live":
            following = argv[index + 1] if index + 1 < len(argv) else ""
            if not following.lstrip("-").isdigit():
                out.append("8765")
    return out


def main() -> None:
    args = with_live_port(sys.argv[1:])
    verb = args[0] if args and not args[0].startswith("-") else None
    try:
        build_app(verb)(args=args)
    except KeyboardInterrupt:  # before click runs, or after it returned
        print("error: interrupted", file=sys.stderr)
        sys.exit(EXIT_ERROR)
