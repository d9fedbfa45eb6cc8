"""One agent's bus in peer mode on the ROS 2 face (`--ros2` with `exchange: peer`,
docs/ros2.md, "Peer mode"): the ROS 2 bus of agent/ros2_bus.py with the topics of
agent/peer.py's `PeerAgentBus`.

The agent (agent/peer.py's `PeerAgent`, unchanged) subscribes to its own fix
(`swarm_interfaces/msg/Localisation` on `/<ns>/agent_<id>/loc`), broadcasts its estimate
(`swarm_interfaces/msg/PeerState` on `/<ns>/agent_<id>/peer`) and hears its parents'
broadcasts: from the bridge's channel on its own `/<ns>/agent_<id>/heard`, or with
`peer_carriage: direct` straight from each parent's `peer` topic. This bus hands the agent
each fix and each broadcast as the JSON message of the same numbers (checked as the JSON
encoders check them; a payload that is not CDR of its type reaches the agent as an empty
message, which it counts malformed), and puts the agent's broadcast out as CDR of its
numbers (no JSON parsed).
"""

from __future__ import annotations

from typing import Optional

from swarm.agent.peer import HEARD_SLOTS
from swarm.agent.ros2_bus import Ros2AgentBus
from swarm.runtime import cdr
from swarm.runtime.messages import DecodeError, EncodeError
from swarm.runtime.peer_messages import encode_loc, encode_peer
from swarm.runtime.ros2_types import LOCALISATION, PEER_STATE


def loc_of(payload: bytes) -> bytes:
    """A Localisation payload as the JSON `loc` of the same numbers; b"" if it is none."""
    try:
        return encode_loc(*cdr.decode_localisation(payload))
    except (DecodeError, EncodeError):
        return b""


def peer_of(payload: bytes) -> bytes:
    """A PeerState payload as the JSON `peer` of the same numbers; b"" if it is none."""
    try:
        return encode_peer(*cdr.decode_peer_state(payload))
    except (DecodeError, EncodeError):
        return b""


class Ros2PeerAgentBus(Ros2AgentBus):
    SENSE_LEAF, SENSE_TYPE = "loc", LOCALISATION
    _sense_of = staticmethod(loc_of)

    def __init__(
        self,
        session,
        keys,
        names,
        agent_id: int,
        lockstep: bool = False,
        express: bool = True,
        counter=None,
        direct_from: Optional[tuple[int, ...]] = None,
        tokens_first: bool = False,
    ):
        """`direct_from`: peer_carriage: direct, the parents whose `peer` topics it
        subscribes to; None: the bridge's channel, on its own `heard`."""
        import zenoh

        super().__init__(
            session, keys, names, agent_id, lockstep=lockstep, express=express, counter=counter,
            tokens_first=tokens_first,
        )  # fmt: skip
        from swarm.agent.agent_bus import answer_congestion

        congestion = answer_congestion(zenoh, lockstep)
        # as the command, and published just before it (agent/peer.py's PeerAgentBus)
        self._peer = self.node.publisher(
            names.peer(agent_id),
            PEER_STATE,
            express=express,
            congestion_control=congestion,
            priority=zenoh.Priority.REAL_TIME,
        )
        self._heard_topics = (
            [names.heard(agent_id)] if direct_from is None else [names.peer(p) for p in direct_from]
        )
        self._rings = [
            session.declare_subscriber(
                names.key(topic, PEER_STATE), zenoh.handlers.RingChannel(HEARD_SLOTS)
            )
            for topic in self._heard_topics
        ]

    def _announce_more(self) -> None:
        for topic in self._heard_topics:  # before `loc`'s, by which the bridge starts
            self.node.subscription_token(topic, PEER_STATE)

    def publish_peer(self, payload: bytes, numbers) -> None:
        seq, t, x, y = numbers  # of our own agent's broadcast, known good (agent/peer.py)
        self._peer.put(cdr.encode_peer_state(self.agent_id, seq, t, x, y))

    def take_heard(self) -> Optional[bytes]:
        for ring in self._rings:  # each sender's order is kept; across senders none is needed
            sample = ring.try_recv()
            if sample is not None:
                return peer_of(sample.payload.to_bytes())
        return None

    def close(self) -> None:
        super().close()  # the tokens first
        for entity in (*self._rings, self._peer):
            try:
                entity.undeclare()
            except self._zerror:
                pass
