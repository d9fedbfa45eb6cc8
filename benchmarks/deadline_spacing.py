"""How often a wall-clock agent's deadline ticks come closer than a quarter period.

    python benchmarks/deadline_spacing.py [--seconds 20]

One agent (`run_wall`, the real clock and loop, a fake bus) gets one measurement, then
none: it ticks its stale zeros on absolute deadlines at 50 Hz. A deadline tick that starts
late by more than three quarters of a period (its thread got its turn late on a loaded
machine) had the next deadline less than a quarter period after it: two ticks closer than
docs/protocol.md allows, what the kit's `throttle` judgement names. Prints one JSON line:
the commands, the pairs closer than a quarter period on the agent's clock (`t`), the
closest gap and the overruns. Run it beside CPU burners to see the load's effect.
"""

from __future__ import annotations

import argparse
import json
import threading
import time
from pathlib import Path

import swarm.agent.core
from swarm.agent.core import Agent
from swarm.agent.loop import run_wall
from swarm.agent.testing import FakeAgentBus
from swarm.formation.config import load_config
from swarm.formation.graph import Formation
from swarm.runtime.messages import encode_sense

CONFIG = Path(__file__).resolve().parent.parent / "configs" / "paper-fig1.yaml"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0)
    seconds = parser.parse_args().seconds
    bus = FakeAgentBus()
    agent = Agent(Formation(load_config(CONFIG)), 2, bus, start=None)
    stop = threading.Event()

    def measure_once() -> None:
        time.sleep(0.05)
        bus.deliver_sense(encode_sense(0, 0.0, {1: (2.0, 0.0)}), at=time.monotonic())

    threading.Thread(target=measure_once).start()
    threading.Timer(seconds, stop.set).start()
    run_wall([agent], stop)
    quarter = agent.schedule.period / 4
    stamps = [cmd.t for cmd in bus.cmds]
    gaps = [after - before for before, after in zip(stamps, stamps[1:])]
    close = [gap for gap in gaps if gap < quarter - 1e-6]
    print(
        json.dumps(
            {
                "agent_code": swarm.agent.core.__file__,
                "cmds": len(stamps),
                "closer_than_a_quarter": len(close),
                "closest_ms": round(1e3 * min(gaps), 2),
                "overruns": agent.schedule.stats.overruns,
            }
        )
    )


if __name__ == "__main__":
    main()
