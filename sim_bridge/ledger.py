"""What the bridge counts per agent (`Ledger`), and the run's verdict assembled from it.

The verdict is the formation's (`formation.running_verdict.RunningVerdict`) plus the
run's facts: who was alive, what each agent's messages became, the mode's timing
figures (the drivers', sim_bridge/drivers.py) and the sensing stage's counts.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable, Mapping, Optional

from swarm.runtime.exit_codes import EXIT_NOT_CONVERGED, EXIT_OK
from swarm.runtime.messages import Status
from swarm.sim_bridge import realism


@dataclass
class Ledger:
    """The bridge's own counts for one agent."""

    cmd_received: int = 0
    cmd_malformed: int = 0
    cmd_dropped: int = 0  # lost by the fault seam
    cmd_delivered: int = 0  # handed to the plant
    cmd_discarded: int = 0  # delivered but older than the held one, or for a past lockstep tick
    sense_sent: int = 0
    sense_dropped: int = 0
    sense_delivered: int = 0
    status_malformed: int = 0
    joins: int = 0
    deaths: int = 0
    held_seq: int = -1
    status: Optional[Status] = None


def per_agent(ledgers: Mapping[int, Ledger], alive: Iterable[int], watchdog_zeroed) -> dict:
    """The verdict's `per_agent` table: agent id (a string) -> its row."""
    alive = set(alive)
    table = {}
    for agent, ledger in ledgers.items():
        status = ledger.status
        table[str(agent)] = {
            "alive": agent in alive,
            "overruns": None if status is None else status.overruns,
            "late_ticks": None if status is None else status.late_ticks,
            "max_lateness_us": None if status is None else status.max_lateness_us,
            "stale_ticks": None if status is None else status.stale_ticks,
            "sent": None if status is None else status.sent,
            "delivered": ledger.cmd_delivered,
            "dropped": ledger.cmd_dropped + ledger.cmd_discarded,  # kept: lost + superseded
            "lost": ledger.cmd_dropped,  # by the fault seam
            "superseded": ledger.cmd_discarded,  # a newer one was held, or its tick had passed
            "malformed": ledger.cmd_malformed
            + ledger.status_malformed
            + (0 if status is None else status.malformed),
            "sense_sent": ledger.sense_sent,
            "sense_delivered": ledger.sense_delivered,
            "sense_dropped": ledger.sense_dropped,
            "watchdog": int(watchdog_zeroed[agent - 1]),
            "joins": ledger.joins,
            "deaths": ledger.deaths,
        }
    return table


def assemble(bridge) -> dict:
    """The verdict of `bridge` (a `sim_bridge.bridge.Bridge`) as it stands."""
    verdict = bridge.running.result()
    alive = bridge.alive if bridge.alive_at_end is None else bridge.alive_at_end
    verdict.update(
        {
            "run": bridge.options.run,
            "mode": bridge.driver.mode,
            "seed": bridge.seed,
            "stopped_by": bridge.stopped_by,
            "agents": len(bridge.ids),
            "agents_alive": len(alive),
            "bridge_overruns": bridge.bridge_overruns,
            "foreign_messages": bridge.bus.foreign,  # on our keys, from ids not in the formation
            "per_agent": per_agent(bridge.ledger, alive, bridge.plant.watchdog_zeroed),
            "exit_status": EXIT_OK if verdict["converged"] else EXIT_NOT_CONVERGED,
            "realtime": bridge.driver.realtime(),  # None in lockstep: no real time to keep up with
        }
    )
    if bridge.peer is not None:  # peer mode: every link's delivery (docs/exchange.md)
        verdict["peer"] = bridge.peer.summary()
    elif bridge.sensing is not None:
        verdict.update(realism.sensing_verdict(bridge.sensing, verdict["per_agent"]))
    if isinstance(bridge.plant, realism.DynamicPlant):  # actuator limits: clipped steps
        verdict.update(bridge.plant.verdict_fields(verdict["per_agent"]))
    verdict.update(bridge.driver.timing())
    return verdict
