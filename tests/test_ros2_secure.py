"""`--secure` on the ROS 2 face (docs/security.md, runtime/ros2_acl.py): the router's ACL
holds each identity to its own topics and liveliness tokens of rmw_zenoh's layout, checked
first on the rules themselves, then through a real secured router during a real run."""

from __future__ import annotations

import threading

import pytest
import zenoh
from test_secure import TRIANGLE, init, session_as, start_secured_router

import harness
from swarm.runtime import cdr, ros2_wire
from swarm.runtime.keys import Keys
from swarm.runtime.ros2_face import Ros2Names
from swarm.runtime.ros2_types import CLOCK, LOCALISATION, NEIGHBORS, PEER_STATE, TWIST
from swarm.runtime.secure import access_control

ZID = "1f2e3d4c5b6a79880123456789abcdef"


def _allowed(acl: dict, identity: str, flow: str, message: str) -> list[zenoh.KeyExpr]:
    (policy,) = [p for p in acl["policies"] if p["subjects"] == [identity]]
    return [
        zenoh.KeyExpr(key)
        for r in acl["rules"]
        if r["id"] in policy["rules"] and flow in r["flows"] and message in r["messages"]
        for key in r["key_exprs"]
    ]


def _passes(acl, identity, flow, message, key: str) -> bool:
    """zenoh's decision: some rule of the identity's includes the key expression."""
    return any(rule.includes(zenoh.KeyExpr(key)) for rule in _allowed(acl, identity, flow, message))


def _entity(names, namespace, kind, topic=None, rtype=None, node="swarm_agent"):
    return ros2_wire.Entity(
        domain=names.domain,
        zid=ZID,
        nid=0,
        eid=3,
        kind=kind,
        namespace=namespace,
        node=node,
        topic=topic,
        dds_type=None if rtype is None else rtype.dds_name,
        type_hash=None if rtype is None else rtype.hash,
        qos=ros2_wire.Qos().chunk() if kind != ros2_wire.NODE else "",
    ).token()


def test_the_acl_holds_each_ros2_node_to_its_own_topics_and_tokens():
    run = "paper-fig1"
    acl, names = access_control(Keys(run), [1, 2, 3, 4]), Ros2Names(run, domain=7)
    ns3 = names.agent_namespace(3)
    own_tokens = [
        _entity(names, ns3, ros2_wire.NODE),
        _entity(names, ns3, ros2_wire.PUBLISHER, names.cmd_vel(3), TWIST),
        _entity(names, ns3, ros2_wire.SUBSCRIPTION, names.neighbors(3), NEIGHBORS),
        _entity(names, ns3, ros2_wire.SUBSCRIPTION, names.clock, CLOCK, node="my_node"),
    ]
    for token in own_tokens:
        assert _passes(acl, "agent-3", "ingress", "liveliness_token", token), token
        assert not _passes(acl, "agent-4", "ingress", "liveliness_token", token), token
        assert not _passes(acl, "viewer", "ingress", "liveliness_token", token), token
    # agent 4 in its own namespace, but on agent 3's topics: what would make the bridge take
    # agent 3 as alive, or offer agent 3's commands
    ns4 = names.agent_namespace(4)
    for forged in (
        _entity(names, ns4, ros2_wire.SUBSCRIPTION, names.neighbors(3), NEIGHBORS),
        _entity(names, ns4, ros2_wire.PUBLISHER, names.cmd_vel(3), TWIST),
        _entity(names, names.namespace, ros2_wire.NODE, node="swarm_bridge"),
    ):
        assert not _passes(acl, "agent-4", "ingress", "liveliness_token", forged), forged
    assert _passes(acl, "bridge", "ingress", "liveliness_token", own_tokens[0]) is False
    bridge_node = _entity(names, names.namespace, ros2_wire.NODE, node=names.bridge_node)
    assert _passes(acl, "bridge", "ingress", "liveliness_token", bridge_node)

    cmd3, cmd3_other_type = names.cmd_key(3), names.key(names.cmd_vel(3), CLOCK)
    assert _passes(acl, "agent-3", "ingress", "put", cmd3)
    assert _passes(acl, "agent-3", "ingress", "put", cmd3_other_type)  # the bridge reports it
    assert not _passes(acl, "agent-4", "ingress", "put", cmd3)
    assert not _passes(acl, "agent-3", "ingress", "put", names.neighbors_key(3))
    assert not _passes(acl, "agent-3", "ingress", "put", names.clock_key)
    assert _passes(acl, "agent-3", "ingress", "declare_subscriber", names.neighbors_key(3))
    assert _passes(acl, "agent-3", "egress", "put", names.clock_key)
    assert not _passes(acl, "agent-4", "ingress", "declare_subscriber", names.neighbors_key(3))
    assert not _passes(acl, "agent-4", "egress", "put", names.neighbors_key(3))
    assert not _passes(acl, "agent-3", "egress", "put", names.state_key)
    for key in (names.neighbors_key(3), names.clock_key, names.state_key):
        assert _passes(acl, "bridge", "ingress", "put", key), key
    assert _passes(acl, "bridge", "ingress", "declare_subscriber", names.every_cmd_vel)
    assert _passes(acl, "bridge", "egress", "put", cmd3)
    graph = ros2_wire.liveliness_all(names.domain)
    for who in ("bridge", "agent-3"):
        assert _passes(acl, who, "ingress", "declare_liveliness_subscriber", graph)
    assert _passes(acl, "viewer", "egress", "put", names.state_key)
    assert not any(
        _passes(acl, "viewer", "ingress", message, key)
        for message in ("put", "liveliness_token")
        for key in (cmd3, names.state_key, own_tokens[0])
    )


def test_in_peer_mode_each_ros2_node_broadcasts_as_itself_and_hears_only_its_own():
    """Peer mode's topics (docs/ros2.md "Peer mode"): agent k puts only its own PeerState,
    subscribes only to its own Localisation and heard and (direct carriage) its parents'
    PeerState; only the bridge puts any loc or heard; tokens likewise."""
    run = "paper-fig1"
    parents = {1: [], 2: [1], 3: [1, 2], 4: [2, 3]}
    acl = access_control(Keys(run), [1, 2, 3, 4], parents)
    names = Ros2Names(run, domain=7)
    ns3, ns4 = names.agent_namespace(3), names.agent_namespace(4)
    assert _passes(acl, "agent-3", "ingress", "put", names.peer_key(3))
    for other in (1, 2, 4):
        assert not _passes(acl, "agent-3", "ingress", "put", names.peer_key(other)), other
    for key in (names.loc_key(3), names.heard_key(3), names.loc_key(4), names.heard_key(4)):
        assert not _passes(acl, "agent-3", "ingress", "put", key), key
        assert _passes(acl, "bridge", "ingress", "put", key), key
        assert not _passes(acl, "viewer", "ingress", "put", key), key
    heard3 = [names.loc_key(3), names.heard_key(3), names.peer_key(1), names.peer_key(2)]
    for key in heard3:
        for flow, message in (("ingress", "declare_subscriber"), ("egress", "put")):
            assert _passes(acl, "agent-3", flow, message, key), (key, flow)
    for key in (names.loc_key(4), names.heard_key(4), names.peer_key(4), names.loc_key(1)):
        for flow, message in (("ingress", "declare_subscriber"), ("egress", "put")):
            assert not _passes(acl, "agent-3", flow, message, key), (key, flow)
    assert not _passes(acl, "agent-4", "egress", "put", names.peer_key(1))  # not its parent
    assert _passes(acl, "bridge", "egress", "put", names.peer_key(4))
    assert _passes(acl, "bridge", "ingress", "declare_subscriber", names.every_peer)
    assert not _passes(acl, "viewer", "egress", "put", names.peer_key(3))
    own = [
        _entity(names, ns3, ros2_wire.PUBLISHER, names.peer(3), PEER_STATE),
        _entity(names, ns3, ros2_wire.SUBSCRIPTION, names.loc(3), LOCALISATION),
        _entity(names, ns3, ros2_wire.SUBSCRIPTION, names.heard(3), PEER_STATE),
        _entity(names, ns3, ros2_wire.SUBSCRIPTION, names.peer(1), PEER_STATE),
        _entity(names, ns3, ros2_wire.SUBSCRIPTION, names.peer(2), PEER_STATE),
    ]
    for token in own:
        assert _passes(acl, "agent-3", "ingress", "liveliness_token", token), token
        assert not _passes(acl, "agent-4", "ingress", "liveliness_token", token), token
    for forged in (  # agent 4, from its own namespace, as 3's broadcaster or 3's fix's reader
        _entity(names, ns4, ros2_wire.PUBLISHER, names.peer(3), PEER_STATE),
        _entity(names, ns4, ros2_wire.SUBSCRIPTION, names.loc(3), LOCALISATION),
        _entity(names, ns4, ros2_wire.SUBSCRIPTION, names.peer(1), PEER_STATE),
        _entity(names, ns4, ros2_wire.PUBLISHER, names.heard(4), PEER_STATE),
    ):
        assert not _passes(acl, "agent-4", "ingress", "liveliness_token", forged), forged


class RosForger:
    """A client logged in as agent 2 (a child of 1, a parent of 3) that, at every /clock,
    puts a Twist on agent 3's cmd_vel and a well-formed PeerState as agent 1 on agent 1's
    `peer`, fresh and of the seq agent 1's next broadcast will have (a receiver that got it
    would hold it first, and ignore agent 1's own of that seq), and that
    declares the tokens of agent 3's `loc` subscription (by which the bridge takes agent 3
    as alive in peer mode) and of agent 3's cmd_vel and agent 1's peer publishers. It
    listens to its parent 1's broadcasts (its right: the control) and to agent 3's fix (not
    its own). Its own node, in its own namespace, is its right too."""

    U = (42.0, -42.0)

    def __init__(self, directory, endpoint: str, names: Ros2Names, rate_hz: float = 50.0):
        self.session = session_as(directory, "agent-2", endpoint)
        self.rate_hz = rate_hz
        self.zid = str(self.session.info.zid())
        self.sent = 0
        self.heard = {"parent_peer": 0, "other_loc": 0}
        self.lock = threading.Lock()
        self.twist = cdr.encode_twist(*self.U)
        self.key, self.peer_key = names.cmd_key(3), names.peer_key(1)
        attachment = ros2_wire.encode_attachment(1, 1, bytes(16))
        self.attachment = attachment
        liveliness = self.session.liveliness()
        ns2 = names.agent_namespace(2)
        self.own = ros2_wire.Entity(0, self.zid, 90, 90, ros2_wire.NODE, ns2, "forger").token()
        self.forged = [
            ros2_wire.Entity(
                0, self.zid, 90, 91 + i, kind, ns2, "forger", "/", topic, rtype.dds_name,
                rtype.hash, ros2_wire.Qos().chunk(),
            ).token()
            for i, (kind, topic, rtype) in enumerate(
                [
                    (ros2_wire.SUBSCRIPTION, names.loc(3), LOCALISATION),
                    (ros2_wire.PUBLISHER, names.cmd_vel(3), TWIST),
                    (ros2_wire.PUBLISHER, names.peer(1), PEER_STATE),
                ]
            )
        ]  # fmt: skip
        self.tokens = [liveliness.declare_token(t) for t in (self.own, *self.forged)]
        self.session.declare_subscriber(names.clock_key, self.on_clock)
        self.session.declare_subscriber(names.peer_key(1), lambda _: self.count("parent_peer"))
        self.session.declare_subscriber(names.loc_key(3), lambda _: self.count("other_loc"))

    def count(self, what: str) -> None:
        with self.lock:
            self.heard[what] += 1

    def on_clock(self, sample) -> None:
        t = cdr.seconds_of(*cdr.decode_clock(sample.payload.to_bytes()))
        with self.lock:
            self.sent += 1
        tick = round(t * self.rate_hz)  # agent 1 broadcasts seq `tick` now, `tick + 1` next
        forged = cdr.encode_peer_state(1, tick + 1, t + 1 / self.rate_hz, *self.U)
        self.session.put(self.peer_key, forged, attachment=self.attachment)
        self.session.put(self.key, self.twist, attachment=self.attachment)

    def close(self) -> None:
        self.session.close()


@pytest.mark.network
@pytest.mark.slow
@pytest.mark.timeout(120)
def test_a_secured_ros2_peer_run_converges_while_agent_2_cannot_speak_for_1_or_3(tmp_path):
    """`swarm bridge --ros2 --secure` and `swarm host --ros2 --secure` (one session per
    agent) in peer mode with direct carriage through a real secured router; a client logged
    in as agent 2 forges agent 3's Twists, agent 1's broadcasts and their tokens all along,
    and a viewer watches the graph and the state."""
    import yaml

    config = tmp_path / "triangle-peer.yaml"
    data = yaml.safe_load(TRIANGLE.read_text())
    config.write_text(yaml.safe_dump(dict(data, exchange="peer", peer_carriage="direct")))
    out = tmp_path / "secure"
    init(config, out)
    names = Ros2Names("triangle")
    record = tmp_path / "run.mcap"
    router, endpoint = start_secured_router(out)
    forger = RosForger(out, endpoint, names)
    viewer = session_as(out, "viewer", endpoint)
    seen: list[str] = []
    states: list[bytes] = []
    viewer.liveliness().declare_subscriber(
        ros2_wire.liveliness_all(0), lambda s: seen.append(str(s.key_expr)), history=True
    )
    viewer.declare_subscriber(names.state_key, lambda s: states.append(s.payload.to_bytes()))
    common = ("--secure", out, "--connect", endpoint, "--lockstep", "--ros2")
    bridge = harness.swarm(
        "bridge", config, *common, "--until-converged", "--record", record, "--jsonl",
        "--lockstep-timeout", "10", timeout=90,
    )  # fmt: skip
    bridge.wait_for_line(lambda line: '"ready"' in line, timeout=30)
    host = harness.swarm("host", config, "--ids", "1-3", *common, timeout=90)
    try:
        bridge.wait_for_line(lambda line: '"finished"' in line, timeout=60)
        host.terminate()
        code = bridge.wait(30)
    finally:
        forger.close()
        viewer.close()
        router.terminate()
    import json

    events = [json.loads(line) for line in bridge.stdout.splitlines() if line.startswith("{")]
    verdict = [e for e in events if e["event"] == "verdict"][0]["verdict"]
    assert code == 0 and verdict["converged"], (verdict.get("stopped_by"), bridge.stderr)
    assert forger.sent > 20  # the forger heard /clock all along: it was logged in
    assert all(row["malformed"] == 0 for row in verdict["per_agent"].values())
    peer = verdict["peer"]
    assert peer["carriage"] == "direct" and peer["broadcasts"] > 0 and peer["malformed"] == 0
    from test_ros2_network import messages

    recorded = messages(record, names.namespace)
    twists = recorded[names.cmd_vel(3)]
    assert twists and all(cdr.decode_twist(d)[:2] != RosForger.U for _s, _c, d in twists)
    # what the bridge heard go by on agent 1's `peer` (it subscribes to every one): agent 1's
    # own broadcasts only, none of the forger's
    broadcasts = [cdr.decode_peer_state(d) for _s, _c, d in recorded[names.peer(1)]]
    forged = [b for b in broadcasts if b[3:] == RosForger.U]
    assert len(broadcasts) > 20 and forged == [], (len(broadcasts), forged[:3])
    assert forger.heard["parent_peer"] > 20 and forger.heard["other_loc"] == 0, forger.heard
    # the graph: the run's nodes and the forger's own node, none of its forged entities
    assert forger.own in seen
    assert not set(forger.forged) & set(seen)
    run_entities = [ros2_wire.parse_token(t) for t in seen if forger.zid not in t]
    topics = {e.topic for e in run_entities if e is not None and e.topic}
    assert {names.loc(3), names.peer(1), names.cmd_vel(3), names.clock, names.state} <= topics
    assert states and len(states[-1]) == len(cdr.PoseArrayEncoder([1, 2, 3]).encode(0.0, [0.0] * 6))
