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
        from swarm.tools.bench.load import measured

        return measured(getattr(importlib.import_module(module), function))

    run.__doc__ = f"{module}.{function}"
    return run


BENCHMARKS: dict[str, Callable[[], dict]] = {
    "offline": _lazy("swarm.tools.bench.offline"),
    "mcap": _lazy("swarm.tools.bench.mcap"),
    "zenoh_rtt": _lazy("swarm.tools.bench.zenoh_floor"),
    "control_rtt": _lazy("swarm.tools.bench.runtime", "control_rtt"),
    "loop_lateness": _lazy("swarm.tools.bench.runtime", "loop_lateness"),
    "lockstep_rtf": _lazy("swarm.tools.bench.runtime", "lockstep_rtf"),
    "lockstep_peer_rtf": _lazy("swarm.tools.bench.runtime", "lockstep_peer_rtf"),
    "max_agents": _lazy("swarm.tools.bench.max_agents", "max_agents"),
    "max_hosted_agents": _lazy("swarm.tools.bench.max_agents", "max_hosted_agents"),
    "sweep_twin_speedup": _lazy("swarm.tools.bench.sweep_twin"),
    "sweep_runs_per_min": _lazy("swarm.tools.bench.sweep_pool"),
    "sweep_cluster_runs_per_min": _lazy("swarm.tools.bench.sweep_cluster"),
    "startup": _lazy("swarm.tools.bench.startup"),
    "bridge_rss_growth": _lazy("swarm.tools.bench.bridge_rss"),
    "ros2_codec": _lazy("swarm.tools.bench.ros2_codec"),
    "ros2_lockstep": _lazy("swarm.tools.bench.ros2_lockstep"),
}
