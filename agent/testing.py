"""A fake bus behind the same interface as `ZenohAgentBus`, for unit tests of the
agent logic without processes or a network (docs/design.md, "Testing seams").

    bus = FakeAgentBus()
    agent = Agent(formation, 3, bus)
    bus.deliver_sense(encode_sense(0, 0.0, {1: (1.0, 0.0), 2: (0.5, 0.8)}))
    agent.tick(agent.schedule.next_deadline)   # or agent.sensed(now): a tick on arrival
    bus.cmds[-1]          # the decoded Cmd it published
"""

from __future__ import annotations

from typing import Callable, Optional

from swarm.runtime.messages import DecodedCmd, Status, decode_cmd, decode_status


class FakeAgentBus:
    def __init__(self, polled: bool = False) -> None:
        """`polled`: measurements wait, as in zenoh's ring, until `poll` (agent/loop.py)."""
        self.polled = polled
        self._ring: list[bytes] = []
        self._newest: Optional[tuple[bytes, Optional[float]]] = None
        self._notify: Optional[Callable[[], None]] = None
        self.sense_arrived_at: Optional[float] = None
        self.overwritten = 0
        self.cmd_payloads: list[bytes] = []
        self.cmd_more: list[bool] = []  # each command's `more` (agent/batch.py's passes)
        self.status_payloads: list[bytes] = []
        self._tick: Optional[Callable[[bytes], None]] = None
        self.announced = False
        self.closed = False

    # what the network would do
    def deliver_sense(self, payload: bytes, at: Optional[float] = None) -> None:
        """A measurement arrives (at `at`; None: whenever the agent takes it); like the
        real bus's slot of one, it replaces an unread one (counted), and the notifier is called."""
        if self.polled:
            self._ring.append(payload)
            return
        self.overwritten += self._newest is not None
        self._newest = (payload, at)
        if self._notify is not None:
            self._notify()

    def deliver_tick(self, payload: bytes) -> None:
        if self._tick is None:
            raise RuntimeError("no tick callback registered (agent.bus.on_tick)")
        self._tick(payload)

    def poll(self, now: float) -> bool:
        ring, self._ring = self._ring, []
        if not ring:
            return False
        self.overwritten += len(ring) - 1 + (self._newest is not None)
        self._newest = (ring[-1], now)
        return True

    # the AgentBus interface
    def take_sense(self) -> Optional[bytes]:
        item, self._newest = self._newest, None
        if item is None:
            return None
        payload, self.sense_arrived_at = item
        return payload

    def on_sense(self, notify: Callable[[], None]) -> None:
        self._notify = notify
        if self._newest is not None:
            notify()

    def publish_cmd(self, payload: bytes, u=None, more: bool = False) -> None:
        self.cmd_payloads.append(payload)
        self.cmd_more.append(more)

    def publish_status(self, payload: bytes, final: bool = False) -> None:
        self.status_payloads.append(payload)

    def on_tick(self, callback: Callable[[bytes], None]) -> None:
        self._tick = callback

    def announce(self) -> None:
        self.announced = True

    def close(self) -> None:
        self.closed = True

    # decoded views for assertions
    @property
    def cmds(self) -> list[DecodedCmd]:
        return [decode_cmd(p) for p in self.cmd_payloads]

    @property
    def statuses(self) -> list[Status]:
        return [decode_status(p) for p in self.status_payloads]
