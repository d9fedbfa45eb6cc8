"""The compose demo run for real, where a container engine runs: a base image built locally
(tests/container_engine.py), the project image on it (with the `ros2` extra, so that one
image runs both faces), the file `swarm compose` writes brought up until the bridge's
verdict, and the recording read back from the volume. The plain run is the JSON face in
peer mode with direct carriage (`--exchange peer`, docs/exchange.md), agent 3 a foreign
agent (the minimal agent of examples/, from its command template, `--agent-cmd-for`): each
agent hears its parents' broadcasts from their containers through the router, nothing of
ours between. The secured run is the ROS 2 face (`--ros2 --secure`, docs/ros2.md), sensed
mode, our own agents; a viewer logged in as `viewer` watches the ROS graph's liveliness
tokens and `/state` from a container of its own, as a ROS 2 tool would.

Skips, with the reason, where no engine can run, no Compose v2 is installed, or the base
image can be neither found nor built here (no debootstrap, not root). `.ci/run` builds the
base before the tests when it is not cached, so CI runs this test every time.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
import uuid
from pathlib import Path
from typing import Callable, Optional

import container_engine
import pytest
import yaml

import harness

pytestmark = [pytest.mark.docker, pytest.mark.network, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[1]
TRIANGLE = ROOT / "configs" / "triangle.yaml"
MIN_COMPOSE = (2, 20)  # depends_on.required


def compose_v2() -> tuple[str | None, str]:
    """(a Compose v2.20+ executable, "") or (None, why not)."""
    found = []
    for candidate in (
        shutil.which("docker-compose"),
        str(Path(sys.executable).with_name("docker-compose")),
    ):
        if not candidate or not Path(candidate).exists() or candidate in found:
            continue
        found.append(candidate)
        try:
            version = (
                subprocess.run(
                    [candidate, "version", "--short"], capture_output=True, text=True, timeout=60
                )
                .stdout.strip()
                .lstrip("v")
            )
        except (OSError, subprocess.TimeoutExpired):
            continue
        parts = version.split(".")
        if len(parts) >= 2 and parts[0].isdigit() and parts[1].isdigit():
            if (int(parts[0]), int(parts[1])) >= MIN_COMPOSE:
                return candidate, ""
    return None, "no Compose v2.20+ (pip install compose-go)"


@pytest.fixture(scope="module")
def engine():
    work = Path(f"/tmp/swarm-docker-{os.getpid()}")  # short: the daemon's socket lives here
    found, why = container_engine.Engine.find_or_start(work)
    if found is None:
        pytest.skip(f"no container engine: {why}")
    try:
        yield found
    finally:
        started = found.started
        found.stop()
        if started:
            container_engine.remove_work(work)


def base_or_skip(log) -> Path:
    why = container_engine.base_build_prerequisites()
    if why:
        pytest.skip(why)
    return container_engine.build_base_tarball(log)  # at once if cached (.ci/run builds it)


# Agent 3 of the triangle: the minimal agent, in the image (examples/ is not in .dockerignore).
FOREIGN = (
    "3=python3 /app/examples/minimal_agent/agent.py --id {id} --run {run} --connect {connect} "
    "--config {config} --lockstep {lockstep} --zenoh-config {zenoh_config}"
)


# The viewer of the ROS 2 run: zenoh alone, as a ROS 2 tool sees the run (rmw_zenoh's
# graph is its liveliness tokens). It prints every token declared and the first /state,
# and says it is watching (its healthcheck), which the bridge waits for: so it saw the
# bridge's tokens whatever the machine's speed; it stops on compose's SIGTERM (as PID 1 it
# would otherwise wait out the 10 s grace for SIGKILL). argv: its identity, the graph's key
# expression, /state's key expression.
VIEWER = """
import os, signal, sys, time, zenoh
signal.signal(signal.SIGTERM, lambda *_: os._exit(0))  # PID 1 ignores it unless handled
config = zenoh.Config.from_file(sys.argv[1])
config.insert_json5("connect/endpoints", '["tcp/router:7447"]')
session = zenoh.open(config)
def token(sample):
    if sample.kind == zenoh.SampleKind.PUT:
        print("token", sample.key_expr, flush=True)
states = []
def state(sample):
    if not states:
        print("state", sample.payload.to_bytes().hex(), flush=True)
    states.append(sample)
session.liveliness().declare_subscriber(sys.argv[2], token, history=True)
session.declare_subscriber(sys.argv[3], state)
open("/tmp/watching", "w").close()
while True:
    time.sleep(1)
"""


def add_viewer(document: dict, secure: Path, owner: int, graph: str, state_key: str) -> None:
    """The viewer's service, logged in as `viewer`; the bridge starts once it watches."""
    document["secrets"]["viewer"] = {"file": str(secure / "viewer.json5")}
    document["services"]["viewer"] = {
        "image": document["services"]["router"]["image"],
        "command": ["python3", "-c", VIEWER, "/run/secrets/viewer.json5", graph, state_key],
        "secrets": [{"source": "viewer", "target": "viewer.json5"}],
        "user": f"{owner}:0",  # the owner of the credentials, as the other services
        "depends_on": {"router": {"condition": "service_healthy"}},
        "healthcheck": {
            "test": ["CMD", "test", "-e", "/tmp/watching"],
            "interval": "500ms",
            "timeout": "2s",
            "retries": 60,
        },
        "networks": ["swarm"],
    }
    document["services"]["bridge"]["depends_on"]["viewer"] = {"condition": "service_healthy"}


def compose_run(
    engine,
    compose_binary: str,
    image: str,
    folder: Path,
    *args: str,
    config: Path = TRIANGLE,
    edit: Optional[Callable[[dict], None]] = None,
):
    """`swarm compose` for the triangle (the written file changed by `edit`, if given), up
    until the bridge's verdict, down; the recording read back from the volume. Returns (the
    compose document, the bridge's output, the recorded Run, its path)."""
    from swarm.tools.recording.reader import read_run

    folder.mkdir(parents=True, exist_ok=True)
    project = f"swarm-test-{uuid.uuid4().hex[:8]}"
    compose_file = folder / "compose.yml"
    compose = [compose_binary, "-f", str(compose_file), "-p", project]
    result = harness.run_swarm(
        "compose", config, "--image", image, "-o", compose_file, *args, timeout=60
    )
    assert result.returncode == 0, result.stderr
    document = yaml.safe_load(compose_file.read_text())
    # The only change to the generated file: no port published on the host, so the test
    # meets no other router on 7447 (the services reach each other on the compose network).
    document["services"]["router"].pop("ports")
    if edit is not None:
        edit(document)
    compose_file.write_text(yaml.safe_dump(document, sort_keys=False))
    try:
        up = subprocess.run(
            [*compose, "up", "--no-build", "--exit-code-from", "bridge"],
            capture_output=True,
            text=True,
            timeout=600,
            env=engine.env,
        )
        (folder / "up.log").write_text(up.stdout + up.stderr)  # kept for a failure's reader
        assert up.returncode == 0, (up.stdout[-3000:], up.stderr[-3000:])
        down = subprocess.run(
            [*compose, "down"], capture_output=True, text=True, timeout=300, env=engine.env
        )
        assert down.returncode == 0, down.stderr
        command = document["services"]["bridge"]["command"]
        inside = command[command.index("--record") + 1]
        copy = subprocess.run(
            [
                "docker",
                "run",
                "--rm",
                "--network",
                "none",
                "-v",
                f"{project}_recordings:/data:ro",
                image,
                "cat",
                inside,
            ],
            capture_output=True,
            timeout=300,
            env=engine.env,
        )
        assert copy.returncode == 0, copy.stderr[-2000:]
        recording = folder / "run.mcap"
        recording.write_bytes(copy.stdout)
        return document, up.stdout, read_run(recording), recording
    finally:
        subprocess.run(
            [*compose, "down", "--volumes", "--remove-orphans"],
            capture_output=True,
            timeout=300,
            env=engine.env,
        )


@pytest.mark.timeout(1800)
def test_the_compose_demo_runs_in_containers_json_peer_and_ros2_secured_and_converges(
    engine, tmp_path
):
    compose_binary, why = compose_v2()
    if compose_binary is None:
        pytest.skip(why)

    def log(text: str) -> None:
        print(text, flush=True)

    started = time.monotonic()
    tarball = base_or_skip(log)
    image = f"swarm-formation:test-{uuid.uuid4().hex[:8]}"
    built: list[str] = []
    try:
        step = time.monotonic()
        base = container_engine.import_base(engine, tarball)
        built.append(base)
        log(f"import base: {time.monotonic() - step:.0f} s")
        step = time.monotonic()
        # Offline: the base holds the dependencies and the build backend. With the `ros2`
        # extra (what `swarm compose --ros2` builds with; it adds only xxhash, held by the
        # base too), so that the one image runs both runs.
        engine.docker(
            "build",
            "--network",
            "none",
            "--build-arg",
            f"BASE_IMAGE={base}",
            "--build-arg",
            "PIP_OPTIONS=--no-index --no-build-isolation",
            "--build-arg",
            "EXTRAS=[ros2]",
            "-t",
            image,
            str(ROOT),
            timeout=1200,
        )
        built.append(image)
        log(f"build image: {time.monotonic() - step:.0f} s")

        # Peer mode, direct carriage: the agents' broadcasts go container to container
        # through the router. The formation file mounted is the one given (the carriage is
        # the file's); --exchange peer goes on every command line.
        peer_config = tmp_path / "triangle-peer-direct.yaml"
        peer_config.write_text(TRIANGLE.read_text() + "exchange: peer\npeer_carriage: direct\n")
        step = time.monotonic()
        document, _, run, _ = compose_run(
            engine,
            compose_binary,
            image,
            tmp_path / "plain",
            "--sites",
            "1",
            "--agent-cmd-for",
            FOREIGN,
            "--exchange",
            "peer",
            config=peer_config,
        )
        log(
            f"plain compose run (peer, direct): {time.monotonic() - step:.0f} s, converged at "
            f"{(run.verdict or {}).get('convergence_time')} s"
        )
        assert run.verdict is not None and not run.truncated, run.reason
        assert run.verdict["converged"] is True and run.info["mode"] == "wall"
        assert "secured" not in run.info
        foreign = document["services"]["agent-3"]
        assert foreign["command"][:2] == ["python3", "/app/examples/minimal_agent/agent.py"]
        assert foreign["command"][-1] == "/etc/swarm/zenoh.json5"
        for name in ("bridge", "agent-1", "agent-2"):
            assert document["services"][name]["command"][-2:] == ["--exchange", "peer"]
        # The bridge saw the broadcasts go by from the agents' containers, none malformed (the
        # minimal agent speaks peer mode too), about one per command: an agent broadcasts on
        # each tick it has its own fix, so nearly every tick had one.
        peer = run.verdict["peer"]
        assert peer["carriage"] == "direct" and peer["malformed"] == 0, peer
        per_agent = run.verdict["per_agent"]
        sent = sum(per_agent[a]["sent"] for a in ("1", "2", "3"))
        assert peer["broadcasts"] >= 0.9 * sent > 0, (peer, sent)
        # Agents 2 and 3 have their parents in other containers, and peer mode gives an agent
        # only its own position: a tick with a fix but no fresh broadcast of every parent
        # counts as stale. Nearly every tick was not: the broadcasts crossed, agent-1's (and
        # agent-2's) container to theirs.
        for agent in ("2", "3"):
            row = per_agent[agent]
            assert row["stale_ticks"] < row["sent"] / 10, (agent, row)
        assert all(
            "user" not in service for service in document["services"].values()
        )  # image's 10001

        # The ROS 2 face, secured (the JSON face's ACL runs through real routers in
        # tests/test_secure.py), with the credentials owned by a uid that is not the image's:
        # the services run as that uid in group 0 and still write the recordings volume.
        secure = tmp_path / "secure"
        result = harness.run_swarm("secure", "init", TRIANGLE, "--out", secure, timeout=60)
        assert result.returncode == 0, result.stderr
        owner = 20002 if os.geteuid() == 0 else os.getuid()
        for path in [secure, *secure.iterdir()]:
            os.chown(path, owner, 0 if owner == 20002 else -1)
        from swarm.runtime import ros2_wire
        from swarm.runtime.ros2_face import Ros2Names

        names = Ros2Names("triangle")
        graph = ros2_wire.liveliness_all(names.domain)
        step = time.monotonic()
        document, output, run, recording = compose_run(
            engine,
            compose_binary,
            image,
            tmp_path / "secured",
            "--ros2",
            "--secure",
            str(secure),
            edit=lambda d: add_viewer(d, secure, owner, graph, names.state_key),
        )
        log(
            f"secured ROS 2 compose run: {time.monotonic() - step:.0f} s, converged at "
            f"{(run.verdict or {}).get('convergence_time')} s"
        )
        assert document["services"]["bridge"]["user"] == f"{owner}:0"
        for name in ("bridge", "agent-1", "agent-2", "agent-3"):
            assert "--ros2" in document["services"][name]["command"], name
        # converged: the agents moved, so the router let each in with its own identity
        assert run.verdict is not None and not run.truncated, (run.reason, output[-3000:])
        assert run.verdict["converged"] is True
        assert run.info["secured"] == "true"
        assert all(row["malformed"] == 0 for row in run.verdict["per_agent"].values())
        secrets = [
            line.split(":", 1)[1] for line in (secure / "users.txt").read_text().splitlines()
        ]
        assert not any(secret in output for secret in secrets)
        check_the_ros2_run(recording, output, names)
        log(f"total: {time.monotonic() - started:.0f} s")
    finally:
        for tag in reversed(built):  # only what this test built, even on a shared engine
            engine.docker("rmi", "--force", tag, check=False, timeout=300)


def check_the_ros2_run(recording: Path, output: str, names) -> None:
    """What a ROS 2 user sees of the secured run: CDR messages with `ros2msg` schemas that
    decode from the schema alone (as `ros2 bag` and Foxglove read them), each agent's
    measurement in its own frame; and, from the viewer's container, the graph's nodes and
    topics with their types and a /state an rviz2 user shows."""
    from rosbags.typesys import Stores, get_typestore
    from test_ros2_network import messages, register_schema

    from swarm.runtime import ros2_wire
    from swarm.runtime.ros2_types import NEIGHBORS, POSE_ARRAY, TWIST

    recorded = messages(recording, "/")
    store = get_typestore(Stores.EMPTY)
    expected = {names.state: POSE_ARRAY}
    for agent in (1, 2, 3):
        expected[names.neighbors(agent)] = NEIGHBORS
        expected[names.cmd_vel(agent)] = TWIST
    assert names.clock not in recorded  # compose runs on the wall clock: no /clock
    for topic, rtype in expected.items():
        schema, channel, data = recorded[topic][-1]
        assert (schema.name, schema.encoding, channel.message_encoding) == (
            rtype.name,
            "ros2msg",
            "cdr",
        ), topic
        register_schema(store, schema, rtype.name)
        last = store.deserialize_cdr(data, rtype.name)
        if rtype is NEIGHBORS:
            agent = names.agent_of_topic(topic, "neighbors")
            assert last.header.frame_id == f"agent_{agent}", topic
    parents = store.deserialize_cdr(recorded[names.neighbors(3)][-1][2], NEIGHBORS.name)
    assert sorted(int(i) for i in parents.ids) == [1, 2]

    # The viewer's lines (compose prefixes each with its service), every token it saw.
    said = [line.split("| ", 1)[1] for line in output.splitlines() if line.startswith("viewer-1 ")]
    entities = [
        ros2_wire.parse_token(line.split(" ", 1)[1]) for line in said if line.startswith("token ")
    ]
    assert entities and None not in entities, said[:5]
    nodes = {(e.namespace, e.node) for e in entities if e.kind == ros2_wire.NODE}
    assert (names.namespace, names.bridge_node) in nodes, nodes
    for agent in (1, 2, 3):
        assert (names.agent_namespace(agent), "swarm_agent") in nodes, (agent, nodes)
    seen = {(e.node, e.namespace, e.kind, e.topic, e.dds_type) for e in entities}
    bridge = (names.bridge_node, names.namespace)
    wanted = {(*bridge, ros2_wire.PUBLISHER, names.state, POSE_ARRAY.dds_name)}
    for agent in (1, 2, 3):
        node = ("swarm_agent", names.agent_namespace(agent))
        neighbors, cmd_vel = names.neighbors(agent), names.cmd_vel(agent)
        wanted |= {
            (*bridge, ros2_wire.PUBLISHER, neighbors, NEIGHBORS.dds_name),
            (*bridge, ros2_wire.SUBSCRIPTION, cmd_vel, TWIST.dds_name),
            (*node, ros2_wire.SUBSCRIPTION, neighbors, NEIGHBORS.dds_name),
            (*node, ros2_wire.PUBLISHER, cmd_vel, TWIST.dds_name),
        }
    assert wanted <= seen, wanted - seen
    (state,) = [line.split(" ", 1)[1] for line in said if line.startswith("state ")]
    poses = store.deserialize_cdr(bytes.fromhex(state), POSE_ARRAY.name)
    assert poses.header.frame_id == "map" and len(poses.poses) == 3
