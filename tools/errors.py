"""The tools layer's errors, and how a `swarm` verb reports bad input.

`ToolError` is the base of the errors of the tools layer; `UserError` is the CLI's own:
a problem the user can fix. `one_line_errors` below is the one place that turns these, and
the other layers' bases, into `error: ...` lines on stderr and exit 1 (docs/design.md,
"Errors and exit codes"); both ways into a verb go through it, typer's
(`OneLineErrors.main`, tools/cli/app.py) and the lean one (`run_lean`,
tools/launch/lean_entry.py). A verb calls `fail(...)` or lets a layer's error through.
"""

from __future__ import annotations

import math
import sys
from contextlib import contextmanager
from typing import Iterator, NoReturn, Optional


class ToolError(Exception):
    """A problem of a tool (a recording that cannot be read, a benchmark that cannot
    run); `str(error)` is one line."""


# Every layer's base (docs/design.md, "Errors and exit codes"): one of these reaching the
# command line is a problem to report in one line each, never a traceback.
def _layer_errors() -> tuple:
    from swarm.formation.errors import FormationError
    from swarm.runtime.errors import SwarmRuntimeError
    from swarm.sim_bridge.errors import BridgeError

    return (FormationError, SwarmRuntimeError, BridgeError, ToolError)


LAYER_ERRORS = _layer_errors()


class UserError(ToolError):
    """A problem the user can fix; printed as one line per entry, no traceback."""

    def __init__(self, *lines: str):
        self.lines = [line for line in lines if line]
        super().__init__("\n".join(self.lines))


def error_lines(error: BaseException) -> list[str]:
    """What an error says, one entry per `error: ...` line (never a line without it)."""
    lines = getattr(error, "lines", None)
    if lines is not None:
        return list(lines)
    return str(error).splitlines() or [type(error).__name__]


@contextmanager
def one_line_errors() -> Iterator[None]:
    """The one reporter: a layer's error (LAYER_ERRORS) raised inside becomes one
    `error: ...` line on stderr per line it holds, and SystemExit(EXIT_ERROR). Any other
    exception is a bug and goes on with its traceback."""
    try:
        yield
    except LAYER_ERRORS as error:
        from swarm.runtime.exit_codes import EXIT_ERROR

        for line in error_lines(error):
            print(f"error: {line}", file=sys.stderr)
        raise SystemExit(EXIT_ERROR) from None


def drop_stdout() -> None:
    """Whoever read our stdout has gone (`swarm up ... | head -1`): send the rest of it
    nowhere, so that neither the next print nor the flush at exit raises BrokenPipeError."""
    import os

    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, sys.stdout.fileno())
    finally:
        os.close(devnull)


def fail(*lines: str) -> NoReturn:
    raise UserError(*lines)


@contextmanager
def user_errors(*kinds: type[BaseException], prefix: str = "") -> Iterator[None]:
    """Errors of `kinds` raised inside become a UserError, each line after `prefix: `.

    For errors that are not a layer's own (a ValueError, an OSError), or to say who
    failed (`agent 3: ...`); a layer's own error needs nothing to be reported."""
    try:
        yield
    except kinds as error:
        lines = error_lines(error)
        raise UserError(*(f"{prefix}: {line}" if prefix else line for line in lines)) from error


@contextmanager
def cannot_write(where, what: str = "") -> Iterator[None]:
    """An OSError raised inside, as one line: `WHERE: cannot write[ WHAT] (why)`."""
    try:
        yield
    except OSError as error:
        thing = f" {what}" if what else ""
        raise UserError(f"{where}: cannot write{thing} ({error.strerror or error})") from error


def positive(option: str, value: Optional[float], what: str = "number") -> None:
    """Fail with one line unless `value` is None or a finite number > 0."""
    if value is not None and not (math.isfinite(value) and value > 0):
        fail(f"{option}: must be a positive {what}, got {value:g}")


def load_config_or_fail(path):
    """Load and validate a formation config; its problems are reported as ConfigError."""
    from swarm.runtime.run_config import load_config

    return load_config(path)


def run_id_or_fail(run, config) -> str:
    """`--run` checked (one line on a bad id), or without one (or an empty one) the run id
    made from the config's name."""
    from swarm.runtime.keys import check_run_id, run_id_from_name

    if not run:
        return run_id_from_name(config.name)
    with user_errors(ValueError, prefix="--run"):
        return check_run_id(run)
