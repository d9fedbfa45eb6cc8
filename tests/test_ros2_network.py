"""The ROS 2 face over real processes and real zenoh (docs/ros2.md): a `--ros2` lockstep run
is the JSON run to the bit, zenoh-ros2-sdk finds our topics with their types, an agent
written with zenoh-ros2-sdk takes agents 4-6 of the paper formation, and what gets the
face wrong is reported line by line while the run goes on."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

import harness
from lockstep_compare import assert_same_states

pytest.importorskip("rosbags")
pytestmark = pytest.mark.network

ROOT = Path(__file__).resolve().parents[1]
TRIANGLE = str(ROOT / "configs/triangle.yaml")
PAPER = str(ROOT / "configs/paper-fig1.yaml")
SDK_AGENT = (
    f"{sys.executable} {ROOT / 'examples/ros2_sdk_agent/agent.py'} --id {{id}} "
    "--namespace {ros_namespace} --connect {connect} --config {config} --lockstep {lockstep}"
)


def messages(path, topic_prefix: str = "") -> dict:
    from mcap.reader import make_reader

    out: dict = {}
    with open(path, "rb") as handle:
        for schema, channel, message in make_reader(handle).iter_messages():
            if channel.topic.startswith(topic_prefix):
                out.setdefault(channel.topic, []).append((schema, channel, bytes(message.data)))
    return out


def register_schema(store, schema, type_name: str) -> None:
    """A recorded `ros2msg` schema's types into a rosbags type store: the type's own .msg,
    then each type it uses after a line of `=` (rosbag2's layout), from the schema alone."""
    from rosbags.typesys import get_types_from_msg

    chunks = schema.data.decode().split("=" * 80 + "\n")
    store.register(get_types_from_msg(chunks[0], type_name))
    for chunk in chunks[1:]:
        head, body = chunk.split("\n", 1)
        package, base = head.removeprefix("MSG: ").split("/")
        store.register(get_types_from_msg(body, f"{package}/msg/{base}"))


def run_up(*args, timeout=150):
    return harness.run_swarm("up", *args, "--json", timeout=timeout)


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_a_ros2_lockstep_run_records_the_json_runs_state_and_its_cdr(tmp_path):
    from rosbags.typesys import Stores, get_typestore

    ros, ours = tmp_path / "ros2.mcap", tmp_path / "json.mcap"
    common = (TRIANGLE, "--lockstep", "--until-converged", "--duration", "20", "--run", "tri-x")
    # agents 1 and 2-3 in two `swarm host --ros2` processes: three nodes, two sessions (the
    # SDK's test below runs ours one process each)
    result = run_up(*common, "--record", ros, "--ros2", "--hosts", "2")
    assert result.returncode == 0, result.stderr
    assert json.loads(result.stdout.strip().splitlines()[-1])["converged"]
    assert run_up(*common, "--record", ours).returncode == 0
    assert_same_states(ros, ours, "ROS 2 agents against ours")

    recorded = messages(ros, "/")
    store = get_typestore(Stores.EMPTY)
    expected = {
        "/clock": "rosgraph_msgs/msg/Clock",
        "/tri_x/state": "geometry_msgs/msg/PoseArray",
        "/tri_x/agent_3/neighbors": "swarm_interfaces/msg/Neighbors",
        "/tri_x/agent_3/cmd_vel": "geometry_msgs/msg/Twist",
    }
    for topic, type_name in expected.items():
        schema, channel, data = recorded[topic][-1]
        assert (schema.name, schema.encoding, channel.message_encoding) == (
            type_name,
            "ros2msg",
            "cdr",
        )
        # the schema alone is enough to read the message (as ros2 bag and Foxglove do)
        register_schema(store, schema, type_name)
        store.deserialize_cdr(data, type_name)
    last = store.deserialize_cdr(
        recorded["/tri_x/agent_3/neighbors"][-1][2], expected["/tri_x/agent_3/neighbors"]
    )
    assert sorted(int(i) for i in last.ids) == [1, 2] and last.header.frame_id == "agent_3"
    # one Twist answered each tick the agent was measured at
    assert len(recorded["/tri_x/agent_3/cmd_vel"]) == len(recorded["/clock"])


@pytest.mark.slow
@pytest.mark.timeout(400)
def test_an_agent_written_with_zenoh_ros2_sdk_takes_agents_4_to_6(tmp_path):
    pytest.importorskip("zenoh_ros2_sdk")
    record, ours = tmp_path / "sdk.mcap", tmp_path / "ours.mcap"
    common = (PAPER, "--lockstep", "--until-converged")
    result = run_up(*common, "--record", record, "--ros2", "--agent-cmd-for", f"4,5,6={SDK_AGENT}")
    verdict = json.loads(result.stdout.strip().splitlines()[-1])
    assert result.returncode == 0 and verdict["converged"], result.stderr
    for agent in ("4", "5", "6"):  # it answered every tick, as ours did
        row = verdict["per_agent"][agent]
        assert row["alive"] and row["deaths"] == 0 and row["malformed"] == 0
    assert run_up(*common, "--record", ours).returncode == 0
    assert_same_states(record, ours, "ROS 2 agents against ours")


DISCOVER = """
import json, sys
from zenoh_ros2_sdk import get_topic_names_and_types
print(json.dumps(get_topic_names_and_types(router_port=int(sys.argv[1]), timeout=2.0)))
"""


@pytest.mark.timeout(120)
def test_zenoh_ros2_sdks_discovery_lists_our_topics_with_their_types(tmp_path):
    pytest.importorskip("zenoh_ros2_sdk")
    port = harness.free_port()
    bridge = harness.swarm(
        "bridge",
        TRIANGLE,
        "--ros2",
        "--lockstep",
        "--run",
        "disc",
        "--listen",
        f"tcp/127.0.0.1:{port}",
        "--start-timeout",
        "60",
    )
    try:
        assert bridge.wait_for_line(
            lambda line: "listening on" in line, timeout=60, stream="stderr"
        ), bridge.stderr
        out = harness.spawn([sys.executable, "-c", DISCOVER, str(port)], cwd=tmp_path)
        assert out.wait(60) == 0, out.stderr
        topics = dict(json.loads(out.stdout.strip().splitlines()[-1]))
    finally:
        bridge.stop(5)
    assert topics["/clock"] == ["rosgraph_msgs/msg/Clock"]
    assert topics["/disc/state"] == ["geometry_msgs/msg/PoseArray"]
    for agent in (1, 2, 3):
        assert topics[f"/disc/agent_{agent}/neighbors"] == ["swarm_interfaces/msg/Neighbors"]
        assert topics[f"/disc/agent_{agent}/cmd_vel"] == ["geometry_msgs/msg/Twist"]


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_what_gets_the_face_wrong_is_one_line_each_and_the_run_goes_on(tmp_path):
    rogue = (
        f"{sys.executable} {ROOT / 'tests/ros2_rogue.py'} {{connect}} {{run}} {{id}} -- "
        f"{' '.join(harness.SWARM)} agent {{config}} --id {{id}} --run {{run}} "
        "--connect {connect} --lockstep --ros2"
    )
    result = run_up(
        TRIANGLE,
        "--lockstep",
        "--until-converged",
        "--duration",
        "20",
        "--ros2",
        "--run",
        "rogue",
        "--agent-cmd-for",
        f"3={rogue}",
    )
    verdict = json.loads(result.stdout.strip().splitlines()[-1])
    assert result.returncode == 0 and verdict["converged"], result.stderr
    lines = [line for line in result.stderr.splitlines() if line.startswith("up: ros2: ")]
    wrong_type = [line for line in lines if "geometry_msgs/msg/Vector3 on" in line]
    undecodable = [line for line in lines if "not CDR of a geometry_msgs/msg/Twist" in line]
    incompatible = [line for line in lines if "incompatible type on topic" in line]
    assert len(wrong_type) == len(undecodable) == len(incompatible) == 1, lines
    assert "RIHS01_" + "ab" * 32 in incompatible[0]
    # the rogue's puts came before the run (which starts afresh); the agent it became
    # answered every tick
    row = verdict["per_agent"]["3"]
    assert row["alive"] and row["deaths"] == 0


@pytest.mark.slow
@pytest.mark.timeout(200)
def test_a_lockstep_ros2_peer_run_equals_the_peer_twin_and_records_its_cdr(tmp_path):
    """Peer mode on the face (`--ros2 --exchange peer`): fixes on `loc`, broadcasts on
    `peer`, the channel's deliveries (here with loss and a delay) on `heard`, all CDR of
    our package's types; the run equals the peer twin bit for bit, and what is recorded on
    `heard` is what the channel delivered, decoded by rosbags."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore
    from test_exchange_network import FOUR, PEER_FAULTS, _first_difference, _run

    from swarm.formation.twin import run_twin
    from swarm.runtime import ros2_types

    data = dict(FOUR, exchange="peer", faults=PEER_FAULTS["iid_loss"])
    verdict, run, record = _run(tmp_path, data, 1, 1.0, "--ros2")
    problem = _first_difference(run, run_twin([run.config], 1.0, seeds=[1]))
    assert problem is None, problem
    assert verdict["peer"]["malformed"] == 0 and verdict["peer"]["broadcasts"] == 4 * 50

    store = get_typestore(Stores.ROS2_JAZZY)
    for rtype in ros2_types.OWN_TYPES:
        store.register(get_types_from_msg(rtype.msg, rtype.name))
    # the run id is the config's name and a suffix of swarm up's: /four_peer_<suffix>/...
    recorded = {
        topic.split("/", 2)[2]: found
        for topic, found in messages(record, "/four_peer").items()
        if topic.count("/") == 3
    }
    loc = [store.deserialize_cdr(d, s.name) for s, _c, d in recorded["agent_4/loc"]]
    assert [m.seq for m in loc] == list(range(50))
    heard = [store.deserialize_cdr(d, s.name) for s, _c, d in recorded["agent_4/heard"]]
    peer_records = [json.loads(d) for _s, _c, d in messages(record, "/peer")["/peer"]]
    delivered = [
        (p["id"], p["seq"], tuple(p["p"]))
        for p in peer_records
        if p["to"] == 4 and p["delivered_at"] is not None
    ]
    assert 0 < len(heard) < 2 * 50  # parents 2 and 3, less what the loss took
    ours = [(int(m.id), int(m.seq), (m.position.x, m.position.y)) for m in heard]
    assert sorted(ours) == sorted(delivered)  # (the recording keeps no order across topics)
    assert len(recorded["agent_2/peer"]) == 50


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_conformance_on_the_face_passes_our_agent_and_names_each_broken_ones_mistake(tmp_path):
    """`swarm conformance --ros2`, the kits side by side (tests/test_conformance.py's pool):

    - our agent (`swarm agent --ros2`, agent 3) passes every rule, none skipped, in both
      modes: the wall clock's read from the attachments (tools/conformance/ros2_wall.py);
    - on a peer config with direct carriage (the kit speaks for each parent on its own
      `peer`; tools/conformance/ros2_peer.py) it passes every peer check in both modes;
    - with the area term's sign flipped, on a peer config with the simulated channel (the
      kit's broadcasts on its `heard`), in lockstep, it fails `law-area` alone;
    - with `--misbehave world-frame` (agent/misbehave.py: the world positions from the
      PoseArray on /<ns>/state), in lockstep, it fails `own-frame` alone;
    - the zenoh-ros2-sdk agent with one mistake (tests/broken_agents.py: a Twist for every
      measurement, however fast), on the wall clock, fails `throttle`, judged by its
      attachments' source timestamps, and passes the other wall-clock rules read from them
      (its `handshake` fails too: zenoh-ros2-sdk declares a subscription's token first,
      docs/ros2.md)."""
    import importlib.util

    import broken_agents
    from test_conformance import OURS, check_conformant, peer_config, side_by_side

    ours, lockstep = [*OURS, "--ros2"], ("--ros2", "--mode", "lockstep")
    sdk = importlib.util.find_spec("zenoh_ros2_sdk") is not None
    no_throttle = [sys.executable, str(ROOT / "tests/broken_agents.py"), "ros2-no-throttle"]
    runs = {  # the longest first, so that the pool ends together
        "ours, peer": ((3, ours, "--ros2"), {"config": peer_config(tmp_path, "direct")}),
        "ours": ((3, ours, "--ros2"), {}),
        **(
            {"ros2-no-throttle": ((3, [*no_throttle, *SDK_AGENT.split()[2:]], "--ros2", "--mode", "wall"), {})}
            if sdk
            else {}
        ),
        "flip-area, peer": ((3, [*ours, "--misbehave", "flip-area"], *lockstep), {"config": peer_config(tmp_path)}),
        "world-frame": ((3, [*ours, "--misbehave", "world-frame"], *lockstep), {}),
    }  # fmt: skip
    reports = side_by_side(runs, workers=3)

    def failed(name: str) -> set[str]:
        code, report = reports[name]
        assert code == 1 and not report["passed"], name
        return {c["name"] for c in report["checks"] if c["result"] == "fail"}

    code, report = reports["ours"]
    assert code == 0 and report["passed"], report["checks"]
    assert {c["result"] for c in report["checks"]} == {"pass"}, report["checks"]
    code, report = reports["ours, peer"]
    check_conformant("ours, peer", code, report)
    detail = {c["name"]: c["detail"] for c in report["checks"]}
    assert "each its fix's" in detail["peer-publish"], detail["peer-publish"]  # (the face's)
    assert "source timestamps" in detail["throttle"], detail["throttle"]
    assert failed("flip-area, peer") == {"law-area"}, reports["flip-area, peer"]
    assert failed("world-frame") == {"own-frame"}, reports["world-frame"]
    if not sdk:
        pytest.skip(
            "zenoh_ros2_sdk is not installed: the SDK agent's kit did not run (the rest passed)"
        )
    checks = {c["name"]: c for c in reports["ros2-no-throttle"][1]["checks"]}
    mistake = broken_agents.ROS2_MISTAKES["ros2-no-throttle"][0]
    assert checks[mistake]["result"] == "fail", checks
    assert "three Twists" in checks[mistake]["detail"], checks[mistake]
    for name in ("newest", "wall-stamps", "restart", "wall-clock", "stale", "waiting", "shutdown"):
        assert checks[name]["result"] == "pass", checks[name]
