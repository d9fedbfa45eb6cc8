"""`swarm bench`: every benchmark by name.

BENCHMARKS maps a name (`swarm bench --only NAME`) to a function that measures and
returns a dict of JSON-ready results; `swarm bench --json` prints all of them merged
into one object, so each benchmark's keys must be its own (e.g.
`offline_agent_steps_per_s`). Entries import their module only when run, and
mark each figure with the machine's load around it (`tools.bench.load`).
"""

from __future__ import annotations

import importlib
from typing import Callable


def _lazy(module: str, function: str = "run") -> Callable[[], dict]:
    def run() -> dict:
        from tools.bench.load import measured

        return measured(getattr(importlib.import_module(module), function))

    run.__doc__ = f"{module}.{function}"
    return run


BENCHMARKS: dict[str, Callable[[], dict]] = {
    "offline": _lazy("tools.bench.offline"),
    "mcap": _lazy("tools.bench.mcap"),
    "zenoh_rtt": _lazy("tools.bench.zenoh_floor"),
    "control_rtt": _lazy("tools.bench.runtime", "control_rtt"),
    "loop_lateness": _lazy("tools.bench.runtime", "loop_lateness"),
    "lockstep_rtf": _lazy("tools.bench.runtime", "lockstep_rtf"),
    "max_agents": _lazy("tools.bench.max_agents", "max_agents"),
    "max_hosted_agents": _lazy("tools.bench.max_agents", "max_hosted_agents"),
    "sweep_twin_speedup": _lazy("tools.bench.sweep_twin"),
    "sweep_runs_per_min": _lazy("tools.bench.sweep_pool"),
    "startup": _lazy("tools.bench.startup"),
    "bridge_rss_growth": _lazy("tools.bench.bridge_rss"),
}
