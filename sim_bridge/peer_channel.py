"""The bridge's part of peer mode (`exchange: peer`, docs/exchange.md): it localises every
agent, carries the agents' broadcasts through the simulated channel, and records both.

- `PeerStage.encode_all` takes the sensor's place at a control tick: each agent's own fix
  (`formation.exchange.Localiser`: position and frame heading with the configured
  errors) as a `loc` message, beside its true values for the recording. It goes through
  the bridge's fault seam on the agent's `sense` link, like a measurement.
- `take_broadcasts(t)`: every broadcast that came on `agent/<id>/peer`, decoded (a
  malformed one, or one whose `id` is not its key's, is counted and dropped), handed to
  the channel in sender order at plant time `t`: in lockstep right after the tick's
  answers (a broadcast is published just before its command, so it is there by then),
  on the wall clock at every plant step.
- `deliver(t)`: what the channel says is due, published unchanged on the receiver's
  `agent/<id>/heard`, and recorded on `/peer` with its delivery; faults on `/faults`.

The channel itself (`formation.exchange.PeerChannel`) is pure and shared with the twin.
"""

from __future__ import annotations

from typing import Optional

from swarm.formation.exchange import Localiser, PeerChannel
from swarm.runtime.messages import MAX_ABS, DecodeError
from swarm.runtime.peer_messages import LOC_FORMAT, decode_peer, encode_loc
from swarm.sim_bridge.bridge_bus import ZenohBridgeBus

BROADCAST_QUEUE = 1 << 16


class PeerStage:
    def __init__(self, bridge):
        config, formation = bridge.config, bridge.formation
        self.bridge = bridge
        self.sensors = bridge.sensors  # the true frame angles (a unicycle's turn with it)
        self.localiser = Localiser(
            config.localisation, formation.n, bridge.seed, 1.0 / config.rate_hz
        )
        self.channel = PeerChannel(config, formation, bridge.seed)
        self.malformed = 0  # broadcasts dropped as malformed or spoofed
        self.broadcasts = 0
        self._decoded: list[tuple] = []  # (sender, seq, arrival, payload) not yet handed on
        # peer_carriage: direct: the agents hear each other through zenoh; the bridge only
        # counts the broadcasts it sees go by
        self.direct = config.peer_carriage == "direct"
        self._scene_counts: dict = {}  # link -> (sent, delivered) at the last scene
        self.scene_links = SceneLinks(self)  # the sinks' `links` (recorder and live view)

    # ---- localisation (the sensor's place) -----------------------------------------------

    def encode_all(self, seq: int, t: float, p, agents) -> dict[int, tuple[bytes, bytes]]:
        """Each of `agents`' fix as (loc message, its true values for the record, None when
        the run records nothing); an agent whose numbers are not finite or in range gets
        none. The bytes are `encode_loc`'s: its checks of seq and t once, and of each
        agent's numbers here, then its format (this runs for every agent at every tick)."""
        angles = self.sensors.angles
        positions, headings = self.localiser.fix(p, angles)
        flat, heads = positions.tolist(), headings.tolist()
        recording = self.bridge.recorder.active
        if recording:
            true_p, true_h = p.tolist(), angles.tolist()
        encode_loc(seq, t, 0.0, 0.0, 0.0)  # raises as it would for every agent
        head = (seq, float(t))
        out = {}
        for a in agents:
            i = a - 1
            x, y = flat[i]
            h = heads[i]
            if not (
                -MAX_ABS <= x <= MAX_ABS and -MAX_ABS <= y <= MAX_ABS and -MAX_ABS <= h <= MAX_ABS
            ):
                continue
            note = None
            if recording:
                note = b'"true_p":[%r,%r],"true_heading":%r' % (
                    true_p[i][0],
                    true_p[i][1],
                    true_h[i],
                )
            out[a] = ((LOC_FORMAT % (*head, x, y, h)).encode(), note)
        return out

    # ---- the channel -----------------------------------------------------------------------

    def prefetch(self) -> None:
        """Decode the broadcasts that came so far, kept in arrival order for the next
        `take_broadcasts` (lockstep: while the tick's last answers are awaited, so that
        decoding them is off the path from the last answer to the next tick)."""
        taken = self.bridge.bus.take_broadcasts()
        if not taken:
            return
        decoded = self._decoded
        for agent, payload in taken:
            try:
                message = decode_peer(payload)
            except DecodeError:
                self.malformed += 1
                continue
            if message.id != agent:  # speaking for another agent
                self.malformed += 1
                continue
            decoded.append((agent, message.seq, len(decoded), payload))

    def take_broadcasts(self, t: float) -> None:
        self.prefetch()
        decoded, self._decoded = self._decoded, []
        if not decoded:
            return
        decoded.sort()  # sender order, then seq: arrival order varies between runs
        self.broadcasts += len(decoded)
        if self.direct:
            return
        truth = self.bridge.plant.p.tolist()
        self.channel.submit_slot(t, [(a, payload, seq) for a, seq, _, payload in decoded], truth)
        self.deliver(t)

    def deliver(self, t: float) -> None:
        bridge = self.bridge
        recorder = bridge.recorder
        recording = recorder.active
        for delivery in self.channel.due(t):
            bridge.bus.publish_heard(delivery.receiver, delivery.msg)
            if recording:
                recorder.peer_raw(
                    delivery.msg,
                    t,
                    receiver=delivery.receiver,
                    sent_at=delivery.sent_at,
                    delivered_at=t,
                    fault=delivery.tag,
                    distance=self.channel.stats[(delivery.sender, delivery.receiver)].distance,
                )
        for sender, receiver, payload, sent_at in self.channel.take_dropped():
            if recording:
                recorder.peer_raw(
                    payload,
                    sent_at,
                    receiver=receiver,
                    sent_at=sent_at,
                    delivered_at=None,
                    fault="drop",
                    distance=self.channel.stats[(sender, receiver)].distance,
                )
        for record in self.channel.take_faults():
            recorder.fault(record, record["t"])

    def summary(self) -> dict:
        if self.direct:  # what happened on the links is the network's, not ours to count
            return {
                "carriage": "direct",
                "broadcasts": self.broadcasts,
                "malformed": self.malformed,
            }
        return {
            "carriage": "simulated",
            "broadcasts": self.broadcasts,
            "malformed": self.malformed,
            "links": self.channel.summary(),
        }


class SceneLinks:
    """What the sinks draw of the peer links. Called (the recording's `/scene`): each link
    with its delivery ratio since the last call (None: nothing sent). `totals()` (the live
    view, which keeps its own last snapshot, so a viewer changes nothing in the recording):
    each link's (sender, receiver, sent, delivered) so far. With direct carriage the bridge
    knows no link."""

    def __init__(self, stage: PeerStage):
        self.stage = stage

    def __call__(self) -> list[tuple[int, int, Optional[float]]]:
        stage = self.stage
        if stage.direct:
            return []
        out = []
        last = stage._scene_counts
        for link, stats in stage.channel.stats.items():
            sent0, delivered0 = last.get(link, (0, 0))
            sent, delivered = stats.sent - sent0, stats.delivered - delivered0
            last[link] = (stats.sent, stats.delivered)
            out.append((link[0], link[1], min(1.0, delivered / sent) if sent else None))
        return out

    def totals(self) -> list[tuple[int, int, int, int]]:
        stage = self.stage
        if stage.direct:
            return []
        return [(s, r, st.sent, st.delivered) for (s, r), st in stage.channel.stats.items()]


class ZenohPeerBridgeBus(ZenohBridgeBus):
    """The bridge's bus in peer mode: the localisation on `loc` in place of `sense`, the
    agents' broadcasts in (a FIFO filled on zenoh's receive thread) and `heard` out."""

    def __init__(self, session, keys, agents, lockstep: bool, direct: bool = False):
        import zenoh

        super().__init__(session, keys, agents, lockstep)
        agents = () if direct else self._senders.agents  # direct: nothing to hand on
        congestion = zenoh.CongestionControl.BLOCK if lockstep else zenoh.CongestionControl.DROP
        batched = dict(
            express=False, congestion_control=congestion, priority=zenoh.Priority.REAL_TIME
        )
        self._heard = {a: session.declare_publisher(keys.heard(a), **batched) for a in agents}
        self._broadcasts = session.declare_subscriber(
            keys.every_peer, zenoh.handlers.FifoChannel(BROADCAST_QUEUE)
        )

    @staticmethod
    def _sense_key(keys, agent: int) -> str:
        return keys.loc(agent)

    def publish_heard(self, agent: int, payload: bytes) -> None:
        try:
            self._heard[agent].put(payload)
        except self._zerror:
            pass  # a put that fails is a lost message; the receiver judges staleness

    def take_broadcasts(self) -> list[tuple[int, bytes]]:
        return self._drain(self._broadcasts)

    def close(self) -> None:
        for entity in (self._broadcasts, *self._heard.values()):
            try:
                entity.undeclare()
            except self._zerror:
                pass
        super().close()
