"""The machine's load around each figure of `swarm bench`.

Every figure (a JSON object in the results) gets `load`: the load averages (1, 5
and 15 minutes) just before and just after it was measured and the number of CPUs,
and `loaded`: true when the 1-minute load, before or after, exceeded the CPUs.
Such a figure was taken on a machine busy with something else and says little.
"""

from __future__ import annotations

import os
from typing import Callable, Optional


def snapshot() -> list[float]:
    return [round(value, 2) for value in os.getloadavg()]


def load_record(before: list[float], after: list[float], cpus: Optional[int] = None) -> dict:
    """The `load` object of one figure and its `loaded` flag."""
    cpus = cpus or os.cpu_count() or 1
    return {
        "load": {"before": before, "after": after, "cpus": cpus},
        "loaded": max(before[0], after[0]) > cpus,
    }


def mark(
    results: dict, before: list[float], after: list[float], cpus: Optional[int] = None
) -> dict:
    """`results` with the load record in each of its figures (keys already there win)."""
    record = load_record(before, after, cpus)
    for value in results.values():
        if isinstance(value, dict):
            for key, item in record.items():
                value.setdefault(key, item)
    return results


def measured(run: Callable[[], dict]) -> dict:
    """Run one benchmark and mark its figures with the load around it."""
    before = snapshot()
    results = run()
    return mark(results, before, snapshot())


def load_max(record: dict) -> Optional[float]:
    """The higher 1-minute load of a figure's `load` record (None if it has none)."""
    load = record.get("load") if isinstance(record, dict) else None
    if not load:
        return None
    return max(load["before"][0], load["after"][0])
