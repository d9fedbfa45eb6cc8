"""The ROS 2 face of a run (`--ros2`, docs/ros2.md): its ROS names, and ROS 2 nodes on a
zenoh session declared the way rmw_zenoh_cpp declares them.

    names = Ros2Names("paper-fig1-3fa2c1")
    names.namespace            -> "/paper_fig1_3fa2c1"
    names.agent_namespace(3)   -> "/paper_fig1_3fa2c1/agent_3"   (the node's namespace)
    names.cmd_vel(3)           -> "/paper_fig1_3fa2c1/agent_3/cmd_vel"     Twist, agent -> bridge
    names.neighbors(3)         -> "/paper_fig1_3fa2c1/agent_3/neighbors"   Neighbors, bridge -> agent
    names.clock                -> "/clock"                                 Clock, lockstep only
    names.state                -> "/paper_fig1_3fa2c1/state"               PoseArray, map frame

and in peer mode (`exchange: peer`), in place of `neighbors`:

    names.loc(3)               -> ".../agent_3/loc"     Localisation, bridge -> agent
    names.peer(3)              -> ".../agent_3/peer"    PeerState, agent -> channel (or children)
    names.heard(3)             -> ".../agent_3/heard"   PeerState, channel -> agent

`Ros2Node` is one node: its liveliness token, then one per publisher and subscription
(runtime/ros2_wire.py builds them), entity ids counted per session as rmw_zenoh counts
them per context, and publishers that put each sample with rmw_zenoh's attachment.
"""

from __future__ import annotations

import functools
import itertools
import os
import re
import time
from dataclasses import dataclass
from typing import Optional

from swarm.runtime import ros2_wire
from swarm.runtime.ros2_types import (
    CLOCK,
    LOCALISATION,
    NEIGHBORS,
    PEER_STATE,
    POSE_ARRAY,
    TWIST,
    RosType,
)

DOMAIN_ENV = "ROS_DOMAIN_ID"


def ros_name_of_run(run: str) -> str:
    """A run id as one ROS name token: `-` and `.` become `_`, runs of `_` one, a leading
    digit gets `r`, a trailing `_` goes ("paper-fig1-3fa2c1" -> "paper_fig1_3fa2c1")."""
    name = re.sub(r"_+", "_", re.sub(r"[^A-Za-z0-9_]", "_", run)).strip("_") or "run"
    if not name[0].isalpha():
        name = "r" + name
    return ros2_wire.check_ros_token(name, "run id as a ROS name")


def domain_from_env() -> int:
    """ROS_DOMAIN_ID, as rmw_zenoh reads it (0 when unset), or ValueError."""
    text = os.environ.get(DOMAIN_ENV, "").strip()
    if not text:
        return 0
    if not text.isdigit() or int(text) > 232:
        raise ValueError(f"{DOMAIN_ENV}={text!r}: must be an integer from 0 to 232")
    return int(text)


@dataclass(frozen=True)
class Ros2Names:
    run: str
    domain: int = 0

    @functools.cached_property  # every topic name starts with it: made once
    def namespace(self) -> str:
        return "/" + ros_name_of_run(self.run)

    def agent_namespace(self, agent: int) -> str:
        return f"{self.namespace}/agent_{agent}"

    def cmd_vel(self, agent: int) -> str:
        return f"{self.agent_namespace(agent)}/cmd_vel"

    def neighbors(self, agent: int) -> str:
        return f"{self.agent_namespace(agent)}/neighbors"

    def loc(self, agent: int) -> str:
        return f"{self.agent_namespace(agent)}/loc"

    def peer(self, agent: int) -> str:
        return f"{self.agent_namespace(agent)}/peer"

    def heard(self, agent: int) -> str:
        return f"{self.agent_namespace(agent)}/heard"

    clock = "/clock"
    bridge_node = "swarm_bridge"  # the bridge's node, `/<ns>/swarm_bridge`

    @property
    def state(self) -> str:
        return f"{self.namespace}/state"

    def key(self, topic: str, rtype: RosType) -> str:
        return ros2_wire.topic_key(self.domain, topic, rtype.dds_name, rtype.hash)

    def cmd_key(self, agent: int) -> str:
        return self.key(self.cmd_vel(agent), TWIST)

    def neighbors_key(self, agent: int) -> str:
        return self.key(self.neighbors(agent), NEIGHBORS)

    def loc_key(self, agent: int) -> str:
        return self.key(self.loc(agent), LOCALISATION)

    def peer_key(self, agent: int) -> str:
        return self.key(self.peer(agent), PEER_STATE)

    def heard_key(self, agent: int) -> str:
        return self.key(self.heard(agent), PEER_STATE)

    @property
    def every_peer(self) -> str:
        """Every agent's broadcast, of any type and hash (as `every_cmd_vel`)."""
        return f"{self.domain}/{self.namespace.strip('/')}/*/peer/*/*"

    @property
    def clock_key(self) -> str:
        return self.key(self.clock, CLOCK)

    @property
    def state_key(self) -> str:
        return self.key(self.state, POSE_ARRAY)

    @property
    def every_cmd_vel(self) -> str:
        """Every agent's cmd_vel, of any type and hash: the bridge sees what is wrong."""
        return f"{self.domain}/{self.namespace.strip('/')}/*/cmd_vel/*/*"

    def agent_of_topic(self, topic: str, leaf: str) -> Optional[int]:
        """3 for `<namespace>/agent_3/<leaf>`, else None."""
        head = self.namespace + "/agent_"
        if not (topic.startswith(head) and topic.endswith("/" + leaf)):
            return None
        digits = topic[len(head) : -len(leaf) - 1]
        if not digits.isdigit() or digits.startswith("0"):
            return None
        return int(digits)


class Ros2Publisher:
    """A zenoh publisher that puts each sample with rmw_zenoh's attachment: its sequence
    number (from 1), the wall-clock time in ns, and its entity's GID."""

    def __init__(self, zpub, gid: bytes):
        self._pub = zpub
        self._gid = gid
        self._seq = 0
        import zenoh

        self._zerror = zenoh.ZError

    def put(self, payload: bytes) -> None:
        self._seq += 1
        attachment = ros2_wire.encode_attachment(self._seq, time.time_ns(), self._gid)
        try:
            self._pub.put(payload, attachment=attachment)
        except self._zerror:
            pass  # a put that fails is a lost message; the receiver already copes with loss

    def undeclare(self) -> None:
        self._pub.undeclare()


class Ros2Node:
    """One node of the ROS graph on a zenoh session. Several nodes of one process share
    the session's entity counter (`counter`), as rmw_zenoh's nodes share their context's."""

    def __init__(self, session, names: Ros2Names, namespace: str, name: str, counter=None):
        self.session = session
        self.names = names
        self.namespace = namespace
        self.name = name
        self.zid = str(session.info.zid())
        self._ids = counter if counter is not None else itertools.count()
        self.nid = next(self._ids)
        self._tokens: list = []
        self._entities: list = []
        self._declare(self._entity(ros2_wire.NODE, self.nid))

    def _entity(self, kind: str, eid: int, topic=None, rtype: Optional[RosType] = None, qos=None):
        return ros2_wire.Entity(
            domain=self.names.domain,
            zid=self.zid,
            nid=self.nid,
            eid=eid,
            kind=kind,
            namespace=self.namespace,
            node=self.name,
            topic=topic,
            dds_type=None if rtype is None else rtype.dds_name,
            type_hash=None if rtype is None else rtype.hash,
            qos=(qos or ros2_wire.Qos()).chunk() if kind != ros2_wire.NODE else "",
        )

    def _declare(self, entity) -> None:
        self._tokens.append(self.session.liveliness().declare_token(entity.token()))
        self._entities.append(entity)

    def publisher(self, topic: str, rtype: RosType, qos=None, **options) -> Ros2Publisher:
        """The zenoh publisher first, then its token (a token means "declared")."""
        entity = self._entity(ros2_wire.PUBLISHER, next(self._ids), topic, rtype, qos)
        zpub = self.session.declare_publisher(self.names.key(topic, rtype), **options)
        self._declare(entity)
        return Ros2Publisher(zpub, entity.gid())

    def subscription_token(self, topic: str, rtype: RosType, qos=None) -> None:
        """The token of a subscription whose zenoh subscriber the caller declared already."""
        self._declare(self._entity(ros2_wire.SUBSCRIPTION, next(self._ids), topic, rtype, qos))

    @property
    def tokens(self) -> list[str]:
        return [entity.token() for entity in self._entities]

    def undeclare(self) -> None:  # as a zenoh entity is undeclared
        self.close()

    def close(self) -> None:
        import zenoh

        for token in reversed(self._tokens):
            try:
                token.undeclare()
            except zenoh.ZError:
                pass
        self._tokens = []
