"""The command lines of `swarm bridge`, `agent`, `host`, `up`, `pool-bridge` and
`pool-agent`, read without typer.

`swarm up` starts a bridge and one process per agent, `swarm sweep --pool` a pool's
members; typer would cost each of them its import and a pydantic adapter per flag, on the
path to the plant's first step, only to read a handful of flags that `swarm up` or
`swarm sweep` itself wrote. A well-formed line is read by the flag table
(tools/flags/table.py, `parse`), from which the typer commands are built too, and handed to
tools/launch/run_verbs.py (tools/launch/pool_verbs.py for a pool's); anything else (--help,
an unknown, misspelt or repeated flag, a value that is not plainly a number, a missing
argument) returns None, and typer reads the line as always, with its messages.
tests/test_lean_cli.py checks that both read the same lines alike.
"""

from __future__ import annotations

from typing import Optional

from swarm.tools.flags.table import parse

# verb -> (module, function) where it is not run_verbs.<verb>
FUNCTIONS = {
    "pool-bridge": ("swarm.tools.launch.pool_verbs", "pool_bridge"),
    "pool-agent": ("swarm.tools.launch.pool_verbs", "pool_agent"),
}


def run_lean(verb: str, args: list[str]) -> Optional[int]:
    """Run `swarm <verb> <args>` without typer and return its exit status, or None when
    typer should read the line. A layer's error goes to the one reporter
    (tools.errors.one_line_errors, as under typer): one `error: ...` line each, and
    SystemExit(1)."""
    keywords = parse(verb, args)  # the flag table's reading (tools/flags/table.py)
    if keywords is None:
        return None
    import importlib

    from swarm.tools.errors import one_line_errors

    module, function = FUNCTIONS.get(verb, ("swarm.tools.launch.run_verbs", verb))
    with one_line_errors():
        return getattr(importlib.import_module(module), function)(**keywords)
