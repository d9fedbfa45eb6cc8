"""The scripted bridge on the ROS 2 face (`swarm conformance --ros2`, docs/ros2.md).

`ScriptedBridge`'s core (tools/conformance/scripted_bridge.py: the session, what came back,
the waits) with the other encoding: it speaks what the `--ros2` bridge speaks: the kit
hands it JSON (a Sense, a Tick, a State) and it puts the CDR of the same message on the
agent's ROS topics, with rmw_zenoh's attachment; it hands the kit each Twist on the
agent's `cmd_vel`: in lockstep as the JSON Cmd the `--ros2` bridge would make of it (the
open tick's seq and t), on the wall clock as its numbers and its rmw_zenoh attachment
(tools/conformance/ros2_wall.py reads them). A JSON message the kit means as malformed
(anything `decode_sense` or `decode_tick` refuses) becomes a payload that is not CDR of
its type, which the agent must survive the same way. The agent counts as present while
its `neighbors` subscription token is in the ROS graph.

Peer mode (`exchange: peer`): the fix goes out as a Localisation on the agent's `loc`, the
scripted broadcasts as PeerStates on its `heard` (or, with `peer_carriage: direct`, on each
sender's own `peer`), good and bad ones as CDR of their numbers where CDR can carry them
(tools/conformance/ros2_peer.py); the agent's own PeerStates on its `peer` come back to the
kit as the JSON `peer` of theirs. The agent is present while its `loc` subscription is in
the graph.
"""

from __future__ import annotations

import json
import time
from typing import Optional

from swarm.runtime import cdr, ros2_wire
from swarm.runtime.messages import DecodeError, decode_sense, decode_tick, encode_cmd
from swarm.runtime.peer_messages import decode_loc
from swarm.runtime.ros2_face import Ros2Names, Ros2Node, domain_from_env
from swarm.runtime.ros2_types import CLOCK, LOCALISATION, NEIGHBORS, PEER_STATE, POSE_ARRAY
from swarm.tools.conformance import ros2_peer
from swarm.tools.conformance.ros2_wall import TwistSample
from swarm.tools.conformance.scripted_bridge import PeerSetup, Received, ScriptedBridge

NOT_CDR = b"\x00\x01\x00\x00\xff"  # the header, then too little of anything


class Ros2ScriptedBridge(ScriptedBridge):
    def __init__(
        self,
        run: str,
        agent: int,
        endpoint: str,
        lockstep: bool,
        ids=None,
        peer: Optional[PeerSetup] = None,
    ):
        super().__init__(run, agent, endpoint, lockstep, peer)
        # /state: one pose per agent of the formation in id order, as the bridge's
        self.ids = sorted(ids or [agent])
        self.names = Ros2Names(run, domain_from_env())
        self._open = (0, 0.0)
        self._last_sense: Optional[int] = None
        self._tokens: set[str] = set()
        self._encoder = cdr.NeighborsEncoder(agent)

    def _declare(self, session, zenoh) -> None:
        names, agent = self.names, self.agent
        self.node = Ros2Node(session, names, names.namespace, "swarm_conformance")
        block = dict(express=True, congestion_control=zenoh.CongestionControl.BLOCK)
        peer = self.peer
        # the topic whose subscription makes the agent present, and what goes on it
        self._sense_topic = names.neighbors(agent) if peer is None else names.loc(agent)
        sense_type = NEIGHBORS if peer is None else LOCALISATION
        self._sense = self.node.publisher(self._sense_topic, sense_type, **block)
        self._clock = self.node.publisher(names.clock, CLOCK, **block)
        self._state = self.node.publisher(names.state, POSE_ARRAY, **block)
        self._poses = cdr.PoseArrayEncoder(self.ids)
        callback = lambda fn: zenoh.handlers.Callback(fn, indirect=False)  # noqa: E731
        self._heard_pubs: dict[int, object] = {}  # sender -> the publisher of its broadcasts
        more = []
        if peer is not None:
            if peer.direct:
                for sender in peer.senders:
                    topic = names.peer(sender)
                    self._heard_pubs[sender] = self.node.publisher(topic, PEER_STATE, **block)
            else:
                heard = self.node.publisher(names.heard(agent), PEER_STATE, **block)
                self._heard_pubs = {sender: heard for sender in peer.senders}
            # (the base class reads each sender's matching status: the zenoh publishers')
            self._heard = {sender: pub._pub for sender, pub in self._heard_pubs.items()}
            key = names.key(names.peer(agent), PEER_STATE)
            more.append(session.declare_subscriber(key, callback(self._on_peer)))
        self._entities = [
            self.node,  # its tokens first: the agent sees us go
            *more,
            session.declare_subscriber(names.cmd_key(agent), callback(self._on_cmd)),
            session.declare_subscriber(self.keys.status(agent), callback(self._on_status)),
            session.liveliness().declare_subscriber(
                ros2_wire.liveliness_all(names.domain), callback(self._on_token), history=True
            ),
        ]

    # ---- zenoh's receive thread ---------------------------------------------------------------

    def _on_cmd(self, sample) -> None:
        at, wall_ns = time.monotonic(), time.time_ns()
        try:
            ux, uy = cdr.decode_twist(sample.payload.to_bytes())[:2]
        except DecodeError as error:
            self.cmds.put(Received(at, f"not a Twist: {error}".encode()))
            return
        if not self.lockstep:  # the kit reads its attachment (tools/conformance/ros2_wall.py)
            attachment = ros2_wire.decode_attachment(
                None if sample.attachment is None else sample.attachment.to_bytes()
            )
            self.cmds.put(Received(at, b"", twist=TwistSample(ux, uy, attachment, wall_ns)))
            return
        seq, t = self._open
        try:
            self.cmds.put(Received(at, encode_cmd(seq, t, ux, uy, self._last_sense)))
        except ValueError as error:  # non-finite or out of range
            self.cmds.put(Received(at, f"a Twist out of range: {error}".encode()))

    def _on_peer(self, sample) -> None:
        payload = ros2_peer.peer_json(sample.payload.to_bytes())
        self.broadcasts.put(Received(time.monotonic(), payload))

    def _on_status(self, sample) -> None:
        item = Received(time.monotonic(), sample.payload.to_bytes())
        with self._changed:
            self.statuses.append(item)
            self._changed.notify_all()

    def _on_token(self, sample) -> None:
        import zenoh

        entity = ros2_wire.parse_token(str(sample.key_expr))
        if (
            entity is None
            or entity.kind != ros2_wire.SUBSCRIPTION
            or entity.topic != self._sense_topic
        ):
            return
        key = str(sample.key_expr)
        was = bool(self._tokens)
        if sample.kind == zenoh.SampleKind.PUT:
            self._tokens.add(key)
        else:
            self._tokens.discard(key)
        if bool(self._tokens) != was:
            self._liveliness_changed(bool(self._tokens), self._sense._pub, self._clock._pub)

    # ---- the kit's side (ScriptedBridge's calls), in CDR ----------------------------------------

    def sense(self, payload: bytes) -> None:
        if self.peer is not None:  # a fix
            try:
                self._last_sense = decode_loc(payload).seq
            except DecodeError:
                pass  # a bad one: it must be dropped, and names no measurement
            self._sense.put(ros2_peer.loc_cdr(payload) or NOT_CDR)
            return
        try:
            sense = decode_sense(payload)
        except DecodeError:
            self._sense.put(NOT_CDR)
            return
        self._last_sense = sense.seq
        self._sense.put(self._encoder.encode(sense.seq, sense.t, sense.rel, sense.unseen))

    def heard(self, sender: int, payload: bytes) -> None:
        """A broadcast of `sender`, as the channel (or the sender) delivers it."""
        self._heard_pubs[sender].put(ros2_peer.peer_cdr(payload) or NOT_CDR)

    def tick(self, payload: bytes) -> None:
        try:
            tick = decode_tick(payload)
        except DecodeError:
            self._clock.put(NOT_CDR)
            return
        self._open = (tick.tick, tick.t)
        self._clock.put(cdr.encode_clock(tick.t))

    def state(self, payload: bytes) -> None:
        state = json.loads(payload)
        flat: list = []
        for agent in self.ids:  # NaN for an agent the kit does not place
            flat += state["positions"].get(str(agent), (None, None))
        self._state.put(self._poses.encode(state["t"], flat))
