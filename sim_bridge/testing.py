"""A fake bus behind the same interface as `ZenohBridgeBus`, for unit tests of the bridge's
logic and its CPU benchmark without processes or a network (as `agent/testing.py` is for
the agent; docs/design.md, "Testing seams").

    clock = FakeClock()
    bus = FakeBridgeBus(formation.ids, clock)
    bridge = Bridge(formation, bus, BridgeOptions(lockstep=True), clock=clock)
    bus.join(1); bus.join(2); bus.join(3)        # liveliness tokens appear
    bus.on_tick = lambda payload: bus.send_cmd(3, encode_cmd(...))   # a scripted answer
    bridge.run()

Messages reach the bridge the way `ZenohBridgeBus` hands them on: by the sender's key,
so one from an id outside the formation is counted `foreign` and dropped
(`sim_bridge.bridge_bus.Senders`, shared with the real bus). `wait_cmds` hands out the next
commands, or, with none waiting, lets `timeout` pass on the fake clock: a lockstep
bridge on a `FakeClock` declares a silent agent dead without any real waiting.
"""

from __future__ import annotations

from typing import Callable, Iterable, Optional

from swarm.runtime.keys import Keys
from swarm.runtime.messages import DecodedSense, State, decode_sense, decode_tick
from swarm.sim_bridge.bridge_bus import Senders


class FakeClock:
    """A wall clock that moves only when told to (`advance`), or while the fake bus waits."""

    def __init__(self, start: float = 0.0) -> None:
        self.now = start

    def __call__(self) -> float:
        return self.now

    def advance(self, seconds: float) -> None:
        self.now += seconds


class FakeBridgeBus:
    takes_numbers = False

    def __init__(
        self,
        agents: Optional[Iterable[int]] = None,
        clock: Optional[FakeClock] = None,
        run: str = "fake",
        keep: bool = True,
    ) -> None:
        """`agents`: the formation's ids (None: anyone is one of them). `keep`: keep what
        the bridge publishes, for assertions; False for long runs (a soak, a benchmark)."""
        self.keys = Keys(run)
        self.keep = keep
        self._senders = None if agents is None else Senders(self.keys, agents)
        self.clock = clock
        self.pending: list[tuple[int, bytes]] = []  # commands waiting to be taken
        self.statuses_waiting: list[tuple[int, bytes]] = []
        self.liveliness_waiting: list[tuple[int, bool]] = []
        self.sense_payloads: list[tuple[int, bytes]] = []  # what the bridge published
        self.tick_payloads: list[bytes] = []
        self.state_payloads: list[bytes] = []
        self.on_sense: Optional[Callable[[int, bytes], None]] = None  # called as it is published
        self.on_tick: Optional[Callable[[bytes], None]] = None
        # peer mode (sim_bridge/peer_channel.py): broadcasts in, copies out on `heard`
        self.broadcasts_waiting: list[tuple[int, bytes]] = []
        self.heard_payloads: list[tuple[int, bytes]] = []
        self.on_heard: Optional[Callable[[int, bytes], None]] = None
        self.closed = False

    # ---- what the network would do -------------------------------------------------------

    def send_cmd(self, agent, payload: bytes) -> None:
        """A command arrives from `agent` (an id; anything else is foreign, as on the wire)."""
        sender = self._sender(self.keys.cmd(agent), agent)
        if sender is not None:
            self.pending.append((sender, payload))

    def send_broadcast(self, agent, payload: bytes) -> None:
        """Peer mode: a broadcast arrives from `agent` on its `peer` key."""
        sender = self._sender(self.keys.peer(agent), agent)
        if sender is not None:
            self.broadcasts_waiting.append((sender, payload))

    def send_status(self, agent, payload: bytes) -> None:
        sender = self._sender(self.keys.status(agent), agent)
        if sender is not None:
            self.statuses_waiting.append((sender, payload))

    def join(self, agent) -> None:
        """`agent`'s liveliness token appears (it started, or came back)."""
        sender = self._sender(self.keys.alive(agent), agent)
        if sender is not None:
            self.liveliness_waiting.append((sender, True))

    def leave(self, agent) -> None:
        """`agent`'s liveliness token goes (it exited or died)."""
        sender = self._sender(self.keys.alive(agent), agent)
        if sender is not None:
            self.liveliness_waiting.append((sender, False))

    def _sender(self, key: str, agent) -> Optional[int]:
        return agent if self._senders is None else self._senders.of(key)

    @property
    def foreign(self) -> int:
        return 0 if self._senders is None else self._senders.foreign

    # ---- the BridgeBus interface ---------------------------------------------------------

    def publish_sense(self, agent: int, payload: bytes, numbers=None) -> None:
        if self.keep:
            self.sense_payloads.append((agent, payload))
        if self.on_sense is not None:
            self.on_sense(agent, payload)

    def publish_tick(self, payload: bytes, numbers=None) -> None:
        if self.keep:
            self.tick_payloads.append(payload)
        if self.on_tick is not None:
            self.on_tick(payload)

    def publish_state(self, payload: bytes, numbers=None) -> None:
        if self.keep:
            self.state_payloads.append(payload)

    def publish_heard(self, agent: int, payload: bytes) -> None:
        if self.keep:
            self.heard_payloads.append((agent, payload))
        if self.on_heard is not None:
            self.on_heard(agent, payload)

    def take_broadcasts(self) -> list[tuple[int, bytes]]:
        out, self.broadcasts_waiting = self.broadcasts_waiting, []
        return out

    def take_cmds(self) -> list[tuple[int, bytes]]:
        out, self.pending = self.pending, []
        return out

    def wait_cmds(self, count: int, timeout: float) -> list[tuple[int, bytes]]:
        if self.pending:
            out, self.pending = self.pending[:count], self.pending[count:]
            return out
        if self.clock is not None:
            self.clock.advance(timeout)
        return []

    def take_statuses(self) -> list[tuple[int, bytes]]:
        out, self.statuses_waiting = self.statuses_waiting, []
        return out

    def take_liveliness(self) -> list[tuple[int, bool]]:
        out, self.liveliness_waiting = self.liveliness_waiting, []
        return out

    def close(self) -> None:
        self.closed = True

    # ---- decoded views for assertions ----------------------------------------------------

    def senses(self, agent: int) -> list[DecodedSense]:
        return [decode_sense(p) for a, p in self.sense_payloads if a == agent]

    @property
    def ticks(self) -> list[int]:
        return [decode_tick(p).tick for p in self.tick_payloads]

    @property
    def states(self) -> list[State]:
        return [State.model_validate_json(p) for p in self.state_payloads]
