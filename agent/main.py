"""The `swarm agent` process: one agent on its own zenoh session (client of the bridge).

A thin shell: parse nothing (the CLI does), open the session, run the `Agent`, and
on SIGINT / SIGTERM publish a final status, undeclare, close the session and
return within a second.
"""

from __future__ import annotations

from typing import Callable, Optional

from formation.config import FormationConfig


def main(config: FormationConfig, agent_id: int, *, run: str, connect: Optional[list[str]] = None,
         lockstep: bool = False, connect_timeout: float = 30.0, misbehave: Optional[str] = None,
         identity=None, on_connected: Optional[Callable[[], None]] = None) -> None:
    """identity: a secured run's credentials file for this agent (runtime/secure.py).
    `on_connected()` is called once the session is open and the agent's keys are declared."""
    from agent.bus import ZenohAgentBus
    from agent.core import Agent
    from agent.loop import run_lockstep, run_wall
    from formation.graph import Formation
    from runtime.keys import Keys
    from runtime.session import open_with_retry, zenoh_config
    from runtime.signals import StopFlag, on_stop_signals

    formation = Formation(config)
    if agent_id not in formation.roles:
        raise ValueError(f"--id {agent_id}: formation {config.name!r} has agents 1..{formation.n}")
    keys = Keys(run)
    zconf = zenoh_config(config.transport, "agent", connect=connect)
    if identity is not None:
        from runtime.secure import secured_client

        zconf = secured_client(zconf, identity, list(connect or config.transport.connect))

    stop = StopFlag()
    restore_signals = on_stop_signals(stop.set)
    if misbehave:  # chaos tests only (agent/misbehave.py)
        from agent import misbehave as chaos

        chaos.prepare(misbehave)
    try:
        session = open_with_retry(zconf, connect_timeout, stop.is_set)
        if session is None:
            return
        try:
            early_token = None
            if misbehave:
                early_token = chaos.before_bus(misbehave, session, keys, agent_id)
            extra = []
            bus = ZenohAgentBus(session, keys, agent_id, lockstep=lockstep)
            agent = Agent(formation, agent_id, bus, lockstep=lockstep, start=None)  # ticks from its first measurement
            if misbehave:
                extra = chaos.adjust(misbehave, agent, session, keys, config)
            if on_connected is not None:
                on_connected()
            try:
                loop = lambda: (run_lockstep if lockstep else run_wall)([agent], stop)  # noqa: E731
                chaos.run(misbehave, loop, stop, bus.announce) if misbehave else loop()
            finally:
                agent.publish_status(final=True)
                bus.close()
                for entity in [*extra, early_token]:
                    if entity is not None:
                        entity.undeclare()
        finally:
            session.close()
    finally:
        restore_signals()
