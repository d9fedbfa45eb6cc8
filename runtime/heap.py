"""Keeping Python's full collections short in a process that must keep a rate.

A bridge at a few hundred agents ran a full (generation 2) collection every 2-3 s, and
each took 10-18 ms, growing with N: mostly scanning what the process built before its
first plant step (modules, the formation, every agent's ledger, publisher and key) and
never frees. At 50 Hz that is a whole control tick whose commands all wait two or three
plant steps more: 2 such ticks in 200 are 1 % of the commands, the control p99 of
`max_hosted_agents_50hz` on its own (benchmarks/README.md, "Hosts that keep the rate").
`frozen_heap` moves everything alive at its start out of the collector's sight
(`gc.freeze`), so a full collection scans only what the run itself built.
"""

from __future__ import annotations

import gc
from contextlib import contextmanager
from typing import Iterator


@contextmanager
def frozen_heap() -> Iterator[None]:
    """Collect once, then freeze what survived until the block ends (then unfreeze it, so
    that a process running several blocks, a test or a warm pool, frees it again)."""
    gc.collect()
    gc.freeze()
    try:
        yield
    finally:
        gc.unfreeze()


@contextmanager
def uncollected_then_frozen() -> Iterator[None]:
    """No collection inside the block, then what the process holds frozen (`gc.freeze`),
    for good: a warm pool's import of its members' modules (tools/sweep/warm_pool.py), as
    each forked member freezes it too. The imports
    allocate enough to set off a full collection of everything the sweep had built,
    16 ms on the path to the first run, for nothing: modules are not garbage
    (benchmarks/README.md, "A sweep's end and a warm pool's start"). Called before any
    thread starts (`prestart`)."""
    enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        gc.freeze()
        if enabled:
            gc.enable()
