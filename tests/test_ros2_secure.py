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
from swarm.runtime.ros2_types import CLOCK, NEIGHBORS, TWIST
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


class RosForger:
    """A client logged in as agent 2 that answers every /clock with a Twist on agent 3's
    cmd_vel, and declares the tokens of agent 3's neighbors subscription and cmd_vel
    publisher (its own node's, in its own namespace, is its right: the control)."""

    U = (42.0, -42.0)

    def __init__(self, directory, endpoint: str, names: Ros2Names):
        self.session = session_as(directory, "agent-2", endpoint)
        self.zid = str(self.session.info.zid())
        self.sent = 0
        self.lock = threading.Lock()
        self.twist = cdr.encode_twist(*self.U)
        self.key = names.cmd_key(3)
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
                    (ros2_wire.SUBSCRIPTION, names.neighbors(3), NEIGHBORS),
                    (ros2_wire.PUBLISHER, names.cmd_vel(3), TWIST),
                ]
            )
        ]  # fmt: skip
        self.tokens = [liveliness.declare_token(t) for t in (self.own, *self.forged)]
        self.session.declare_subscriber(names.clock_key, self.on_clock)

    def on_clock(self, sample) -> None:
        self.session.put(self.key, self.twist, attachment=self.attachment)
        with self.lock:
            self.sent += 1

    def close(self) -> None:
        self.session.close()


@pytest.mark.network
@pytest.mark.slow
@pytest.mark.timeout(120)
def test_a_secured_ros2_run_converges_while_agent_2_cannot_speak_for_agent_3(tmp_path):
    """`swarm bridge --ros2 --secure` and `swarm host --ros2 --secure` (one session per
    agent) through a real secured router; a client logged in as agent 2 forges agent 3's
    Twists and tokens all along, and a viewer watches the graph and the state."""
    out = tmp_path / "secure"
    init(TRIANGLE, out)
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
        "bridge", TRIANGLE, *common, "--until-converged", "--record", record, "--jsonl",
        "--lockstep-timeout", "10", timeout=90,
    )  # fmt: skip
    bridge.wait_for_line(lambda line: '"ready"' in line, timeout=30)
    host = harness.swarm("host", TRIANGLE, "--ids", "1-3", *common, timeout=90)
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
    from test_ros2_network import messages

    twists = messages(record, names.cmd_vel(3))[names.cmd_vel(3)]
    assert twists and all(cdr.decode_twist(d)[:2] != RosForger.U for _s, _c, d in twists)
    # the graph: the run's nodes and the forger's own node, none of its forged entities
    assert forger.own in seen
    assert not set(forger.forged) & set(seen)
    run_entities = [ros2_wire.parse_token(t) for t in seen if forger.zid not in t]
    topics = {e.topic for e in run_entities if e is not None and e.topic}
    assert {names.neighbors(3), names.cmd_vel(3), names.clock, names.state} <= topics
    assert states and len(states[-1]) == len(cdr.PoseArrayEncoder([1, 2, 3]).encode(0.0, [0.0] * 6))
