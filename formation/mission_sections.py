"""Sections of issue 24's missions that a config may name before they are built.

A user who writes one gets one line saying so (exit 1), not an "unknown key" that reads
like a typo, and never a run that silently ignores it.
"""

from __future__ import annotations

NOT_YET = {
    "scenario": "timed events (fault windows, kills, gusts, sensor failures) are not built yet",
}


def not_yet_errors(data: dict) -> list[str]:
    return [f"{name}: not yet: {why}" for name, why in NOT_YET.items() if name in data]
