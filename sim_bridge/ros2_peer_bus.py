"""The bridge's bus in peer mode on the ROS 2 face (`--ros2` with `exchange: peer`,
docs/ros2.md, "Peer mode"): the ROS 2 bus of sim_bridge/ros2_bus.py with the topics of
sim_bridge/peer_channel.py's `ZenohPeerBridgeBus`.

- Each agent's own fix goes out as a `swarm_interfaces/msg/Localisation` on
  `/<ns>/agent_<id>/loc`, in place of `neighbors`; an agent is present while its
  subscription to its own `loc` is in the graph.
- The agents' broadcasts (`swarm_interfaces/msg/PeerState` on `/<ns>/agent_<id>/peer`)
  come in on zenoh's thread, each handed to the bridge's `PeerStage` as the JSON `peer`
  message of the same numbers, so the channel, its faults, the recording and the verdict
  are the JSON run's. One of another type or hash, or not CDR of a PeerState, is said in
  one line (as on `cmd_vel`) and handed on as an empty message, which the stage counts
  malformed.
- What the simulated channel delivers goes out, as the same PeerState, on the receiver's
  `/<ns>/agent_<id>/heard`. With `peer_carriage: direct` the children subscribe to their
  parents' `peer` topics themselves, and the bridge only counts what goes by.

The JSON of a `loc` or a `peer` is the bridge's own (or made here from checked numbers),
so reading it back costs no validation; these messages are small, and peer mode's speed
is not the sensed face's hot path.
"""

from __future__ import annotations

import json
import queue

from swarm.runtime import cdr, ros2_wire
from swarm.runtime.messages import DecodeError, EncodeError
from swarm.runtime.peer_messages import encode_peer
from swarm.runtime.ros2_types import LOCALISATION, PEER_STATE, type_of_dds_name
from swarm.sim_bridge.bridge_bus import drain
from swarm.sim_bridge.ros2_bus import Ros2BridgeBus

NOT_A_PEER = b""  # what the stage is handed for a broadcast it cannot use: counted malformed


class Ros2PeerBridgeBus(Ros2BridgeBus):
    SENSE_LEAF, SENSE_TYPE = "loc", LOCALISATION

    def __init__(self, session, keys, names, agents, lockstep: bool, problem=None, direct=False):
        super().__init__(session, keys, names, agents, lockstep, problem=problem)
        self.direct = direct
        heard_to = () if direct else self.agents  # direct: nothing to hand on
        self._heard_topics = {a: names.heard(a) for a in heard_to}
        self._heard = {
            a: self.node.publisher(topic, PEER_STATE, **self._batched)
            for a, topic in self._heard_topics.items()
        }
        self._peer_keys: dict[str, tuple] = {}
        self._broadcasts: queue.SimpleQueue[tuple[int, bytes, bytes]] = queue.SimpleQueue()
        import zenoh

        # on zenoh's receive thread itself (not a thread of its own): a broadcast is then in
        # the queue before the command its agent published after it is even looked at
        self._peers = session.declare_subscriber(
            names.every_peer, zenoh.handlers.Callback(self._on_peer, indirect=False)
        )
        for agent in self.agents:
            self.node.subscription_token(names.peer(agent), PEER_STATE)

    def _more_topics(self) -> list:
        topics = [(self.names.peer(a), PEER_STATE) for a in self.agents]
        return topics + [(topic, PEER_STATE) for topic in self._heard_topics.values()]

    # ---- zenoh's thread ------------------------------------------------------------------

    def _broadcaster(self, key_expr: str):
        known = self._peer_keys.get(key_expr)
        if known is None:
            key = ros2_wire.parse_topic_key(key_expr, self.names.namespace.count("/") + 2)
            agent = None if key is None else self.names.agent_of_topic(key.topic, "peer")
            if agent is None or agent not in self._cmd_count:
                return None
            known = self._peer_keys[key_expr] = (agent, key)  # our agents' keys: bounded
        return known

    def _on_peer(self, sample) -> None:
        known = self._broadcaster(str(sample.key_expr))
        if known is None:
            self._senders.foreign += 1
            return
        agent, key = known
        payload = sample.payload.to_bytes()
        self._broadcasts.put((agent, self._peer_json(agent, key, payload), payload))

    def _peer_json(self, agent: int, key, payload: bytes) -> bytes:
        """The JSON `peer` of a PeerState's numbers; NOT_A_PEER (with one line) if none."""
        topic = self.names.peer(agent)
        if (key.dds_type, key.type_hash) != (PEER_STATE.dds_name, PEER_STATE.hash):
            kind = "wrong_type" if key.dds_type != PEER_STATE.dds_name else "incompatible_type"
            self._tell(
                kind,
                agent,
                (key.dds_type, key.type_hash),
                f"agent {agent}: a {type_of_dds_name(key.dds_type)} ({key.type_hash}) on "
                f"{topic}, which takes {PEER_STATE.name} ({PEER_STATE.hash}): dropped, "
                "counted malformed",
            )
            return NOT_A_PEER
        try:
            return encode_peer(*cdr.decode_peer_state(payload))
        except (DecodeError, EncodeError) as error:
            self._tell(
                "undecodable",
                agent,
                ("peer",),
                f"agent {agent}: a payload on {topic} that is not CDR of a {PEER_STATE.name} "
                f"({error}): dropped, counted malformed",
            )
            return NOT_A_PEER

    # ---- the bridge's thread -------------------------------------------------------------

    def publish_sense(self, agent: int, payload: bytes, numbers=None) -> None:
        loc = json.loads(payload)  # the bridge's own `loc` (PeerStage.encode_all)
        seq, t, (x, y) = loc["seq"], loc["t"], loc["p"]
        data = cdr.encode_localisation(seq, t, x, y, loc["heading"])
        self._last_sense[agent] = (seq, t)
        self._sense[agent].put(data)
        if self.recorder is not None:
            self._record(self._sense_topics[agent], t, data)

    def take_broadcasts(self) -> list[tuple[int, bytes]]:
        taken = drain(self._broadcasts)
        if self.recorder is not None:
            for agent, message, payload in taken:
                if message:  # a broadcast's own time: that of the fix it carries
                    self._record(self.names.peer(agent), json.loads(message)["t"], payload)
        return [(agent, message) for agent, message, _ in taken]

    def publish_heard(self, agent: int, payload: bytes) -> None:
        peer = json.loads(payload)  # made by `_peer_json` from checked numbers
        t, (x, y) = peer["t"], peer["p"]
        data = cdr.encode_peer_state(peer["id"], peer["seq"], t, x, y)
        self._heard[agent].put(data)
        if self.recorder is not None:
            self._record(self._heard_topics[agent], t, data)

    def close(self) -> None:
        for entity in (self._peers, *self._heard.values()):
            try:
                entity.undeclare()
            except self._zerror:
                pass
        super().close()
