"""What the compose demo means, checked without a container engine.

The compose file parses, every service command is parsed by the real `swarm` CLI (without
running it), and images, volumes, networks, configs and endpoints refer to each other
consistently. The committed docker-compose.yml is exactly `swarm compose`'s output.
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

import pytest
import yaml
from typer.main import get_command
from typer.testing import CliRunner

from swarm.tools.cli.cmd_deploy import CONFIG_TARGET, RECORDINGS_DIR, ROUTER_PORT
from swarm.tools.cli.main import app

ROOT = Path(__file__).resolve().parents[1]
COMMITTED = ROOT / "docker-compose.yml"
ENDPOINT = re.compile(r"^tcp/([a-z0-9.-]+):(\d+)$")


def run_swarm(*args: str, cwd: Path = ROOT):
    old = Path.cwd()
    os.chdir(cwd)
    try:
        return CliRunner().invoke(app, list(args))
    finally:
        os.chdir(old)


def parse_with_real_cli(argv: list[str]) -> tuple[str, dict]:
    """Parse argv like `swarm` would, down to the leaf command, without invoking it.
    Raises the CLI's usage error on an unknown verb, flag or bad value."""
    assert argv[0] == "swarm", argv
    command, args, name, context = get_command(app), list(argv[1:]), "swarm", None
    while True:
        context = command.make_context(name, list(args), parent=context)
        if not hasattr(command, "get_command"):
            return context.command_path, context.params
        if not args:
            raise AssertionError(f"{argv}: no verb")
        name, args = args[0], args[1:]
        sub = command.get_command(context, name)
        if sub is None:
            raise AssertionError(f"{argv}: no such verb {name!r}")
        command = sub


class Compose:
    """A compose file and the directory its relative paths are resolved from."""

    def __init__(self, path: Path):
        self.path = path
        self.doc = yaml.safe_load(path.read_text())
        self.services: dict = self.doc["services"]

    def role(self, role: str) -> dict:
        return {
            name: s
            for name, s in self.services.items()
            if s.get("labels", {}).get("swarm.role") == role
        }

    def config_source(self) -> Path:
        return (self.path.parent / self.doc["configs"]["formation"]["file"]).resolve()

    def host_argv(self, service: dict, data_dir: Path) -> list[str]:
        """The service command with container paths replaced by what is mounted there."""
        mounted = {c["target"]: str(self.config_source()) for c in service.get("configs", [])}
        argv = []
        for arg in service["command"]:
            arg = mounted.get(arg, arg)
            if arg.startswith(RECORDINGS_DIR + "/"):
                arg = str(data_dir / arg[len(RECORDINGS_DIR) + 1 :])
            argv.append(arg)
        return argv


def generated(tmp_path: Path, *args: str) -> Compose:
    out = tmp_path / "elsewhere" / "compose.yml"
    out.parent.mkdir(parents=True, exist_ok=True)
    result = run_swarm("compose", *args, "-o", str(out))
    assert result.exit_code == 0, result.output
    return Compose(out)


@pytest.fixture(params=["committed", "triangle-3-sites", "paper-written-elsewhere"])
def compose(request, tmp_path) -> Compose:
    if request.param == "committed":
        return Compose(COMMITTED)
    if request.param == "triangle-3-sites":
        return generated(tmp_path, str(ROOT / "configs/triangle.yaml"), "--sites", "3")
    return generated(tmp_path, str(ROOT / "configs/paper-fig1.yaml"))


def flag_values(command: list[str], flag: str) -> list[str]:
    return [command[i + 1] for i, arg in enumerate(command) if arg == flag]


def test_the_committed_compose_file_is_exactly_what_swarm_compose_writes_for_the_paper_formation():
    result = run_swarm("compose", "configs/paper-fig1.yaml")
    assert result.exit_code == 0, result.output
    assert result.stdout == COMMITTED.read_text(), (
        "regenerate: swarm compose configs/paper-fig1.yaml > docker-compose.yml"
    )


@pytest.mark.slow
def test_every_service_command_is_a_valid_swarm_invocation(compose, tmp_path):
    verbs = set()
    for service in compose.services.values():
        path, _ = parse_with_real_cli(compose.host_argv(service, tmp_path))
        verbs.add(path.split()[1])
    assert {"router", "bridge", "agent", "analyze"} <= verbs


def test_the_cli_check_rejects_a_service_command_with_a_wrong_flag(tmp_path):
    compose = Compose(COMMITTED)
    router = dict(compose.services["router-b"])
    parse_with_real_cli(compose.host_argv(router, tmp_path))
    router["command"] = [*router["command"], "--no-such-flag"]
    with pytest.raises(Exception, match="No such option"):
        parse_with_real_cli(compose.host_argv(router, tmp_path))
    router["command"] = ["swarm", "ruoter", *router["command"][2:]]
    with pytest.raises(AssertionError, match="no such verb 'ruoter'"):
        parse_with_real_cli(compose.host_argv(router, tmp_path))


def test_images_volumes_networks_and_configs_are_declared_and_consistent(compose):
    images = {service["image"] for service in compose.services.values()}
    assert len(images) == 1
    for name, service in compose.services.items():
        context = compose.path.parent / service["build"]
        assert (context / "Dockerfile").is_file(), name
        assert (context / "pyproject.toml").is_file(), name
        for network in service["networks"]:
            assert network in compose.doc["networks"], (name, network)
        for volume in service.get("volumes", []):
            assert volume.split(":")[0] in compose.doc["volumes"], (name, volume)
        for config in service.get("configs", []):
            assert config["source"] in compose.doc["configs"], (name, config)
        for target, condition in service.get("depends_on", {}).items():
            assert target in compose.services, (name, target)
            if condition.get("required", True):
                # a service always started never needs one that only a profile starts
                assert not compose.services[target].get("profiles") or service.get("profiles"), (
                    name,
                    target,
                )
    assert compose.config_source().is_file()
    assert compose.config_source().suffix in {".yaml", ".yml"}


def test_every_agent_has_one_service_that_reaches_the_bridge_through_a_router(compose):
    from swarm.formation.config import load_config
    from swarm.formation.graph import Formation

    formation = Formation(load_config(compose.config_source()))
    routers = compose.role("router")
    agents = compose.role("agent")
    ids = sorted(int(flag_values(s["command"], "--id")[0]) for s in agents.values())
    assert ids == list(formation.ids)
    for name, service in list(agents.items()) + list(compose.role("bridge").items()):
        assert service["command"][2] == CONFIG_TARGET
        assert {"source": "formation", "target": CONFIG_TARGET} in service["configs"]
        endpoints = flag_values(service["command"], "--connect")
        assert endpoints and endpoints[-1] == f"tcp/router:{ROUTER_PORT}", name
        for endpoint in endpoints:
            host, port = ENDPOINT.match(endpoint).groups()
            assert host in routers and int(port) == ROUTER_PORT, (name, endpoint)
        assert service["depends_on"]["router"]["condition"] == "service_healthy"
    for service in routers.values():
        assert flag_values(service["command"], "--listen") == [f"tcp/0.0.0.0:{ROUTER_PORT}"]
        assert f"{ROUTER_PORT}" in " ".join(service["healthcheck"]["test"])


def test_the_sites_profile_links_each_site_router_to_the_main_one_and_splits_the_agents(compose):
    routers = compose.role("router")
    site_routers = {name: s for name, s in routers.items() if name != "router"}
    assert site_routers, "no second site"
    assert "profiles" not in routers["router"]
    for service in site_routers.values():
        assert service["profiles"] == ["sites"]
        assert flag_values(service["command"], "--connect") == [f"tcp/router:{ROUTER_PORT}"]
    by_site: dict[str, list[str]] = {}
    for name, service in compose.role("agent").items():
        site = service["labels"]["swarm.site"]
        by_site.setdefault(site, []).append(name)
        first = ENDPOINT.match(flag_values(service["command"], "--connect")[0]).group(1)
        assert routers[first]["labels"]["swarm.site"] == site, name
        if first != "router":
            assert service["depends_on"][first] == {
                "condition": "service_healthy",
                "required": False,
            }
    assert sorted(by_site) == sorted(s["labels"]["swarm.site"] for s in routers.values())
    sizes = [len(names) for names in by_site.values()]
    assert max(sizes) - min(sizes) <= 1


def test_the_bridge_records_into_the_volume_that_analyze_reads(compose):
    (bridge,) = compose.role("bridge").values()
    (analyze,) = compose.role("analyze").values()
    (record,) = flag_values(bridge["command"], "--record")
    assert record.startswith(RECORDINGS_DIR + "/") and record.endswith(".mcap")
    assert analyze["command"][:3] == ["swarm", "analyze", record]
    assert bridge["volumes"] == [f"recordings:{RECORDINGS_DIR}"]
    assert analyze["volumes"] == [f"recordings:{RECORDINGS_DIR}:ro"]
    assert analyze["profiles"] == ["analyze"]


def test_compose_with_one_site_has_no_sites_profile(tmp_path):
    compose = generated(tmp_path, str(ROOT / "configs/triangle.yaml"), "--sites", "1")
    assert list(compose.role("router")) == ["router"]
    assert not any("sites" in s.get("profiles", []) for s in compose.services.values())
    for service in compose.role("agent").values():
        assert flag_values(service["command"], "--connect") == [f"tcp/router:{ROUTER_PORT}"]


def test_compose_rejects_more_sites_than_agents_in_one_line(tmp_path):
    result = run_swarm("compose", "configs/triangle.yaml", "--sites", "4")
    assert result.exit_code == 1
    assert result.output.strip().splitlines() == [
        "error: --sites: 4 sites for 3 agents; at most one site per agent"
    ]


def test_compose_on_a_broken_config_prints_its_problems_and_writes_nothing(tmp_path):
    config = tmp_path / "bad.yaml"
    config.write_text("name: bad\nd: 1\nK: 20\ntriangles: [[1, 2, 3]]\ntypo_key: 1\n")
    out = tmp_path / "compose.yml"
    result = run_swarm("compose", str(config), "-o", str(out))
    assert result.exit_code == 1
    assert "typo_key: unknown key" in result.output
    assert "Traceback" not in result.output
    assert not out.exists()


def test_two_formations_get_distinct_project_names_and_recordings(tmp_path):
    paper = generated(tmp_path / "a", str(ROOT / "configs/paper-fig1.yaml"))
    triangle = generated(tmp_path / "b", str(ROOT / "configs/triangle.yaml"))
    assert paper.doc["name"] == "swarm-paper-fig1" and triangle.doc["name"] == "swarm-triangle"
    records = {
        flag_values(c.services["bridge"]["command"], "--record")[0] for c in (paper, triangle)
    }
    assert len(records) == 2


def test_routers_get_the_low_latency_transport_when_the_formation_asks_for_it(tmp_path):
    config = tmp_path / "fast.yaml"
    config.write_text(
        (ROOT / "configs/triangle.yaml").read_text() + "transport:\n  lowlatency: true\n"
    )
    fast = generated(tmp_path, str(config), "--sites", "2")
    for name, router in fast.role("router").items():
        assert router["command"][-1] == "--lowlatency", name
        parse_with_real_cli(fast.host_argv(router, tmp_path))
    assert not any("--lowlatency" in s["command"] for s in Compose(COMMITTED).services.values())


TRIANGLE = ROOT / "configs" / "triangle.yaml"
FOUR_PEER = "name: four\nd: 1.0\nK: 20.0\ntriangles: [[1, 2, 3], [3, 2, 4]]\n"


def test_compose_exchange_peer_passes_peer_mode_to_the_bridge_and_every_agent(tmp_path):
    """The mounted file is the user's own: the services say --exchange peer, and a foreign
    agent's JSON config carries exchange: peer; the carriage is the config's."""
    config = tmp_path / "four.yaml"
    config.write_text(FOUR_PEER)
    template = "python3 agent.py --id {id} --run {run} --connect {connect} --config {config}"
    compose = generated(
        tmp_path, str(config), "--exchange", "peer", "--agent-cmd-for", f"4={template}"
    )
    ours = [*compose.role("bridge").values(), *compose.role("agent").values()]
    ours = [s for s in ours if s["command"][0] == "swarm"]
    assert len(ours) == 4  # the bridge and agents 1-3
    for service in ours:
        assert flag_values(service["command"], "--exchange") == ["peer"]
        path, params = parse_with_real_cli(compose.host_argv(service, tmp_path))
        assert params["exchange"] == "peer", path
    foreign = json.loads(compose.doc["configs"]["formation-json"]["content"])
    assert foreign["exchange"] == "peer" and foreign["peer_carriage"] == "simulated"
    assert "--exchange peer" in compose.path.read_text().splitlines()[0]
    # a config that says peer mode and direct carriage itself needs no flag
    config.write_text(FOUR_PEER + "exchange: peer\npeer_carriage: direct\n")
    direct = generated(tmp_path, str(config), "--agent-cmd-for", f"4={template}")
    assert all("--exchange" not in s["command"] for s in direct.services.values())
    foreign = json.loads(direct.doc["configs"]["formation-json"]["content"])
    assert foreign["exchange"] == "peer" and foreign["peer_carriage"] == "direct"


@pytest.mark.parametrize(
    "extra, line",
    [
        ("", "error: --exchange: must be sensed or peer, got 'mesh'"),
        (
            "exchange: peer\nchannel: {range: 3.0}\n",
            "error: --exchange sensed: channel: the radio is between agents",
        ),
    ],
)
def test_compose_exchange_bad_input_is_one_line(tmp_path, extra, line):
    config = tmp_path / "four.yaml"
    config.write_text(FOUR_PEER + extra)
    value = "mesh" if not extra else "sensed"
    result = run_swarm("compose", str(config), "--exchange", value, "-o", str(tmp_path / "c.yml"))
    assert result.exit_code == 1 and not (tmp_path / "c.yml").exists()
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(line), result.output


def test_compose_ros2_runs_every_service_on_the_ros2_face_from_an_image_with_the_extra(tmp_path):
    """`swarm compose --ros2`: the bridge and our agents get --ros2 (checked by the real
    CLI), the image is built with the `ros2` extra under a tag of its own, and a foreign
    agent (a ROS 2 node's image) gets the environment that points rmw_zenoh at the router;
    with --secure, its identity file as its session config."""
    from swarm.tools.cli.cmd_deploy import DEFAULT_IMAGE
    from swarm.tools.launch.foreign_agents import COMPOSE_ZENOH_CONFIG

    template = "ros2 run my_pkg agent --ros-args -r __ns:={ros_namespace}"
    compose = generated(
        tmp_path,
        str(ROOT / "configs/triangle.yaml"),
        "--ros2",
        "--agent-cmd-for",
        f"3={template}",
        "--agent-image",
        "my-ros-node:jazzy",
    )
    ours = [*compose.role("bridge").values(), *compose.role("agent").values()]
    ours = [s for s in ours if s["command"][0] == "swarm"]
    assert len(ours) == 3  # the bridge, agents 1 and 2
    for service in ours:
        path, params = parse_with_real_cli(compose.host_argv(service, tmp_path))
        assert params["ros2"] is True, path
        assert service["image"] == f"{DEFAULT_IMAGE}-ros2"
        assert service["build"]["args"] == {"EXTRAS": "[ros2]"}
    assert (tmp_path / "elsewhere" / service["build"]["context"] / "Dockerfile").is_file()
    node = compose.services["agent-3"]
    assert node["image"] == "my-ros-node:jazzy" and "build" not in node
    assert node["command"][-1] == "__ns:=/triangle/agent_3"
    assert node["environment"] == {
        "RMW_IMPLEMENTATION": "rmw_zenoh_cpp",
        "ZENOH_SESSION_CONFIG_URI": COMPOSE_ZENOH_CONFIG,
        "ZENOH_CONFIG_OVERRIDE": 'connect/endpoints=["tcp/router:7447"];'
        "scouting/multicast/enabled=false",
    }
    assert {c["target"] for c in node["configs"]} >= {COMPOSE_ZENOH_CONFIG}
    assert compose.path.read_text().splitlines()[0].count(" --ros2") == 1
    dockerfile = (ROOT / "Dockerfile").read_text()
    assert 'ARG EXTRAS=""' in dockerfile and "/app$EXTRAS" in dockerfile

    secure = tmp_path / "secure"
    assert (
        run_swarm(
            "secure", "init", str(ROOT / "configs/triangle.yaml"), "--out", str(secure)
        ).exit_code
        == 0
    )
    secured = generated(
        tmp_path, str(ROOT / "configs/triangle.yaml"), "--ros2", "--secure", str(secure),
        "--agent-cmd-for", f"3={template}",
    )  # fmt: skip
    bridge = secured.services["bridge"]["command"]
    assert "--ros2" in bridge and flag_values(bridge, "--secure") == ["/run/secrets"]
    env = secured.services["agent-3"]["environment"]
    assert env["ZENOH_SESSION_CONFIG_URI"] == "/run/secrets/agent-3.json5"


def test_compose_ros2_runs_peer_mode_too_and_secured(tmp_path):
    """--ros2 with exchange: peer, also with --secure (the ACL has the ROS 2 face's peer
    rules, runtime/ros2_acl.py); a directory made before those rules is refused in one
    line by compose and every run verb, before anything starts."""
    config = tmp_path / "four.yaml"
    config.write_text(FOUR_PEER)
    compose = generated(tmp_path, str(config), "--ros2", "--exchange", "peer")
    for service in [*compose.role("bridge").values(), *compose.role("agent").values()]:
        _path, params = parse_with_real_cli(compose.host_argv(service, tmp_path))
        assert params["ros2"] is True and params["exchange"] == "peer"
    secure = tmp_path / "secure"
    assert run_swarm("secure", "init", str(config), "--out", str(secure)).exit_code == 0
    out = tmp_path / "c.yml"
    flags = ("--ros2", "--exchange", "peer", "--secure", str(secure))
    result = run_swarm("compose", str(config), *flags, "-o", str(out))
    assert result.exit_code == 0 and out.is_file(), result.output
    out.unlink()
    router = secure / "router.json5"
    router.write_text(router.read_text().replace("/*/loc/*/*", "/*/neighbors/*/*"))
    for verb in (
        ["compose", str(config), "-o", str(out)],
        ["up", str(config), "--lockstep"],
        ["bridge", str(config)],
        ["agent", str(config), "--id", "1"],
        ["host", str(config), "--ids", "1-2"],
    ):
        result = run_swarm(*verb, *flags)
        assert result.exit_code == 1, (verb, result.output)
        assert result.output.strip().splitlines() == [
            f"error: --secure {secure}: made before the ROS 2 face's peer-mode access rules "
            "(no loc, peer or heard topics): make it again with `swarm secure init CONFIG "
            "--out DIR`"
        ], (verb, result.output)
    assert not out.exists()
    # the JSON face does not need them: the same directory runs a JSON peer compose
    assert run_swarm("compose", str(config), *flags[1:], "-o", str(out)).exit_code == 0


def test_secured_peer_mode_is_written_and_an_older_secure_directory_is_refused_in_one_line(
    tmp_path,
):
    """A directory of today's `secure init` has peer mode's access rules, so a secured peer
    compose file is written; one made before them (its router grants no `loc`) would start
    a run that never moves: refused, one line, by compose and every run verb, before
    anything starts."""
    secure = tmp_path / "secure"
    assert run_swarm("secure", "init", str(TRIANGLE), "--out", str(secure)).exit_code == 0
    out = tmp_path / "c.yml"
    result = run_swarm(
        "compose", str(TRIANGLE), "-o", str(out), "--exchange", "peer", "--secure", str(secure)
    )
    assert result.exit_code == 0 and out.is_file(), result.output
    out.unlink()
    router = secure / "router.json5"
    router.write_text(router.read_text().replace("/agent/*/loc", "/agent/*/sense"))
    for verb in (
        ["compose", str(TRIANGLE), "-o", str(out)],
        ["up", str(TRIANGLE), "--lockstep"],
        ["bridge", str(TRIANGLE)],
        ["agent", str(TRIANGLE), "--id", "1"],
    ):
        result = run_swarm(*verb, "--exchange", "peer", "--secure", str(secure))
        assert result.exit_code == 1, (verb, result.output)
        assert result.output.strip().splitlines() == [
            f"error: --secure {secure}: made before peer mode's access rules (no loc, peer "
            "or heard keys): make it again with `swarm secure init CONFIG --out DIR`"
        ], (verb, result.output)
    assert not out.exists()
