"""Secured runs (docs/security.md): identities and the ACL from `swarm secure init`, enforced
by a real `swarm router --secure` on loopback, against real bridge and agent processes and
bare zenoh sessions that try what their identity may not."""

from __future__ import annotations

import json
import os
import stat
import threading
import time

import pytest
import zenoh

import harness
from harness import CONFIGS
from swarm.runtime.keys import Keys
from swarm.runtime.messages import decode_tick, encode_cmd
from swarm.runtime.secure import access_control, load, secured_client

TRIANGLE = CONFIGS / "triangle.yaml"
PAPER = CONFIGS / "paper-fig1.yaml"


def init(config, out, *args):
    """`swarm secure init` in this process (the CLI itself; spawning it costs seconds)."""
    from typer.testing import CliRunner

    from swarm.tools.cli.main import app

    argv = ["secure", "init", str(config), "--out", str(out), *map(str, args)]
    result = CliRunner().invoke(app, argv)
    assert result.exit_code == 0, result.output
    return result


def passwords(directory) -> dict[str, str]:
    lines = (directory / "users.txt").read_text().splitlines()
    return dict(line.split(":", 1) for line in lines)


# --- the directory and the ACL, without a network ------------------------------------------


def test_init_writes_one_identity_per_agent_and_secret_files_readable_by_the_owner_only(tmp_path):
    out = tmp_path / "secure"
    result = init(PAPER, out)
    names = {f"agent-{k}" for k in range(1, 11)} | {"bridge", "viewer"}
    assert {p.stem for p in out.glob("*.json5")} == names | {"router"}
    for path in [*out.glob("*.json5"), out / "users.txt"]:
        assert stat.S_IMODE(path.stat().st_mode) == 0o600, path
    assert stat.S_IMODE(out.stat().st_mode) == 0o700
    secrets = passwords(out)
    assert set(secrets) == names | {"router"} and len(set(secrets.values())) == len(secrets)
    for secret in secrets.values():
        assert secret not in result.output
        assert secret not in (out / "secure.json").read_text()
    assert load(out).run == "paper-fig1"


def test_init_again_rotates_every_password(tmp_path):
    out = tmp_path / "secure"
    init(TRIANGLE, out)
    before = passwords(out)
    init(TRIANGLE, out)
    after = passwords(out)
    assert before.keys() == after.keys()
    assert all(before[name] != after[name] for name in before)


def _allowed(acl: dict, identity: str, flow: str, message: str) -> set[str]:
    (policy,) = [p for p in acl["policies"] if p["subjects"] == [identity]]
    # the JSON keys' rules (the ROS 2 face's are tests/test_ros2_secure.py's)
    rules = [r for r in acl["rules"] if r["id"] in policy["rules"] and "-ros2-" not in r["id"]]
    return {
        key
        for r in rules
        if flow in r["flows"] and message in r["messages"]
        for key in r["key_exprs"]
    }


def test_the_acl_is_default_deny_and_each_agent_may_put_only_its_own_keys():
    keys = Keys("run1")
    parents = {1: (), 2: (1,), 3: (1, 2), 4: (2, 3)}
    acl = access_control(keys, [1, 2, 3, 4], parents)
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    assert all(rule["permission"] == "allow" for rule in acl["rules"])
    for agent in (1, 2, 3, 4):
        me = f"agent-{agent}"
        own_out = {keys.cmd(agent), keys.status(agent), keys.peer(agent)}
        assert _allowed(acl, me, "ingress", "put") == own_out
        # peer mode: its own fix and channel, and its parents' broadcasts (direct carriage)
        own_in = {keys.sense(agent), keys.clock, keys.loc(agent), keys.heard(agent)}
        own_in |= {keys.peer(parent) for parent in parents[agent]}
        assert _allowed(acl, me, "ingress", "declare_subscriber") == own_in
        assert _allowed(acl, me, "egress", "put") == own_in
        assert _allowed(acl, me, "ingress", "liveliness_token") == {keys.alive(agent)}
    assert _allowed(acl, "bridge", "ingress", "put") == {
        "swarm/run1/agent/*/sense",
        "swarm/run1/agent/*/loc",
        "swarm/run1/agent/*/heard",
        keys.clock,
        keys.state,
    }
    assert _allowed(acl, "bridge", "egress", "put") == {
        keys.every_cmd,
        keys.every_status,
        keys.every_peer,
    }
    # without the graph an agent hears no other agent's broadcast
    bare = access_control(keys, [1, 2, 3, 4])
    assert _allowed(bare, "agent-3", "egress", "put") == {
        keys.sense(3),
        keys.clock,
        keys.loc(3),
        keys.heard(3),
    }
    assert _allowed(acl, "viewer", "ingress", "put") == set()
    assert _allowed(acl, "viewer", "ingress", "liveliness_token") == set()
    assert _allowed(acl, "viewer", "egress", "put") == {keys.state, keys.every_status}


@pytest.mark.parametrize(
    "args, message",
    [
        (
            ["agent", str(TRIANGLE), "--id", "1", "--connect", "tcp/127.0.0.1:1"],
            "made for formation 'paper-fig1'",
        ),
        (
            ["agent", str(PAPER), "--id", "1", "--run", "other", "--connect", "tcp/127.0.0.1:1"],
            "are for run 'paper-fig1' only",
        ),
        (["host", str(TRIANGLE), "--ids", "1-3"], "made for formation 'paper-fig1'"),
        (["bridge", str(PAPER), "--listen", "tcp/127.0.0.1:0"], "a secured bridge listens nowhere"),
        (["router", "--connect", "tcp/127.0.0.1:1"], "not yet: linking secured routers"),
        (["compose", str(PAPER), "--sites", "2"], "not yet: linking secured routers"),
    ],
)
@pytest.mark.network
def test_secure_misuse_is_one_error_line_and_exit_1(tmp_path, args, message):
    out = tmp_path / "secure"
    init(PAPER, out)
    result = harness.run_swarm(*args, "--secure", out, timeout=30)
    assert result.returncode == 1
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0], result.stderr


@pytest.mark.network
def test_a_directory_that_is_not_a_secure_one_is_refused(tmp_path):
    result = harness.run_swarm("router", "--secure", tmp_path, timeout=30)
    assert result.returncode == 1
    assert result.stderr.strip() == (
        f"error: router: --secure {tmp_path}: not a secure directory "
        "(secure.json missing; make one with `swarm secure init CONFIG --out DIR`)"
    )


# --- through a secured router -------------------------------------------------------------


def start_secured_router(directory) -> tuple[harness.Proc, str]:
    router = harness.swarm(
        "router", "--secure", directory, "--listen", "tcp/127.0.0.1:0", timeout=150
    )
    line = router.wait_for_line(lambda text: "listening on" in text, timeout=20)
    router.wait_for_line(lambda text: text.strip() == "router ready", timeout=20)
    return router, line.split("listening on ")[1].strip()


def session_as(directory, identity: str, endpoint: str) -> zenoh.Session:
    config = zenoh.Config()
    config.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(secured_client(config, directory / f"{identity}.json5", [endpoint]))


def bare_config(endpoint: str) -> zenoh.Config:
    config = zenoh.Config()
    config.insert_json5("mode", '"client"')
    config.insert_json5("connect/endpoints", json.dumps([endpoint]))
    config.insert_json5("scouting/multicast/enabled", "false")
    return config


@pytest.mark.network
@pytest.mark.timeout(60)
def test_wrong_password_unknown_user_and_no_credentials_cannot_open_a_session(tmp_path):
    out = tmp_path / "secure"
    init(TRIANGLE, out)
    _, endpoint = start_secured_router(out)
    good = session_as(out, "agent-1", endpoint)  # the router does accept the right password
    try:
        assert good.info.routers_zid()
    finally:
        good.close()
    wrong = bare_config(endpoint)
    wrong.insert_json5("transport/auth/usrpwd/user", '"agent-1"')
    wrong.insert_json5("transport/auth/usrpwd/password", json.dumps(passwords(out)["agent-2"]))
    unknown = bare_config(endpoint)
    unknown.insert_json5("transport/auth/usrpwd/user", '"agent-99"')
    unknown.insert_json5("transport/auth/usrpwd/password", '"whatever"')
    for config in (wrong, unknown, bare_config(endpoint)):
        with pytest.raises(zenoh.ZError):
            zenoh.open(config).close()


@pytest.mark.network
@pytest.mark.timeout(60)
def test_a_viewer_can_publish_nothing_while_the_roles_that_may_publish_get_through(tmp_path):
    out = tmp_path / "secure"
    init(TRIANGLE, out)
    _, endpoint = start_secured_router(out)
    keys = Keys(load(out).run)
    received: list[tuple[str, str, str]] = []  # (who listened, key, payload)
    sessions = {name: session_as(out, name, endpoint) for name in ("bridge", "agent-1", "viewer")}
    spy = session_as(out, "viewer", endpoint)  # a second viewer, listening

    def listen(who, session, key):
        session.declare_subscriber(
            key, lambda s: received.append((who, str(s.key_expr), s.payload.to_string()))
        )

    try:
        listen("bridge", sessions["bridge"], keys.every_cmd)
        listen("bridge", sessions["bridge"], keys.every_status)
        listen("agent-1", sessions["agent-1"], keys.sense(1))
        listen("agent-1", sessions["agent-1"], keys.clock)
        listen("spy", spy, keys.state)
        listen("spy", spy, keys.every_status)
        alive: list[str] = []
        sessions["bridge"].liveliness().declare_subscriber(
            keys.every_alive, lambda s: alive.append(str(s.key_expr)), history=True
        )
        viewer = sessions["viewer"]
        token = viewer.liveliness().declare_token(keys.alive(1))
        forged = [keys.cmd(1), keys.status(1), keys.sense(1), keys.clock, keys.state]
        deadline = time.monotonic() + 15
        while time.monotonic() < deadline:
            for key in forged:
                viewer.put(key, "viewer")
            sessions["agent-1"].put(keys.status(1), "agent")  # controls: these may pass
            sessions["bridge"].put(keys.state, "bridge")
            sessions["bridge"].put(keys.sense(1), "bridge")
            if all(
                sum(1 for r in received if r[0] == who and r[2] != "viewer") >= 10
                for who in ("bridge", "agent-1", "spy")
            ):
                break
            time.sleep(0.02)
        time.sleep(0.3)
        token.undeclare()
    finally:
        spy.close()
        for session in sessions.values():
            session.close()
    for who in ("bridge", "agent-1", "spy"):
        assert sum(1 for r in received if r[0] == who) >= 10, (who, received[-5:])
    assert [r for r in received if r[2] == "viewer"] == []
    assert keys.alive(1) not in alive


def bridge_events(bridge: harness.Proc) -> list[dict]:
    return [json.loads(line) for line in bridge.stdout.splitlines() if line.startswith("{")]


FORGED_U = (42.0, -42.0)


class Forger:
    """A client logged in as agent 4 that answers every lockstep tick with a well-formed command
    on agent 3's key: the tick's seq, a huge u. Agent 4 may hear the clock; it may not speak
    for agent 3."""

    def __init__(self, directory, endpoint: str, keys: Keys):
        self.session = session_as(directory, "agent-4", endpoint)
        self.keys = keys
        self.sent = 0
        self.lock = threading.Lock()
        self.session.declare_subscriber(keys.clock, self.on_tick)

    def on_tick(self, sample) -> None:
        tick = decode_tick(sample.payload.to_bytes())
        payload = encode_cmd(tick.tick, tick.t, *FORGED_U, tick.tick)
        self.session.put(self.keys.cmd(3), payload)
        with self.lock:
            self.sent += 1

    def close(self) -> None:
        self.session.close()


@pytest.mark.network
@pytest.mark.slow
@pytest.mark.timeout(240)
def test_a_secured_paper_formation_converges_and_agent_4_cannot_command_agent_3(tmp_path):
    out = tmp_path / "secure"
    init(PAPER, out)
    secure = load(out)
    keys = Keys(secure.run)
    record = tmp_path / "secured.mcap"
    router, endpoint = start_secured_router(out)
    forger = Forger(out, endpoint, keys)
    assert forger.session.info.routers_zid(), "agent 4's identity must be able to log in"
    bridge = harness.swarm(
        "bridge",
        PAPER,
        "--secure",
        out,
        "--connect",
        endpoint,
        "--lockstep",
        "--until-converged",
        "--seed",
        "5",
        "--record",
        record,
        "--jsonl",
        "--finish-grace",
        "3",
        # a stall of a loaded machine must not count as an agent's death, which would change
        # the run (and every exchange here goes through a TLS router)
        "--lockstep-timeout",
        "10",
        timeout=180,
    )
    bridge.wait_for_line(lambda line: '"ready"' in line, timeout=30)
    agents = [
        harness.swarm(
            "agent",
            PAPER,
            "--id",
            agent,
            "--secure",
            out,
            "--connect",
            endpoint,
            "--lockstep",
            timeout=180,
        )
        for agent in secure.agents
    ]
    bridge.wait_for_line(lambda line: '"finished"' in line, timeout=150)
    for agent in agents:
        agent.terminate()
    code = bridge.wait(30)
    forger.close()
    verdict = [e for e in bridge_events(bridge) if e["event"] == "verdict"][0]["verdict"]
    summary = {k: verdict.get(k) for k in ("converged", "stopped_by", "duration", "agents_alive")}
    assert code == 0, (summary, bridge.stderr)
    assert verdict["converged"] and verdict["stopped_by"] == "converged", summary
    assert forger.sent > 100  # the attack ran all along

    ticks = round(verdict["duration"] * 50) + 1
    for agent, row in verdict["per_agent"].items():
        assert row["delivered"] == ticks - 1 and row["malformed"] == 0, (agent, row)

    from swarm.tools.recording.reader import read_run

    run = read_run(record, agent_messages=True)
    assert run.info["secured"] == "true"
    assert not {
        k: v
        for k, v in run.info.items()
        if k not in ("config", "secured", "run", "mode", "seed", "started_at", "version", "format")
    }
    for agent, commands in run.cmd.items():
        assert commands and all(tuple(c["u"]) != FORGED_U for c in commands), agent
    secrets = list(passwords(out).values())
    raw = record.read_bytes()
    assert not any(secret.encode() in raw for secret in secrets)
    assert not any(
        secret in bridge.stdout + bridge.stderr + router.stdout + router.stderr
        for secret in secrets
    )

    # The same seed without the router, the ACL or the forger: the same trajectory, bit for bit.
    reference = tmp_path / "reference.mcap"
    result = harness.run_swarm(
        "up",
        PAPER,
        "--lockstep",
        "--until-converged",
        "--seed",
        "5",
        "--record",
        reference,
        "--json",
        timeout=150,
    )
    assert result.returncode == 0, result.stderr
    from lockstep_compare import assert_same_states

    secured_states = assert_same_states(record, reference, "secured against open")
    assert len(secured_states) > 100


@pytest.mark.network
@pytest.mark.slow
@pytest.mark.timeout(120)
def test_swarm_up_secure_runs_the_triangle_through_its_own_secured_router(tmp_path):
    out = tmp_path / "secure"
    init(TRIANGLE, out)
    record = tmp_path / "run.mcap"
    result = harness.run_swarm(
        "up",
        TRIANGLE,
        "--secure",
        out,
        "--lockstep",
        "--until-converged",
        "--record",
        record,
        "--json",
        timeout=90,
    )
    assert result.returncode == 0, result.stderr
    verdict = json.loads(result.stdout.strip().splitlines()[-1])
    assert verdict["converged"] and verdict["run"] == "triangle"
    from swarm.tools.recording.reader import read_run

    assert read_run(record).info["secured"] == "true"
    assert not any(secret in result.stdout + result.stderr for secret in passwords(out).values())
    assert harness.leftovers() == []
    assert os.path.exists(record)


@pytest.mark.slow
def test_compose_secure_gives_each_service_only_its_own_credentials(tmp_path):
    from test_compose import generated, parse_with_real_cli

    out = tmp_path / "secure"
    init(PAPER, out)
    compose = generated(tmp_path, str(PAPER), "--secure", str(out))
    secrets = compose.doc["secrets"]
    for name, secret in secrets.items():
        assert (compose.path.parent / secret["file"]).resolve().parent == out.resolve(), name
    assert "router-b" not in compose.services  # one site: secured routers cannot link yet
    for name, service in compose.services.items():
        role = service["labels"]["swarm.role"]
        given = {s["source"] for s in service.get("secrets", [])}
        if role == "agent":
            assert given == {"secure-manifest", f"agent-{service['labels']['swarm.agent']}"}, name
        elif role == "bridge":
            assert given == {"secure-manifest", "bridge"}
        elif role == "router":
            assert given == {"secure-manifest", "router-config", "router-users"}
        else:
            assert given == set() and "--secure" not in service["command"]
            continue
        assert service["command"][-2:] == ["--secure", "/run/secrets"]
        assert service["user"] == f"{os.getuid()}:0"
        parse_with_real_cli(service["command"])
    text = compose.path.read_text()
    assert not any(secret in text for secret in passwords(out).values())


def test_compose_refuses_credentials_inside_the_image_build_context(tmp_path, monkeypatch):
    from test_compose import run_swarm

    from swarm.tools.cli import cmd_deploy

    (tmp_path / "Dockerfile").write_text("FROM scratch\n")
    monkeypatch.setattr(cmd_deploy, "PROJECT_ROOT", tmp_path)
    init(TRIANGLE, tmp_path / "secure")
    output = tmp_path / "compose.yml"
    result = run_swarm(
        "compose", str(TRIANGLE), "--secure", str(tmp_path / "secure"), "-o", str(output)
    )
    assert result.exit_code == 1
    assert "inside the image's build context" in result.output
    assert not output.exists()


@pytest.mark.network
@pytest.mark.slow
@pytest.mark.timeout(120)
def test_a_secured_host_runs_each_agent_on_a_session_of_its_own_identity(tmp_path):
    """`swarm up --hosts 1 --secure`: one `swarm host --secure` process for the three
    agents; the router's ACL holds each session to one agent's keys, so the run converges
    only if every agent has its own."""
    out = tmp_path / "secure"
    init(TRIANGLE, out)
    result = harness.run_swarm(
        "up",
        TRIANGLE,
        "--secure",
        out,
        "--hosts",
        "1",
        "--lockstep",
        "--until-converged",
        "--json",
        timeout=90,
    )
    assert result.returncode == 0, result.stderr[-2000:]
    verdict = json.loads(result.stdout.strip().splitlines()[-1])
    assert verdict["converged"] and verdict["run"] == "triangle"
    assert harness.leftovers() == []


class PeerSpy:
    """A client logged in as agent 3 (a child of 1 and 2) that, every lockstep tick, puts a
    malformed broadcast on agent 1's `peer` key, and listens to its parent 1's broadcasts
    (its own to hear) and to agent 2's localisation (not its own)."""

    def __init__(self, directory, endpoint: str, keys: Keys):
        self.session = session_as(directory, "agent-3", endpoint)
        self.keys = keys
        self.sent = 0
        self.heard = {"parent_peer": 0, "other_loc": 0}
        self.lock = threading.Lock()
        self.session.declare_subscriber(keys.clock, self.on_tick)
        self.session.declare_subscriber(keys.peer(1), lambda _: self.count("parent_peer"))
        self.session.declare_subscriber(keys.loc(2), lambda _: self.count("other_loc"))

    def count(self, what: str) -> None:
        with self.lock:
            self.heard[what] += 1

    def on_tick(self, sample) -> None:
        self.session.put(self.keys.peer(1), b"{forged by agent 3")
        with self.lock:
            self.sent += 1

    def close(self) -> None:
        self.session.close()


@pytest.mark.network
@pytest.mark.slow
@pytest.mark.timeout(150)
def test_a_secured_direct_peer_triangle_converges_and_agent_3_cannot_speak_for_agent_1(tmp_path):
    """Peer mode, direct carriage, through the secured router: each agent puts its own
    `peer` and hears its parents'; a client logged in as agent 3 that puts on agent 1's
    `peer` reaches nobody (the bridge, which hears every `peer`, counts no malformed one),
    and it hears its parent's broadcasts but not agent 2's `loc`."""
    import yaml

    config = tmp_path / "triangle-peer.yaml"
    data = yaml.safe_load(TRIANGLE.read_text())
    config.write_text(yaml.safe_dump(dict(data, exchange="peer", peer_carriage="direct")))
    out = tmp_path / "secure"
    init(config, out)
    keys = Keys(load(out).run)
    router, endpoint = start_secured_router(out)
    spy = PeerSpy(out, endpoint, keys)
    common = ["--secure", out, "--connect", endpoint, "--lockstep"]
    bridge = harness.swarm(
        "bridge",
        config,
        *common,
        "--until-converged",
        "--jsonl",
        "--lockstep-timeout",
        "10",
        timeout=120,
    )
    bridge.wait_for_line(lambda line: '"ready"' in line, timeout=30)
    agents = [harness.swarm("agent", config, "--id", a, *common, timeout=120) for a in (1, 2, 3)]
    bridge.wait_for_line(lambda line: '"finished"' in line, timeout=90)
    code = bridge.wait(30)
    for agent in agents:
        agent.stop(10)
    spy.close()
    router.stop(10)
    verdict = [e for e in bridge_events(bridge) if e["event"] == "verdict"][0]["verdict"]
    assert code == 0, bridge.stderr[-2000:]
    assert verdict["converged"] and verdict["stopped_by"] == "converged", verdict
    peer = verdict["peer"]
    assert peer["carriage"] == "direct" and peer["broadcasts"] > 0, peer
    assert spy.sent > 20  # the forgery ran all along ...
    assert peer["malformed"] == 0, peer  # ... and no forged broadcast got through
    assert spy.heard["parent_peer"] > 0 and spy.heard["other_loc"] == 0, spy.heard
    assert harness.leftovers() == []
