"""The bridge's bus on the ROS 2 face (`--ros2`, docs/ros2.md): the `BridgeBus` of
sim_bridge/bridge_bus.py, speaking what rmw_zenoh speaks.

The bridge is a ROS 2 node `/<ns>/swarm_bridge`. It publishes each agent's `neighbors`
(swarm_interfaces/msg/Neighbors, the agent's body frame), `/clock` (rosgraph_msgs/msg/Clock,
lockstep) and `/<ns>/state` (geometry_msgs/msg/PoseArray, `map` frame), and subscribes to
every agent's `cmd_vel` (geometry_msgs/msg/Twist, body frame). The bridge itself
(sim_bridge/bridge.py) is the JSON run's: it hands this bus the JSON it always makes and,
beside it, the numbers of the same message (`takes_numbers`), which this bus encodes as
CDR without parsing the JSON; the other way it hands the bridge each Twist as the
`Command` (sim_bridge/bridge_bus.py) of the JSON `Cmd` it stands for, checked as that Cmd's
decoder checks it, so faults, the watchdog, the recording and the verdict are the JSON
run's and no JSON is written to be parsed again. Only a message that comes without numbers
(a sensor model's) is transcoded from its JSON. A Twist carries no tick: in lockstep the first Twist an agent publishes after
/clock of tick k is its answer to tick k (docs/ros2.md, "Lockstep").

Liveliness: an agent is alive while a subscription to its `neighbors` topic of our type
and hash is in the ROS graph (its rmw_zenoh token). What does not fit is reported once
per agent and kind, as one line, and the run goes on: a sample of another type on
`cmd_vel`, a payload that is not CDR of a Twist (both also counted malformed in the
verdict), and an entity of another type or type hash on an agent's topics, which
rmw_zenoh reports as an incompatible type.
"""

from __future__ import annotations

import json
import queue
import threading
from typing import Callable, Iterable, Optional

from swarm.runtime import cdr, ros2_wire
from swarm.runtime.keys import Keys
from swarm.runtime.messages import MAX_ABS, DecodeError
from swarm.runtime.ros2_face import Ros2Names, Ros2Node
from swarm.runtime.ros2_types import CLOCK, NEIGHBORS, POSE_ARRAY, TWIST, type_of_dds_name
from swarm.sim_bridge.bridge_bus import (
    STATUS_QUEUE,
    Arrivals,
    Command,
    Senders,
    drain,
    undeclare_all,
)

NOT_A_CMD = b"{}"  # what the bridge is handed for a sample it cannot use: counted malformed


def command_of(seq: int, t: float, ux: float, uy: float, sense_seq):
    """The `Command` of a Twist's (ux, uy) answering (seq, t), the bridge's own numbers;
    NOT_A_CMD where the JSON Cmd of the same numbers would not decode (a non-finite or
    out-of-range u, which `encode_cmd` refuses too)."""
    if -MAX_ABS <= ux <= MAX_ABS and -MAX_ABS <= uy <= MAX_ABS:  # also false for NaN
        return Command(seq, t, (ux, uy), sense_seq)
    return NOT_A_CMD


class Ros2BridgeBus:
    takes_numbers = True
    # the topic (under each agent's namespace) and type of what the bridge measures for it,
    # whose subscription makes the agent present; peer mode's bus measures `loc` instead
    SENSE_LEAF, SENSE_TYPE = "neighbors", NEIGHBORS

    def __init__(
        self,
        session,
        keys: Keys,
        names: Ros2Names,
        agents: Iterable[int],
        lockstep: bool,
        problem: Optional[Callable[[str], None]] = None,
    ):
        import zenoh

        self._zerror = zenoh.ZError
        self.names = names
        self.lockstep = lockstep
        self._senders = Senders(keys, agents)  # for the statuses, on their JSON keys
        self.agents = sorted(self._senders.agents)
        self.problem = problem or (lambda line: None)
        self.problems: dict[str, int] = {}  # kind -> count
        self._told: set[tuple] = set()
        # lines found on zenoh's threads, said on the bridge's (`take_liveliness`), so that
        # they never interleave with its own report lines
        self._lines: queue.SimpleQueue[str] = queue.SimpleQueue()
        self.node = Ros2Node(session, names, names.namespace, names.bridge_node)
        congestion = zenoh.CongestionControl.BLOCK if lockstep else zenoh.CongestionControl.DROP
        batched = dict(
            express=False, congestion_control=congestion, priority=zenoh.Priority.REAL_TIME
        )
        self._encoders = {a: cdr.NeighborsEncoder(a) for a in self.agents}
        self._sense_topics = {
            a: f"{names.agent_namespace(a)}/{self.SENSE_LEAF}" for a in self.agents
        }
        self._cmd_keys: dict[str, tuple] = {}  # key expression -> (agent, parsed key), once
        self._batched = batched
        self._sense = {
            a: self.node.publisher(self._sense_topics[a], self.SENSE_TYPE, **batched)
            for a in self.agents
        }
        self._clock = self.node.publisher(
            names.clock,
            CLOCK,
            express=True,
            congestion_control=zenoh.CongestionControl.BLOCK,
            priority=zenoh.Priority.REAL_TIME,
        )
        self._state = self.node.publisher(
            names.state, POSE_ARRAY, congestion_control=zenoh.CongestionControl.DROP
        )
        self._poses = cdr.PoseArrayEncoder(self.agents)
        # per agent: the newest measurement published (seq, t), and (wall) a command counter
        self._last_sense: dict[int, tuple[int, float]] = {}
        self._cmd_count = dict.fromkeys(self.agents, 0)
        self._open: tuple[int, float] = (0, 0.0)  # lockstep: the tick a Twist answers
        self._open_lock = threading.Lock()
        self.recorder = None
        self._channels: dict[str, int] = {}

        self._arrivals = Arrivals()  # lockstep
        self._fifo: queue.SimpleQueue[tuple[int, bytes]] = queue.SimpleQueue()
        self._cmds = session.declare_subscriber(names.every_cmd_vel, self._on_cmd)
        for agent in self.agents:
            self.node.subscription_token(names.cmd_vel(agent), TWIST)
        self._statuses = session.declare_subscriber(
            keys.every_status, zenoh.handlers.FifoChannel(STATUS_QUEUE)
        )
        self._live_queue: queue.SimpleQueue[tuple[int, bool]] = queue.SimpleQueue()
        self._ready_tokens: dict[int, set[str]] = {a: set() for a in self.agents}
        self._put = zenoh.SampleKind.PUT
        self._liveliness = session.liveliness().declare_subscriber(
            ros2_wire.liveliness_all(names.domain), self._on_token, history=True
        )

    # ---- reporting -------------------------------------------------------------------------

    def _tell(self, kind: str, agent: Optional[int], detail: tuple, line: str) -> None:
        self.problems[kind] = self.problems.get(kind, 0) + 1
        if (kind, agent, detail) in self._told:
            return
        self._told.add((kind, agent, detail))
        self._lines.put(line)

    # ---- recording -------------------------------------------------------------------------

    def record_to(self, recorder) -> None:
        """Record every CDR message this bus publishes or takes, on its ROS topic with its
        `ros2msg` schema, as rosbag2's MCAP files do."""
        if recorder is None:
            return
        self.recorder = recorder
        topics = [(self.names.clock, CLOCK), (self.names.state, POSE_ARRAY)]
        for agent in self.agents:
            topics += [
                (self._sense_topics[agent], self.SENSE_TYPE),
                (self.names.cmd_vel(agent), TWIST),
            ]
        for topic, rtype in [*topics, *self._more_topics()]:
            self._channels[topic] = recorder.ros2_channel(topic, rtype)

    def _more_topics(self) -> list[tuple[str, object]]:
        """(topic, type) of what else a bus of another mode records."""
        return []

    def _record(self, topic: str, t: float, payload: bytes) -> None:
        self.recorder.ros2_message(self._channels[topic], t, payload)

    # ---- zenoh threads ---------------------------------------------------------------------

    def _sender(self, key_expr: str):
        """(agent, parsed key) of a cmd_vel key, or None for a stranger's; cached per key."""
        known = self._cmd_keys.get(key_expr)
        if known is None:
            key = ros2_wire.parse_topic_key(key_expr, self.names.namespace.count("/") + 2)
            agent = None if key is None else self.names.agent_of_topic(key.topic, "cmd_vel")
            if agent is None or agent not in self._cmd_count:
                return None
            known = self._cmd_keys[key_expr] = (agent, key)  # our agents' keys: bounded
        return known

    def _on_cmd(self, sample) -> None:
        known = self._sender(str(sample.key_expr))
        if known is None:
            self._senders.foreign += 1
            return
        agent, key = known
        payload = sample.payload.to_bytes()
        message = self._command(agent, key, payload)
        if self.lockstep:
            self._arrivals.add((agent, message))
        else:
            self._fifo.put((agent, message))

    def _command(self, agent: int, key, payload: bytes):
        """The `Command` a Twist on an agent's cmd_vel stands for; NOT_A_CMD if it is none."""
        topic = self.names.cmd_vel(agent)
        if key.dds_type != TWIST.dds_name:
            self._tell(
                "wrong_type",
                agent,
                (key.dds_type,),
                f"agent {agent}: a {type_of_dds_name(key.dds_type)} on {topic}, which takes "
                f"{TWIST.name}: dropped, counted malformed",
            )
            return NOT_A_CMD
        if key.type_hash != TWIST.hash:
            self._tell(
                "incompatible_type",
                agent,
                (key.type_hash,),
                f"agent {agent}: incompatible type on topic '{topic}': {TWIST.name} with type "
                f"hash {key.type_hash}, the bridge takes {TWIST.hash}; no messages will be "
                "received from it (dropped, counted malformed)",
            )
            return NOT_A_CMD
        try:
            ux, uy = cdr.decode_twist(payload)[:2]
        except DecodeError as error:
            self._tell(
                "undecodable",
                agent,
                (),
                f"agent {agent}: a payload on {topic} that is not CDR of a {TWIST.name} "
                f"({error}): dropped, counted malformed",
            )
            return NOT_A_CMD
        sense_seq, sense_t = self._last_sense.get(agent, (None, 0.0))
        if self.lockstep:
            with self._open_lock:
                seq, t = self._open
        else:
            seq, t = self._cmd_count[agent], sense_t
            self._cmd_count[agent] = seq + 1
        if self.recorder is not None:
            self._record(topic, t, payload)
        return command_of(seq, t, ux, uy, sense_seq)

    def _on_token(self, sample) -> None:
        entity = ros2_wire.parse_token(str(sample.key_expr))
        if entity is None or entity.kind not in (ros2_wire.PUBLISHER, ros2_wire.SUBSCRIPTION):
            return
        if entity.kind == ros2_wire.SUBSCRIPTION:
            agent, leaf, rtype = (
                self.names.agent_of_topic(entity.topic, self.SENSE_LEAF),
                self.SENSE_LEAF,
                self.SENSE_TYPE,
            )
            if entity.topic == self.names.clock:
                agent, rtype = None, CLOCK
        else:
            agent, leaf, rtype = (
                self.names.agent_of_topic(entity.topic, "cmd_vel"),
                "cmd_vel",
                TWIST,
            )
        if rtype is not CLOCK and agent not in self._ready_tokens:
            return
        if (entity.dds_type, entity.type_hash) != (rtype.dds_name, rtype.hash):
            if sample.kind == self._put:
                role = (
                    "subscription requests"
                    if entity.kind == ros2_wire.SUBSCRIPTION
                    else "publisher offers"
                )
                who = f"agent {agent}: " if agent is not None else ""
                self._tell(
                    "incompatible_type",
                    agent,
                    (entity.topic, entity.dds_type, entity.type_hash),
                    f"{who}incompatible type on topic '{entity.topic}': a {role} "
                    f"{type_of_dds_name(entity.dds_type)} ({entity.type_hash}), the bridge's "
                    f"is {rtype.name} ({rtype.hash}); no messages will be "
                    f"{'sent to' if entity.kind == ros2_wire.SUBSCRIPTION else 'received from'} it",
                )
            return
        if entity.kind != ros2_wire.SUBSCRIPTION or leaf != self.SENSE_LEAF or agent is None:
            return
        tokens = self._ready_tokens[agent]
        was_alive = bool(tokens)
        key = str(sample.key_expr)
        if sample.kind == self._put:
            tokens.add(key)
        else:
            tokens.discard(key)
        if bool(tokens) != was_alive:
            self._live_queue.put((agent, bool(tokens)))

    # ---- bridge loop -----------------------------------------------------------------------

    @property
    def foreign(self) -> int:
        return self._senders.foreign

    def publish_sense(self, agent: int, payload: bytes, numbers=None) -> None:
        if numbers is None:  # a sensor model's measurement: from its JSON, known good
            sense = json.loads(payload)
            seq, t = sense["seq"], sense["t"]
            rel = {int(k): v for k, v in sense["rel"].items()}
            data = self._encoders[agent].encode(seq, t, rel, sense.get("unseen", ()))
        else:
            seq, t, ids, flat = numbers
            data = self._encoders[agent].encode_flat(seq, t, ids, flat)
        self._last_sense[agent] = (seq, t)
        self._sense[agent].put(data)
        if self.recorder is not None:
            self._record(self._sense_topics[agent], t, data)

    def publish_tick(self, payload: bytes, numbers=None) -> None:
        if numbers is None:
            tick = json.loads(payload)
            numbers = tick["tick"], tick["t"]
        with self._open_lock:
            self._open = numbers  # before the put: answers may come at once
        t = numbers[1]
        data = cdr.encode_clock(t)
        self._clock.put(data)
        if self.recorder is not None:
            self._record(self.names.clock, t, data)

    def publish_state(self, payload: bytes, numbers=None) -> None:
        if numbers is None:
            state = json.loads(payload)
            positions = state["positions"]
            t, flat = state["t"], []
            for agent in self.agents:
                flat += positions.get(str(agent), (None, None))
        else:
            t, flat = numbers
        data = self._poses.encode(t, flat)
        self._state.put(data)
        if self.recorder is not None:
            self._record(self.names.state, t, data)

    def take_cmds(self) -> list[tuple[int, bytes]]:
        if not self.lockstep:
            return drain(self._fifo)
        return self._arrivals.take()

    def wait_cmds(self, count: int, timeout: float) -> list[tuple[int, bytes]]:
        if not self.lockstep:
            raise RuntimeError("wait_cmds is for lockstep mode")
        return self._arrivals.wait(count, timeout)

    def take_statuses(self) -> list[tuple[int, bytes]]:
        out = []
        while True:
            sample = self._statuses.try_recv()
            if sample is None:
                return out
            agent = self._senders.of(str(sample.key_expr))
            if agent is not None:
                out.append((agent, sample.payload.to_bytes()))

    def take_liveliness(self) -> list[tuple[int, bool]]:
        for line in drain(self._lines):  # rare: a problem line to say
            self.problem(line)
        return drain(self._live_queue)

    def close(self) -> None:
        self.node.close()
        entities = [self._liveliness, self._cmds, self._statuses, self._clock, self._state]
        undeclare_all([*entities, *self._sense.values()], self._zerror)
