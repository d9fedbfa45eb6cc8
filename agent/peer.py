"""An agent in peer mode (`exchange: peer`, docs/exchange.md): it hears its own
localisation from the bridge, broadcasts its estimate, and builds its parents' relative
positions from their broadcasts in its own estimated frame.

`PeerAgent` is an `agent.core.Agent` whose measurement is its own fix (`loc`, held by
the same newest-seq and staleness rules as a sense message) and whose law reads a
`formation.exchange.NeighbourTable` of its parents' broadcasts, each neighbour judged
stale on its own. Every tick, once it has a fix, it broadcasts `{id, seq, t, p}` (seq its
tick, t its fix's plant time) before it commands. It commands zero while its fix or any
parent's broadcast is stale or missing (counted in `stale_ticks`). Broadcasts from agents
that are not its parents, malformed ones and older seqs are dropped and counted.

`PeerAgentBus` is the zenoh bus with the peer keys: `loc` in place of `sense`, its
broadcast on `peer`, what the channel delivers to it on `heard` (a ring of
`HEARD_SLOTS`, drained every tick).
"""

from __future__ import annotations

import math
from typing import Optional

from swarm.agent.agent_bus import ZenohAgentBus
from swarm.agent.core import Agent
from swarm.formation.exchange import Heard, NeighbourTable, relative_in_frame
from swarm.runtime.messages import DecodeError, EncodeError, encode_cmd
from swarm.runtime.peer_messages import decode_loc, decode_peer, encode_peer

HEARD_SLOTS = 64  # broadcasts an agent holds between two ticks, the newest ones


class PeerAgent(Agent):
    def __init__(self, formation, agent_id: int, bus, **kwargs):
        super().__init__(formation, agent_id, bus, **kwargs)
        self.table = NeighbourTable(self.parents, self.stale_after)
        self.broadcasts = 0
        # lockstep: a broadcast answers its sender's tick, so it is for the ticks after it;
        # one that came early (straight from a faster sender, peer_carriage: direct) waits
        self.later: list = []

    def offer(self, payload: bytes, seen_at: float, now_plant: Optional[float] = None) -> bool:
        """Consider one localisation payload (the rule of `Agent.offer`)."""
        try:
            fix = decode_loc(payload)
        except DecodeError:
            self.malformed += 1
            return False
        held = self.sense
        if held is not None and fix.seq <= held.seq and not self._stale(seen_at, now_plant):
            self.ignored_old += 1
            return False
        self.sense = fix
        self.seen_at = seen_at
        self.received += 1
        return True

    def _hear(self, now: float, tick: Optional[int]) -> None:
        """Offer the broadcasts heard since the last tick; in lockstep (`tick` given) only
        those sent at an earlier tick, the others wait for theirs."""
        pending, self.later = self.later, []
        take = self.bus.take_heard
        for _ in range(HEARD_SLOTS):
            payload = take()
            if payload is None:
                break
            try:
                message = decode_peer(payload)
            except DecodeError:
                self.malformed += 1
                continue
            pending.append((message.id, Heard(message.seq, message.t, message.p[0], message.p[1])))
        for sender, heard in pending:
            if tick is not None and heard.seq >= tick:
                self.later.append((sender, heard))
            else:
                self.table.offer(sender, heard, now)

    def _act(self, seq: int, t: float, age: float, batch=None) -> None:
        # never in a host's batch (`agent.batch.batchable`): its law needs its broadcasts
        fix = self.sense
        # the plant time now: the tick's own in lockstep; else the fix's time plus its age
        now = t if self.lockstep else (math.inf if fix is None else fix.t + age)
        self._hear(now, seq if self.lockstep else None)
        self.ticks += 1
        self.last_t = t
        ux = uy = 0.0
        if fix is None:
            self.waiting_ticks += 1
        else:
            x, y = fix.p
            self._broadcast(seq, fix.t, x, y)
            parents = None if self._too_old(age) else self.table.fresh(now)
            if parents is None:
                self.stale_ticks += 1
            else:
                rel = {
                    parent: relative_in_frame(x, y, fix.heading, heard.x, heard.y)
                    for parent, heard in zip(self.parents, parents)
                }
                ux, uy = self.law(rel)
        sense_seq = None if fix is None else fix.seq
        try:
            message = encode_cmd(seq, t, ux, uy, sense_seq)
        except EncodeError:  # a blown-up estimate: command zero rather than garbage
            ux = uy = 0.0
            message = encode_cmd(seq, t, 0.0, 0.0, sense_seq)
        self.bus.publish_cmd(message, (ux, uy))
        self.sent += 1
        if self.status_due():
            self.publish_status()

    def _broadcast(self, seq: int, t: float, x: float, y: float) -> None:
        try:
            payload = encode_peer(self.id, seq, t, x, y)
        except EncodeError:
            return
        self.bus.publish_peer(payload, (seq, t, x, y))  # the numbers: the ROS 2 face's CDR
        self.broadcasts += 1


class PeerAgentBus(ZenohAgentBus):
    def __init__(
        self,
        session,
        keys,
        agent_id: int,
        lockstep: bool = False,
        express: bool = True,
        direct_from: Optional[tuple[int, ...]] = None,
    ):
        """`direct_from`: peer_carriage: direct, the parents whose own `peer` keys it
        subscribes to (nothing between); None: the simulated channel's `heard`."""
        import zenoh

        super().__init__(
            session, keys, agent_id, lockstep=lockstep, express=express, sense_key=keys.loc
        )
        from swarm.agent.agent_bus import answer_congestion

        congestion = answer_congestion(zenoh, lockstep)
        # the same express, priority and congestion as the command, published just before
        # it: the bridge has an agent's broadcast once it has the command that follows
        self._peer = session.declare_publisher(
            keys.peer(agent_id),
            express=express,
            congestion_control=congestion,
            priority=zenoh.Priority.REAL_TIME,
        )
        # filled on zenoh's receive thread, before the tick that follows on the same link
        sources = [keys.heard(agent_id)] if direct_from is None else map(keys.peer, direct_from)
        self._rings = [
            session.declare_subscriber(key, zenoh.handlers.RingChannel(HEARD_SLOTS))
            for key in sources
        ]

    def publish_peer(self, payload: bytes, numbers=None) -> None:
        try:
            self._peer.put(payload)
        except self._zerror:
            pass  # a lost broadcast; receivers judge each neighbour's staleness

    def take_heard(self) -> Optional[bytes]:
        for ring in self._rings:  # each sender's order is kept; across senders none is needed
            sample = ring.try_recv()
            if sample is not None:
                return sample.payload.to_bytes()
        return None

    def close(self) -> None:
        for entity in (*self._rings, self._peer):
            try:
                entity.undeclare()
            except self._zerror:
                pass
        super().close()
