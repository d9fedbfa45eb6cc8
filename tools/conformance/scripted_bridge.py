"""The scripted bridge: a zenoh peer on a loopback port that plays the bridge's side of
docs/protocol.md for one agent, under the kit's control, and records what comes back.
`ScriptedBridge` is the core (the session, what came back and the waits on it) with the
JSON encoding; tools/conformance/ros2_bridge.py is the same core with the ROS 2 face's.

Everything the agent sends is stamped on arrival (zenoh's receive thread, no Python
thread in between) and queued; the kit reads it with `next_cmd` / `cmds_since`.
"""

from __future__ import annotations

import json
import queue
import socket
import threading
import time
from dataclasses import dataclass
from typing import Optional

from swarm.runtime.keys import Keys


def free_loopback_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class Received:
    at: float  # time.monotonic() on arrival
    payload: bytes
    blocks: bool = True  # published with congestion control block (the sample says so)
    twist: Optional[object] = None  # the ROS 2 face, wall clock: a ros2_wall.TwistSample


@dataclass
class LivelinessChange:
    at: float
    alive: bool
    subscribed: bool  # did the agent's subscriptions (sense, and clock in lockstep) match then


@dataclass(frozen=True)
class PeerSetup:
    """Peer mode (docs/protocol.md#peer-mode): the kit's localisation goes on `loc`, and
    the broadcasts it scripts come on the agent's `heard` (the simulated channel) or, with
    `direct`, on each sender's own `peer` key (`senders`: every id the kit may speak for)."""

    direct: bool
    parents: tuple[int, ...]
    senders: tuple[int, ...]


class ScriptedBridge:
    def __init__(
        self, run: str, agent: int, endpoint: str, lockstep: bool, peer: Optional[PeerSetup] = None
    ):
        self.keys = Keys(run)
        self.agent = agent
        self.endpoint = endpoint
        self.lockstep = lockstep
        self.peer = peer
        self.broadcasts: queue.SimpleQueue[Received] = queue.SimpleQueue()  # its `peer` key
        self.cmds: queue.SimpleQueue[Received] = queue.SimpleQueue()
        self.statuses: list[Received] = []
        self.liveliness: list[LivelinessChange] = []
        self._lock = threading.Lock()
        self._changed = threading.Condition(self._lock)
        self._session = None
        self._entities: list = []

    # ---- the session ------------------------------------------------------------------------

    def open(self) -> None:
        import zenoh

        config = zenoh.Config()
        config.insert_json5("mode", '"peer"')
        config.insert_json5("listen/endpoints", json.dumps([self.endpoint]))
        config.insert_json5("scouting/multicast/enabled", "false")
        session = zenoh.open(config)
        self._declare(session, zenoh)
        self._session = session

    def _declare(self, session, zenoh) -> None:
        """This encoding's publishers, subscribers and token (the JSON protocol's here)."""
        self._block = zenoh.CongestionControl.BLOCK
        keys, agent = self.keys, self.agent
        # every check counts on each scripted message arriving: zenoh's default (drop when
        # its queue is full) would lose one on a loaded machine and fail a conformant agent
        block = dict(express=True, congestion_control=zenoh.CongestionControl.BLOCK)
        peer = self.peer
        own = keys.sense(agent) if peer is None else keys.loc(agent)
        self._sense = session.declare_publisher(own, **block)
        self._clock = session.declare_publisher(keys.clock, **block)
        self._state = session.declare_publisher(keys.state, **block)
        callback = lambda fn: zenoh.handlers.Callback(fn, indirect=False)  # noqa: E731
        # sender -> the publisher its scripted broadcasts go out on (one `heard` for all
        # in the simulated channel; each sender's own key with nothing between)
        self._heard: dict[int, object] = {}
        if peer is not None:
            if peer.direct:
                for sender in peer.senders:
                    self._heard[sender] = session.declare_publisher(keys.peer(sender), **block)
            else:
                heard = session.declare_publisher(keys.heard(agent), **block)
                self._heard = {sender: heard for sender in peer.senders}
            self._entities.append(
                session.declare_subscriber(keys.peer(agent), callback(self._on_broadcast))
            )
        self._entities += [
            *{id(p): p for p in self._heard.values()}.values(),
            self._sense,
            self._clock,
            self._state,
            # only the agent's keys: a subscriber of ours matching sense or clock would make
            # them look subscribed by the agent (`matching_status` counts local subscribers)
            session.declare_subscriber(keys.cmd(agent), callback(self._on_sample)),
            session.declare_subscriber(keys.status(agent), callback(self._on_sample)),
            session.liveliness().declare_subscriber(
                keys.alive(agent), callback(self._on_token), history=True
            ),
        ]
        self._entities.insert(0, session.liveliness().declare_token(keys.alive("bridge")))

    def close(self) -> None:
        session, self._session = self._session, None
        if session is None:
            return
        try:
            for entity in self._entities:  # a token or node first: the agent sees us go
                entity.undeclare()
        except Exception:  # noqa: BLE001 - a closing session may refuse; close it anyway
            pass
        session.close()

    # ---- zenoh's receive thread ---------------------------------------------------------------

    def _on_sample(self, sample) -> None:
        key = str(sample.key_expr)
        # the publisher's congestion control travels with the sample (zenoh's QoS header)
        blocks = sample.congestion_control == self._block
        item = Received(time.monotonic(), sample.payload.to_bytes(), blocks)
        if key == self.keys.cmd(self.agent):
            self.cmds.put(item)
        else:
            with self._changed:
                self.statuses.append(item)
                self._changed.notify_all()

    def _on_broadcast(self, sample) -> None:
        self.broadcasts.put(Received(time.monotonic(), sample.payload.to_bytes()))

    def _on_token(self, sample) -> None:
        import zenoh

        self._liveliness_changed(sample.kind == zenoh.SampleKind.PUT, self._sense, self._clock)

    def _liveliness_changed(self, alive: bool, sense_publisher, clock_publisher) -> None:
        # On the receive thread, while the token's declaration is handled: the agent's
        # subscriptions count only if they were declared before it.
        subscribed = (
            bool(sense_publisher.matching_status.matching)
            and (not self.lockstep or bool(clock_publisher.matching_status.matching))
            and all(self._heard[p].matching_status.matching for p in self._hears_from())
        )
        with self._changed:
            self.liveliness.append(LivelinessChange(time.monotonic(), alive, subscribed))
            self._changed.notify_all()

    def _hears_from(self) -> tuple[int, ...]:
        """The senders whose broadcasts the agent must have subscribed to before its token."""
        if self.peer is None:
            return ()
        # (one `heard` carries every parent's: its matching says it for all)
        return self.peer.parents if self.peer.direct else self.peer.parents[:1]

    # ---- the kit's side -----------------------------------------------------------------------

    def wait_token(
        self, alive: bool, timeout: float, after: float = -1.0
    ) -> Optional[LivelinessChange]:
        """The first liveliness change to `alive` seen after `after` (monotonic), or None."""
        deadline = time.monotonic() + timeout
        with self._changed:
            while True:
                for change in self.liveliness:
                    if change.alive == alive and change.at > after:
                        return change
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return None
                self._changed.wait(remaining)

    def wait_status(self, predicate, timeout: float) -> Optional[Received]:
        deadline = time.monotonic() + timeout
        seen = 0
        with self._changed:
            while True:
                for item in self.statuses[seen:]:
                    if predicate(item):
                        return item
                seen = len(self.statuses)
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return None
                self._changed.wait(remaining)

    def sense(self, payload: bytes) -> None:
        self._sense.put(payload)

    def heard(self, sender: int, payload: bytes) -> None:
        """Peer mode: a broadcast of `sender`, as the channel (or the sender) delivers it."""
        self._heard[sender].put(payload)

    def drain_broadcasts(self) -> list[Received]:
        out = []
        while True:
            try:
                out.append(self.broadcasts.get_nowait())
            except queue.Empty:
                return out

    def tick(self, payload: bytes) -> None:
        self._clock.put(payload)

    def state(self, payload: bytes) -> None:
        self._state.put(payload)

    def drain_cmds(self) -> list[Received]:
        out = []
        while True:
            try:
                out.append(self.cmds.get_nowait())
            except queue.Empty:
                return out

    def next_cmd(self, timeout: float) -> Optional[Received]:
        try:
            return self.cmds.get(timeout=max(0.0, timeout))
        except queue.Empty:
            return None
