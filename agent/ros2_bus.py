"""One agent's bus on the ROS 2 face (`--ros2`, docs/ros2.md): the `AgentBus` of
agent/agent_bus.py, speaking what an rmw_zenoh node speaks.

The agent is a ROS 2 node `/<ns>/agent_<id>/swarm_agent`: it subscribes to
`neighbors` (swarm_interfaces/msg/Neighbors) and, in lockstep, `/clock`
(rosgraph_msgs/msg/Clock), and publishes `cmd_vel` (geometry_msgs/msg/Twist, body frame),
each with its liveliness token. The agent itself (agent/core.py) is the JSON agent: this
bus hands it each measurement as the `Sense` it knows (decoded from the CDR, checked
against the same limits the JSON decoder checks, not turned into JSON and parsed again)
and each /clock as a `Tick`, and it publishes the command numbers the agent hands beside
its JSON `Cmd`, so the law, the staleness rules and the statistics are the JSON agent's,
line for line. A payload that is not CDR of a Neighbors, or holds what no JSON Sense may
(an id 0, a seq past 2^53), reaches the agent as an empty message, which it counts
malformed and drops. Statuses stay on the JSON key (`swarm/<run>/agent/<id>/status`),
an extension a ROS node need not speak.
"""

from __future__ import annotations

import threading
import time
from typing import Callable, Optional

from swarm.agent.agent_bus import LOCKSTEP_SLOTS, final_status_put
from swarm.runtime import cdr
from swarm.runtime.keys import Keys
from swarm.runtime.messages import (
    MAX_COUNT,
    MAX_TIME,
    VERSION,
    DecodedSense,
    DecodedTick,
    DecodeError,
)
from swarm.runtime.ros2_face import Ros2Names, Ros2Node
from swarm.runtime.ros2_types import CLOCK, NEIGHBORS, TWIST
from swarm.runtime.thread_state import keep_thread_state

NODE_NAME = "swarm_agent"


MAX_ID = 1_000_000  # an agent id, as the JSON Sense's keys allow (runtime/messages.py)
MAX_UNSEEN = 1024


def sense_of(payload: bytes):
    """A Neighbors payload as the `Sense` of the same measurement; b"" (which the agent
    counts malformed) if it is not one, or holds what a JSON Sense may not."""
    try:
        m = cdr.decode_neighbors(payload)  # also checks every rel finite and in range
    except DecodeError:
        return b""
    rel, unseen, seq, t = m.rel, m.unseen, m.seq, m.t
    if (
        seq > MAX_COUNT
        or t > MAX_TIME
        or len(unseen) > MAX_UNSEEN
        or (rel and (min(rel) < 1 or max(rel) > MAX_ID))
        or (unseen and (min(unseen) < 1 or max(unseen) > MAX_ID))
    ):
        return b""
    # the values `decode_sense` would give for the JSON of them, without the JSON
    return DecodedSense(v=VERSION, seq=seq, t=t, rel=rel, unseen=unseen)


def tick_of(payload: bytes, rate_hz: float):
    """A Clock payload as the `Tick` of the control tick it is (`round(t * rate_hz)`: the
    bridge publishes /clock at every control tick k, at t = k / rate_hz); b"" if it is
    not a Clock."""
    try:
        sec, nanosec = cdr.decode_clock(payload)
    except DecodeError:
        return b""
    t = cdr.seconds_of(sec, nanosec)
    if t > MAX_TIME:
        return b""
    return DecodedTick(v=VERSION, tick=round(t * rate_hz), t=t)


class Ros2AgentBus:
    # what the agent is measured on (its own topic) and its type; peer mode's bus: `loc`
    SENSE_LEAF, SENSE_TYPE = "neighbors", NEIGHBORS

    def __init__(
        self,
        session,
        keys: Keys,
        names: Ros2Names,
        agent_id: int,
        lockstep: bool = False,
        express: bool = True,
        counter=None,
        tokens_first: bool = False,
    ):
        """`tokens_first`: declare the subscriptions' tokens before their subscribers
        (`--misbehave token-first`, agent/misbehave.py: the handshake done wrong)."""
        import zenoh

        self._session = session
        self.agent_id = agent_id
        self.lockstep = lockstep
        self.names = names
        self.node = Ros2Node(
            session, names, names.agent_namespace(agent_id), NODE_NAME, counter=counter
        )
        self._announced = False
        if tokens_first:
            self.announce()
        from swarm.agent.agent_bus import answer_congestion

        congestion = answer_congestion(zenoh, lockstep)
        self._slot: Optional[tuple[bytes, float]] = None
        self._slot_lock = threading.Lock()
        self._notify: Optional[Callable[[], None]] = None
        self.sense_arrived_at: Optional[float] = None
        self._sense_topic = f"{names.agent_namespace(agent_id)}/{self.SENSE_LEAF}"
        key = names.key(self._sense_topic, self.SENSE_TYPE)
        if lockstep:
            self._ring = session.declare_subscriber(key, zenoh.handlers.RingChannel(LOCKSTEP_SLOTS))
            self._sense = self._ring
        else:
            self._ring = None
            self._sense = session.declare_subscriber(
                key, zenoh.handlers.Callback(self._arrived, indirect=False)
            )
        self._cmd = self.node.publisher(
            names.cmd_vel(agent_id),
            TWIST,
            express=express,
            congestion_control=congestion,
            priority=zenoh.Priority.REAL_TIME,
        )
        self._status = session.declare_publisher(
            keys.status(agent_id), express=True, congestion_control=zenoh.CongestionControl.DROP
        )
        self._final_status = (keys.status(agent_id), final_status_put(zenoh))
        self._zerror = zenoh.ZError

    def announce(self) -> None:
        """The subscriptions' tokens, /clock's first: the bridge takes the agent as ready
        when its `neighbors` subscription appears (docs/ros2.md, "Discovery")."""
        if self._announced:
            return
        self._announced = True
        if self.lockstep:
            self.node.subscription_token(self.names.clock, CLOCK)
        self._announce_more()
        self.node.subscription_token(self._sense_topic, self.SENSE_TYPE)

    def _announce_more(self) -> None:
        """The tokens of a bus of another mode's other subscriptions, before its sense's."""

    _sense_of = staticmethod(sense_of)  # the payload as the agent takes it

    def _arrived(self, sample) -> None:  # on zenoh's thread
        keep_thread_state()  # its Python state, from one measurement to the next
        item = (sample.payload.to_bytes(), time.monotonic())
        with self._slot_lock:
            self._slot = item
        notify = self._notify
        if notify is not None:
            notify()

    def on_sense(self, notify: Callable[[], None]) -> None:
        self._notify = notify
        if self._slot is not None:
            notify()

    def take_sense(self) -> Optional[bytes]:
        if self._ring is not None:
            sample = self._ring.try_recv()
            return None if sample is None else self._sense_of(sample.payload.to_bytes())
        with self._slot_lock:
            item, self._slot = self._slot, None
        if item is None:
            return None
        payload, self.sense_arrived_at = item
        return self._sense_of(payload)

    def publish_cmd(self, payload: bytes, u=None, more: bool = False) -> None:
        # `more` is not used: each command leaves at once, express, as a ROS node's would
        ux, uy = u  # the numbers of our own agent's Cmd, known good
        self._cmd.put(cdr.encode_twist(ux, uy))

    def publish_status(self, payload: bytes, final: bool = False) -> None:
        try:
            if final:  # as agent_bus.ZenohAgentBus's
                key, options = self._final_status
                self._session.put(key, payload, **options)
            else:
                self._status.put(payload)
        except self._zerror:
            pass  # a put that fails is a lost message; the receiver already copes with loss

    def on_tick(self, callback: Callable[[bytes], None]) -> None:
        raise RuntimeError("on_tick: the agents of a process take /clock through Ros2TickFanout")

    def close(self) -> None:
        self.node.close()  # the tokens first: the bridge stops waiting for this agent
        for entity in (self._sense, self._cmd, self._status):
            try:
                entity.undeclare()
            except (self._zerror, RuntimeError):  # as agent_bus.ZenohAgentBus.close
                pass


class Ros2TickFanout:
    """One zenoh subscriber on /clock for the agents of a process; each tick goes to every
    agent in turn, as the JSON Tick of that control tick (agent/driver.py's TickFanout)."""

    def __init__(
        self, session, names: Ros2Names, agents, rate_hz: float, receive_thread: bool = False
    ):
        self.agents = list(agents)
        self.rate_hz = rate_hz
        from swarm.agent.driver import TickGate, tick_handler

        self._gate = TickGate()
        self._subscriber = session.declare_subscriber(
            names.clock_key, tick_handler(self._deliver, receive_thread)
        )

    def _deliver(self, sample) -> None:
        self._gate.run(self._answer, sample)

    def _answer(self, sample) -> None:
        payload = tick_of(sample.payload.to_bytes(), self.rate_hz)
        for agent in self.agents:
            agent.on_tick(payload)

    def close(self) -> None:
        import zenoh

        try:
            self._subscriber.undeclare()
        except zenoh.ZError:
            pass
        self._gate.close()  # no tick answered any more once the buses close
