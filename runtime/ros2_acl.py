"""The ROS 2 face's key expressions in the router's ACL (`--secure --ros2`, docs/security.md).

A secured run's router checks every message by key (runtime/secure.py). On the ROS 2 face
(docs/ros2.md) the keys are rmw_zenoh's, not `swarm/<run>/...`: topic keys
`<domain>/<topic>/<dds type>/<type hash>` and liveliness tokens
`@ros2_lv/<domain>/<zid>/<nid>/<eid>/<kind>/<enclave>/<namespace>/<node>[/<topic>/...]`.
The rules here hold each identity to its own part of the ROS graph as the JSON rules
hold it to its own keys:

- the domain, the session id (zid), node and entity ids, the enclave and the node's name
  are free (`*`): they are the process's to choose, and none of them says whose an entity is;
- the node's namespace and the topic are fixed: agent k's node lives in `/<ns>/agent_k`
  and may only publish its own `cmd_vel` and subscribe to its own `neighbors` and
  `/clock`. So agent 4 cannot put a Twist on agent 3's `cmd_vel`, nor declare the
  `neighbors` subscription by which the bridge takes agent 3 as alive;
- peer mode (`exchange: peer`, docs/ros2.md "Peer mode") as the JSON face's peer keys
  (runtime/secure.py): agent k publishes only its own `peer` (PeerState), subscribes
  only to its own `loc` (only the bridge publishes any `loc`) and `heard` (only the
  bridge's channel publishes any `heard`) and to its parents' `peer` (direct carriage),
  and declares tokens for those entities only. The rules are always written: the
  exchange is a run flag (`--exchange peer`), not fixed when the directory is made;
- a topic's type and hash are free on agent k's own topics (`*/*`): a node of another
  type on its own topic is then reported by the bridge as in an unsecured run, not
  silently dropped by the router;
- every identity may watch the graph (`@ros2_lv/<domain>/**`): an rmw_zenoh node reads it
  when its context starts (a viewer's `ros2 topic echo` too), and it names topics, no data.

Pure functions of the run id: no zenoh.
"""

from __future__ import annotations

from typing import Iterable

from swarm.runtime import ros2_wire
from swarm.runtime.ros2_face import Ros2Names

ANY_DOMAIN = "*"


def _ns(names: Ros2Names) -> str:
    return names.namespace.strip("/")


def _topic(names: Ros2Names, topic: str) -> str:
    """A topic of any type and hash, in any domain."""
    return f"{ANY_DOMAIN}/{topic.strip('/')}/*/*"


def _token(namespace: str, kind: str, topic: str | None = None, node: str = "*") -> str:
    """Tokens of `kind` of a node in `namespace` (any node name unless given) on `topic`."""
    head = f"{ros2_wire.ADMIN_SPACE}/{ANY_DOMAIN}/*/*/*/{kind}/*/{ros2_wire.mangle(namespace)}"
    head += f"/{node}"
    return head if topic is None else f"{head}/{ros2_wire.mangle(topic)}/**"


def graph(names: Ros2Names) -> str:
    """Every token of every domain: what a graph cache watches."""
    return f"{ros2_wire.ADMIN_SPACE}/{ANY_DOMAIN}/**"


def every_cmd_vel(names: Ros2Names) -> str:
    return f"{ANY_DOMAIN}/{_ns(names)}/*/cmd_vel/*/*"


def every_neighbors(names: Ros2Names) -> str:
    return f"{ANY_DOMAIN}/{_ns(names)}/*/neighbors/*/*"


def _every(names: Ros2Names, leaf: str) -> str:
    """Every agent's topic `leaf`, of any type and hash, in any domain."""
    return f"{ANY_DOMAIN}/{_ns(names)}/*/{leaf}/*/*"


# In every directory made since peer mode's ROS 2 rules: how an older one is told apart
# (tools/deploy/credentials.py); the JSON face's keys (`swarm/<run>/agent/*/loc`) differ.
PEER_RULES_MARK = "/*/loc/*/*"


def clock(names: Ros2Names) -> str:
    return _topic(names, names.clock)


def state(names: Ros2Names) -> str:
    return _topic(names, names.state)


def agent_puts(names: Ros2Names, agent: int) -> list[str]:
    """Its Twist; peer mode: its own broadcast."""
    return [_topic(names, names.cmd_vel(agent)), _topic(names, names.peer(agent))]


def _heard_topics(names: Ros2Names, agent: int, parents: Iterable[int]) -> list[str]:
    """Peer mode: its own fix, what the channel hands it, its parents' broadcasts."""
    return [names.loc(agent), names.heard(agent), *map(names.peer, parents)]


def agent_subscribes(names: Ros2Names, agent: int, parents: Iterable[int] = ()) -> list[str]:
    """Its measurement and /clock; peer mode: its fix, its channel, its parents' `peer`."""
    heard = [_topic(names, topic) for topic in _heard_topics(names, agent, parents)]
    return [_topic(names, names.neighbors(agent)), clock(names), *heard]


def agent_tokens(names: Ros2Names, agent: int, parents: Iterable[int] = ()) -> list[str]:
    """Its node, its publishers (cmd_vel; peer mode: peer) and its subscriptions (neighbors,
    /clock; peer mode: loc, heard and its parents' peer)."""
    namespace = names.agent_namespace(agent)
    subscriptions = [names.neighbors(agent), names.clock, *_heard_topics(names, agent, parents)]
    return [
        _token(namespace, ros2_wire.NODE),
        _token(namespace, ros2_wire.PUBLISHER, names.cmd_vel(agent)),
        _token(namespace, ros2_wire.PUBLISHER, names.peer(agent)),
        *(_token(namespace, ros2_wire.SUBSCRIPTION, topic) for topic in subscriptions),
    ]


def bridge_puts(names: Ros2Names) -> list[str]:
    """Every neighbors, /clock, the state; peer mode: every loc and heard."""
    every = [_every(names, "loc"), _every(names, "heard")]
    return [every_neighbors(names), clock(names), state(names), *every]


def bridge_subscribes(names: Ros2Names) -> list[str]:
    """Every cmd_vel; peer mode: every broadcast (the channel's input, or counted going by)."""
    return [every_cmd_vel(names), _every(names, "peer")]


def bridge_tokens(names: Ros2Names) -> list[str]:
    """Every entity of the bridge's own node (`/<ns>/swarm_bridge`)."""
    prefix = f"{ros2_wire.ADMIN_SPACE}/{ANY_DOMAIN}/*/*/*/*/*/{ros2_wire.mangle(names.namespace)}"
    return [f"{prefix}/{names.bridge_node}/**"]


def viewer_subscribes(names: Ros2Names) -> list[str]:
    return [state(names)]


def everything(names: Ros2Names) -> list[str]:
    """The run's whole ROS 2 face: what a link between routers carries."""
    return [f"{ANY_DOMAIN}/{_ns(names)}/**", clock(names), graph(names)]
