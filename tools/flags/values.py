"""The values of the options several verbs share (tools/cli/options.py): checked, and applied to
the config. Without typer, so that a process reading its flags without it
(tools/launch/lean_entry.py) checks them the same way."""

from __future__ import annotations

from typing import Optional

from swarm.tools.errors import fail


def check_tolerance(value: Optional[float]) -> Optional[float]:
    """--tolerance as given (None: the default), or one error line."""
    if value is not None and not (0.0 < value < float("inf")):
        fail(f"--tolerance: must be a relative edge error > 0, got {value}")
    return value


def check_live_port(port: Optional[int]) -> None:
    if port is not None and not 0 <= port <= 65535:
        fail(f"--live: a port is 0..65535, got {port}")
