"""What an agent needs from the network, as a small interface.

`ZenohAgentBus` is the real one; `agent.testing.FakeAgentBus` stands in for it in
unit tests (DESIGN section 4, after dora's testing.py). Several agents of one
process (`swarm host`) share one zenoh session, each with its own bus.
"""

from __future__ import annotations

from typing import Callable, Optional, Protocol

from runtime.keys import Keys


class AgentBus(Protocol):
    def take_sense(self) -> Optional[bytes]:
        """The newest measurement payload that arrived since the last call, or None."""

    def publish_cmd(self, payload: bytes) -> None: ...

    def publish_status(self, payload: bytes) -> None: ...

    def on_tick(self, callback: Callable[[bytes], None]) -> None:
        """Call `callback(payload)` for every lockstep tick of the bridge."""

    def announce(self) -> None:
        """Declare the agent present (liveliness), once everything it listens to is declared."""

    def close(self) -> None:
        """Undeclare everything (the liveliness token last but one, before the session)."""


class ZenohAgentBus:
    """One agent's keys on a zenoh session.

    Measurements arrive in a ring channel of one slot: zenoh's own thread overwrites
    an unread older one, so the agent only ever reads the newest (no Python work per
    message it does not use). Publishers are express (no batching delay) and drop
    rather than block under congestion, except in lockstep mode, where a lost tick or
    command would stall the run and so they block.
    """

    def __init__(self, session, keys: Keys, agent_id: int, lockstep: bool = False):
        import zenoh

        self._session = session
        self.agent_id = agent_id
        self.publish_errors = 0
        congestion = zenoh.CongestionControl.BLOCK if lockstep else zenoh.CongestionControl.DROP
        self._sense = session.declare_subscriber(keys.sense(agent_id), zenoh.handlers.RingChannel(1))
        self._cmd = session.declare_publisher(
            keys.cmd(agent_id), express=True, congestion_control=congestion, priority=zenoh.Priority.REAL_TIME)
        self._status = session.declare_publisher(
            keys.status(agent_id), express=True, congestion_control=zenoh.CongestionControl.DROP)
        self._keys = keys
        self._tick_subscriber = None
        self._token = None
        self._zerror = zenoh.ZError

    def announce(self) -> None:
        """Declare the liveliness token: last, so that the bridge, once it sees the token,
        knows this agent's subscribers are already declared."""
        self._token = self._session.liveliness().declare_token(self._keys.alive(self.agent_id))

    def take_sense(self) -> Optional[bytes]:
        sample = self._sense.try_recv()
        return None if sample is None else sample.payload.to_bytes()

    def publish_cmd(self, payload: bytes) -> None:
        try:
            self._cmd.put(payload)
        except self._zerror:
            self.publish_errors += 1

    def publish_status(self, payload: bytes) -> None:
        try:
            self._status.put(payload)
        except self._zerror:
            self.publish_errors += 1

    def on_tick(self, callback: Callable[[bytes], None]) -> None:
        if self._tick_subscriber is not None:
            raise RuntimeError("on_tick: a tick callback is already registered")

        def deliver(sample) -> None:
            callback(sample.payload.to_bytes())

        # The callback runs on zenoh's receive thread, right after that thread has put
        # the tick's measurement into the ring (same link, same order): no thread hop.
        self._tick_subscriber = self._session.declare_subscriber(self._keys.clock, deliver)

    def close(self) -> None:
        for entity in (self._token, self._tick_subscriber, self._sense, self._cmd, self._status):
            if entity is None:
                continue
            try:
                entity.undeclare()
            except self._zerror:
                pass
        self._token = self._tick_subscriber = None
