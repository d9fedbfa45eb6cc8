"""What an agent needs from the network, as a small interface.

`ZenohAgentBus` is the real one; `agent.testing.FakeAgentBus` stands in for it in
unit tests (docs/design.md, "Testing seams"). Several agents of one
process (`swarm host`) share one zenoh session, each with its own bus.
"""

from __future__ import annotations

import threading
import time
from typing import Callable, Optional, Protocol

from swarm.runtime.keys import Keys
from swarm.runtime.messages import received
from swarm.runtime.thread_state import keep_thread_state

LOCKSTEP_SLOTS = 8  # measurements a lockstep agent holds between two ticks, the newest ones
POLLED_SLOTS = 4  # a polled bus: measurements zenoh holds between two polls, the newest ones


def answer_congestion(zenoh, lockstep: bool):
    """The congestion control of an agent's answers (commands, broadcasts): in lockstep,
    block, as the protocol asks (a lost answer would stall the run; `swarm conformance`
    checks it); on the wall clock, drop (a late command is worth less than the next)."""
    return zenoh.CongestionControl.BLOCK if lockstep else zenoh.CongestionControl.DROP


def final_status_put(zenoh) -> dict:
    """How an agent's final status is put (once a run, before its bus closes): blocking, not
    dropped under congestion, and express, so that it leaves at once. It can still arrive
    just after its liveliness token's undeclaration, which zenoh sends at control priority,
    ahead of queued data: the bridge waits a little for it (sim_bridge/bridge.py,
    `FINAL_AFTER_TOKEN`); a final status lost that way was seen in a `.ci/run` on a slow
    machine (tests/test_chaos.py)."""
    return {"congestion_control": zenoh.CongestionControl.BLOCK, "express": True}


class AgentBus(Protocol):
    def take_sense(self) -> Optional[bytes]:
        """The newest measurement payload that arrived since the last call, or None. A bus
        of another encoding (the ROS 2 face's) may hand a decoded `Sense` instead."""

    @property
    def sense_arrived_at(self) -> Optional[float]:
        """When (`time.monotonic()`) the payload `take_sense` last returned arrived."""

    def on_sense(self, notify: Callable[[], None]) -> None:
        """Call `notify()` (from any thread) whenever a measurement arrives (and now, if
        one is waiting)."""

    def publish_cmd(
        self, payload: bytes, u: Optional[tuple[float, float]] = None, more: bool = False
    ) -> None:
        """`payload`: the JSON Cmd; `u`: its command (ux, uy), for a bus that encodes it itself.
        `more`: other commands of the same pass follow at once (a host's, agent/batch.py); a
        bus may hold this one to send them together. One with `more` false goes at once,
        and takes what its session holds with it."""

    def publish_status(self, payload: bytes, final: bool = False) -> None:
        """`final`: the agent's last status, before its bus closes, put so as not to be
        lost (`final_status_put`)."""

    def on_tick(self, callback: Callable[[bytes], None]) -> None:
        """Call `callback(payload)` for every lockstep tick of the bridge (a decoded `Tick`,
        from a bus of another encoding)."""

    def announce(self) -> None:
        """Declare the agent present (liveliness), once everything it listens to is declared."""

    def close(self) -> None:
        """Undeclare everything (the liveliness token last but one, before the session)."""


class ZenohAgentBus:
    """One agent's keys on a zenoh session.

    Wall clock: measurements land in a slot of one; zenoh's receive thread stamps each
    with its arrival time, overwrites an unread older one (the agent only ever reads
    the newest) and calls the `on_sense` notifier, which ticks the agent on that same
    thread (agent/loop.py). A polled bus (a wall-clock host's) leaves them in zenoh's
    ring until the host's loop polls it, stamped with the poll's time.
    Lockstep: a ring channel of a few slots, drained when the tick comes. Publishers
    are express (no batching delay; `express=False` lets zenoh batch the commands of
    many agents sharing a session; `passes`: a host's pass batched but for its last
    command) and drop rather than block under congestion,
    except in lockstep mode, where a lost tick or command would stall the run and so
    they block.
    """

    def __init__(
        self,
        session,
        keys: Keys,
        agent_id: int,
        lockstep: bool = False,
        express: bool = True,
        sense_key=None,
        polled: bool = False,
        passes: bool = False,
    ):
        """`sense_key(agent_id)`: the key its measurements come on (peer mode: `keys.loc`).
        `polled` (wall clock, a host's agents): measurements wait in zenoh's own ring until
        the host's loop polls them (`poll`), so zenoh's receive thread runs no Python.
        `passes` (a host's agents, ticked in passes: agent/batch.py): commands put with
        `more` are batched, the others express, whatever `express` says."""
        import zenoh

        sense_at = (keys.sense if sense_key is None else sense_key)(agent_id)

        self._session = session
        self.agent_id = agent_id
        congestion = answer_congestion(zenoh, lockstep)
        self._slot: Optional[tuple[bytes, float]] = None
        self._slot_lock = threading.Lock()
        self._notify: Optional[Callable[[], None]] = None
        self.sense_arrived_at: Optional[float] = None
        self.overwritten = 0  # wall clock: unread measurements replaced by a newer one
        self.polled = polled and not lockstep
        if lockstep:
            # filled on zenoh's receive thread, in the order of the link (see `on_tick`); a few
            # slots, so that of two measurements arriving before one tick (a delayed one
            # overtaken), the agent still sees both and keeps the higher seq
            self._ring = session.declare_subscriber(
                sense_at, zenoh.handlers.RingChannel(LOCKSTEP_SLOTS)
            )
            self._sense = self._ring
        elif self.polled:
            # Each arrival's Python callback took the GIL on the receive thread, against the
            # host's loop thread in its pass: every one a hand-over both ways, about 25 µs
            # of CPU an agent tick (benchmarks/README.md, "The agent's CPU per tick").
            self._ring = None
            self._sense = session.declare_subscriber(
                sense_at, zenoh.handlers.RingChannel(POLLED_SLOTS)
            )
        else:
            # indirect=False: run on zenoh's receive thread (it stores, and the notifier
            # ticks) rather than on a Python thread zenoh-python would start for it.
            self._ring = None
            self._sense = session.declare_subscriber(
                sense_at, zenoh.handlers.Callback(self._arrived, indirect=False)
            )
        self._cmd = session.declare_publisher(
            keys.cmd(agent_id),
            express=express or passes,
            congestion_control=congestion,
            priority=zenoh.Priority.REAL_TIME,
        )
        # A host's pass puts its commands one after the other: all but the last batched, the
        # last express. An express message leaves at once, in the batch of the messages
        # queued before it at its priority (as the bridge's express tick takes its batched
        # measurements), so the pass goes out in one write and wakes the bridge once. Each
        # command express was a write each; each batched, the last waited on zenoh's
        # batching (benchmarks/README.md, "A host's pass in one write").
        self._cmd_more = self._cmd
        if passes:
            self._cmd_more = session.declare_publisher(
                keys.cmd(agent_id),
                express=False,
                congestion_control=congestion,
                priority=zenoh.Priority.REAL_TIME,
            )
        # A polled host ticks all its agents in the same passes. When their statuses all
        # came out together, once a second (before `Agent.status_due` spread them), as
        # express puts, one batch each, the tail of them found the send queue full and was
        # dropped, the same agents every time; batched, they fit.
        self._status = session.declare_publisher(
            keys.status(agent_id),
            express=not self.polled,
            congestion_control=zenoh.CongestionControl.DROP,
        )
        self._final_status = (keys.status(agent_id), final_status_put(zenoh))
        self._keys = keys
        self._tick_subscriber = None
        self._token = None
        self._zerror = zenoh.ZError

    def announce(self) -> None:
        """Declare the liveliness token: last, so that the bridge, once it sees the token,
        knows this agent's subscribers are already declared."""
        self._token = self._session.liveliness().declare_token(self._keys.alive(self.agent_id))

    def _arrived(self, sample) -> None:  # on zenoh's thread
        keep_thread_state()  # its Python state, from one measurement to the next
        item = (received(sample.payload), time.monotonic())
        with self._slot_lock:
            # counted, so that a recording can tell a measurement the network lost from one
            # that arrived while the agent was still busy (a loaded machine)
            self.overwritten += self._slot is not None
            self._slot = item
        notify = self._notify
        if notify is not None:
            notify()

    def poll(self, now: float) -> bool:
        """A polled bus: take what zenoh holds into the slot as arrived `now` (the poll's
        time, at most a poll period after the real arrival); whether anything came."""
        ring = self._sense
        sample = ring.try_recv()
        if sample is None:
            return False
        while True:  # the newest one is kept, the older ones counted as overwritten
            newer = ring.try_recv()
            if newer is None:
                break
            self.overwritten += 1
            sample = newer
        item = (received(sample.payload), now)
        with self._slot_lock:
            self.overwritten += self._slot is not None
            self._slot = item
        return True

    def on_sense(self, notify: Callable[[], None]) -> None:
        self._notify = notify
        if self._slot is not None:  # it came before anyone listened
            notify()

    def take_sense(self) -> Optional[bytes]:
        if self._ring is not None:
            sample = self._ring.try_recv()
            return None if sample is None else received(sample.payload)
        with self._slot_lock:
            item, self._slot = self._slot, None
        if item is None:
            return None
        payload, self.sense_arrived_at = item
        return payload

    def publish_cmd(self, payload: bytes, u=None, more: bool = False) -> None:
        try:
            (self._cmd_more if more else self._cmd).put(payload)
        except self._zerror:
            pass  # a put that fails is a lost message; the receiver already copes with loss

    def publish_status(self, payload: bytes, final: bool = False) -> None:
        try:
            if final:
                key, options = self._final_status
                self._session.put(key, payload, **options)
            else:
                self._status.put(payload)
        except self._zerror:
            pass  # a put that fails is a lost message; the receiver already copes with loss

    def on_tick(self, callback: Callable[[bytes], None]) -> None:
        if self._tick_subscriber is not None:
            raise RuntimeError("on_tick: a tick callback is already registered")

        def deliver(sample) -> None:
            callback(received(sample.payload))

        # The callback runs on a thread zenoh-python starts for this subscriber, after
        # zenoh's receive thread has put the tick's measurement into the ring (same link,
        # same order), so the tick finds its measurement (tests/test_runtime_network.py
        # compares two lockstep recordings byte for byte).
        self._tick_subscriber = self._session.declare_subscriber(self._keys.clock, deliver)

    def close(self) -> None:
        more = self._cmd_more if self._cmd_more is not self._cmd else None
        entities = (self._token, self._tick_subscriber, self._sense, self._cmd, more, self._status)
        for entity in entities:
            if entity is None:
                continue
            try:
                entity.undeclare()
            except (self._zerror, RuntimeError):
                # RuntimeError ("Already borrowed"): a tick callback still inside a put or a
                # take on it, past the wait of `TickFanout.close`; the session's close ends it
                pass
        self._token = self._tick_subscriber = None
