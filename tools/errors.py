"""How every `swarm` verb reports bad input: one line per problem on stderr, exit 1."""

from __future__ import annotations

import math
import sys
from typing import NoReturn, Optional

import typer

from runtime.exit_codes import EXIT_ERROR


class UserError(Exception):
    """A problem the user can fix; printed as one line per entry, no traceback."""

    def __init__(self, *lines: str):
        self.lines = [line for line in lines if line]
        super().__init__("\n".join(self.lines))


def fail(*lines: str) -> NoReturn:
    for line in lines:
        print(f"error: {line}", file=sys.stderr)
    raise typer.Exit(EXIT_ERROR)


def positive(option: str, value: Optional[float], what: str = "number") -> None:
    """Fail with one line unless `value` is None or a finite number > 0."""
    if value is not None and not (math.isfinite(value) and value > 0):
        fail(f"{option}: must be a positive {what}, got {value:g}")


def load_config_or_fail(path):
    """Load and validate a formation config, or print its problems and exit 1."""
    from formation.errors import ConfigError
    from runtime.run_config import load_config

    try:
        return load_config(path)
    except ConfigError as error:
        fail(*error.lines)


def run_id_or_fail(run, config) -> str:
    """`--run` checked (one line on a bad id), or the run id made from the config's name."""
    from runtime.keys import check_run_id, run_id_from_name

    if run is None:
        return run_id_from_name(config.name)
    try:
        return check_run_id(run)
    except ValueError as error:
        fail(f"--run: {error}")
