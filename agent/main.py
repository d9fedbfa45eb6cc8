"""The `swarm agent` process: one agent on its own zenoh session (client of the bridge).

A host of one id (agent/driver.py): on SIGINT / SIGTERM it publishes a final status,
undeclares, closes the session and returns within a second.
"""

from __future__ import annotations

from typing import Callable, Optional

from swarm.runtime.run_config import RunConfig


def main(
    config: RunConfig,
    agent_id: int,
    *,
    run: str,
    connect: Optional[list[str]] = None,
    lockstep: bool = False,
    connect_timeout: float = 30.0,
    misbehave: Optional[str] = None,
    identity=None,
    on_connected: Optional[Callable[[], None]] = None,
    ros2: bool = False,
) -> None:
    """identity: a secured run's credentials file for this agent (runtime/secure.py).
    `on_connected()` is called once the session is open and the agent's keys are declared.
    `ros2`: speak the ROS 2 face (agent/ros2_bus.py, docs/ros2.md)."""
    from swarm.agent import driver
    from swarm.formation.graph import Formation

    formation = Formation(config)
    if agent_id not in formation.roles:
        raise ValueError(f"--id {agent_id}: formation {config.name!r} has agents 1..{formation.n}")
    driver.main(
        config,
        [agent_id],
        run=run,
        connect=connect,
        lockstep=lockstep,
        connect_timeout=connect_timeout,
        misbehave=misbehave,
        identity=identity,
        on_connected=on_connected,
        option="--id",
        ros2=ros2,
    )
