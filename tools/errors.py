"""How every `swarm` verb reports bad input: one line per problem on stderr, exit 1."""

from __future__ import annotations

import sys
from typing import NoReturn

import typer

EXIT_ERROR = 1


class UserError(Exception):
    """A problem the user can fix; printed as one line per entry, no traceback."""

    def __init__(self, *lines: str):
        self.lines = [line for line in lines if line]
        super().__init__("\n".join(self.lines))


def fail(*lines: str) -> NoReturn:
    for line in lines:
        print(f"error: {line}", file=sys.stderr)
    raise typer.Exit(EXIT_ERROR)


def load_config_or_fail(path):
    """Load and validate a formation config, or print its problems and exit 1."""
    from formation.config import load_config
    from formation.errors import ConfigError

    try:
        return load_config(path)
    except ConfigError as error:
        fail(*error.lines)
