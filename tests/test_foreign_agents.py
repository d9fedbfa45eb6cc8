"""`swarm up --agent-cmd / --agent-cmd-for`: the user's executables as agents, beside ours."""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import pytest

import harness
from harness import CONFIGS, ROOT
from lockstep_compare import assert_same_states
from swarm.tools.launch.foreign_agents import ForeignAgents

PAPER = CONFIGS / "paper-fig1.yaml"
MINIMAL = ROOT / "examples" / "minimal_agent" / "agent.py"
MINIMAL_CMD = (
    f"{sys.executable} {MINIMAL} --id {{id}} --run {{run}} --connect {{connect}} "
    "--config {config} --lockstep {lockstep}"
)


def test_templates_fill_every_placeholder_and_the_specific_one_wins(tmp_path):
    from swarm.formation.config import load_config

    config = load_config(PAPER)
    foreign = ForeignAgents.parse(
        "env A={id}", ["4,5=env B={id}:{run}:{connect}:{rate_hz}:{lockstep}:{config}"], range(1, 11)
    )
    foreign.prepare(config, str(tmp_path / "r.mcap"))
    assert foreign.args(1, run="r", connect="tcp/x:1", rate_hz=50, lockstep=False) == ["env", "A=1"]
    assert foreign.args(5, run="r", connect="tcp/x:1", rate_hz=50, lockstep=True) == [
        "env",
        f"B=5:r:tcp/x:1:50.0:true:{tmp_path / 'r.config.json'}",
    ]
    assert json.loads((tmp_path / "r.config.json").read_text())["triangles"][0] == [1, 2, 3]
    assert foreign.logs[4] == tmp_path / "r.agent-4.log"


@pytest.mark.network
@pytest.mark.slow
@pytest.mark.parametrize(
    "args, message",
    [
        (["--agent-cmd", "env {nope}"], "unknown placeholder {nope}"),
        (["--agent-cmd-for", "11=env {id}"], "'11' is not an agent id"),
        (["--agent-cmd-for", "4"], "must be IDS=TEMPLATE"),
        (["--agent-cmd", "no-such-program-here {id}"], "cannot find the program"),
        (["--agent-cmd", "env {id}", "--hosts", "2"], "cannot be combined"),
    ],
)
def test_bad_agent_templates_give_one_error_line_and_exit_1(args, message):
    result = harness.run_swarm("up", PAPER, *args, timeout=60)
    assert result.returncode == 1
    assert result.stderr.strip().startswith("error: ") and message in result.stderr, result.stderr
    assert len(result.stderr.strip().splitlines()) == 1


@pytest.mark.network
@pytest.mark.slow
@pytest.mark.timeout(300)
def test_the_paper_formation_with_agents_4_to_6_as_minimal_agents_converges_as_with_ours(tmp_path):
    record = tmp_path / "mixed.mcap"
    result = harness.run_swarm(
        "up",
        PAPER,
        "--lockstep",
        "--until-converged",
        "--record",
        record,
        "--json",
        "--agent-cmd-for",
        f"4,5,6={MINIMAL_CMD}",
        timeout=150,
    )
    verdict = json.loads(result.stdout.strip().splitlines()[-1])
    assert result.returncode == 0 and verdict["converged"], result.stderr
    assert verdict["flipped_cliques"] == []
    assert set(verdict["agent_logs"]) == {"4", "5", "6"}
    for agent in ("4", "5", "6"):  # the minimal agents answered every tick of the run
        row = verdict["per_agent"][agent]
        assert (
            row["alive"] and row["deaths"] == 0 and row["sent"] == verdict["per_agent"]["1"]["sent"]
        )
        assert (tmp_path / f"mixed.agent-{agent}.log").exists()
    assert f"agent 4 (--agent-cmd) log: {tmp_path / 'mixed.agent-4.log'}" in result.stderr
    # the minimal agents compute what ours do, to the bit: the same run with ours only
    # records the same ground truth
    ours = tmp_path / "ours.mcap"
    result = harness.run_swarm(
        "up", PAPER, "--lockstep", "--until-converged", "--record", ours, "--json", timeout=150
    )
    assert result.returncode == 0, result.stderr
    assert_same_states(record, ours, "minimal agents 4-6 against ours")


def state_bytes(path) -> list[tuple[int, bytes]]:
    from mcap.reader import make_reader

    with open(path, "rb") as handle:
        reader = make_reader(handle)
        messages = reader.iter_messages(topics=["/state"])
        return [(m.log_time, bytes(m.data)) for _s, _c, m in messages]


@pytest.mark.network
@pytest.mark.slow
def test_compose_runs_the_users_agents_from_their_image_with_the_config_as_json(tmp_path):
    import yaml

    out = tmp_path / "docker-compose.yml"
    result = harness.run_swarm(
        "compose",
        PAPER,
        "-o",
        out,
        "--agent-image",
        "me/agent:1",
        "--agent-cmd-for",
        "4,5=my-agent --id {id} --run {run} --connect {connect} --config {config}",
        timeout=60,
    )
    assert result.returncode == 0, result.stderr
    document = yaml.safe_load(out.read_text())
    services = document["services"]
    for agent in (4, 5):
        service = services[f"agent-{agent}"]
        assert service["image"] == "me/agent:1" and "build" not in service
        assert service["command"] == [
            "my-agent",
            "--id",
            str(agent),
            "--run",
            "paper-fig1",
            "--connect",
            "tcp/router:7447",
            "--config",
            "/etc/swarm/formation.json",
        ]
        assert service["configs"] == [
            {"source": "formation-json", "target": "/etc/swarm/formation.json"},
            {"source": "zenoh-client", "target": "/etc/swarm/zenoh.json5"},
        ]
    assert services["agent-6"]["command"][:2] == ["swarm", "agent"]  # ours, as before
    assert json.loads(document["configs"]["zenoh-client"]["content"]) == {"mode": "client"}
    mounted = json.loads(document["configs"]["formation-json"]["content"])
    assert mounted["triangles"] == [list(t) for t in yaml.safe_load(PAPER.read_text())["triangles"]]
    bad = harness.run_swarm("compose", PAPER, "--agent-image", "me/agent:1", timeout=60)
    assert (
        bad.returncode == 1
        and bad.stderr.strip() == "error: --agent-image: needs --agent-cmd or --agent-cmd-for"
    )


@pytest.mark.network
@pytest.mark.slow
@pytest.mark.timeout(120)
def test_the_triangle_converges_with_every_agent_a_minimal_agent_and_no_recording():
    result = harness.run_swarm(
        "up",
        CONFIGS / "triangle.yaml",
        "--lockstep",
        "--until-converged",
        "--json",
        "--agent-cmd",
        MINIMAL_CMD,
        timeout=100,
    )
    verdict = json.loads(result.stdout.strip().splitlines()[-1])
    assert result.returncode == 0 and verdict["converged"], result.stderr
    logs = verdict["agent_logs"]
    assert set(logs) == {"1", "2", "3"}
    folders = {Path(path).parent for path in logs.values()}
    assert len(folders) == 1
    folder = folders.pop()
    assert (folder / "run.config.json").exists() and folder.name.startswith("swarm-agents-")
    shutil.rmtree(folder)


def test_zenoh_config_is_a_plain_client_config_or_in_a_secured_run_the_agents_identity(tmp_path):
    from swarm.formation.config import load_config
    from swarm.runtime.secure import write_directory

    config = load_config(CONFIGS / "triangle.yaml")
    foreign = ForeignAgents.parse("env Z={zenoh_config}", [], range(1, 4))
    foreign.prepare(config, str(tmp_path / "plain" / "r.mcap"))
    (word,) = foreign.args(2, run="r", connect="tcp/x:1", rate_hz=50, lockstep=False)[1:]
    plain = Path(word.removeprefix("Z="))
    assert plain == tmp_path / "plain" / "r.zenoh.json5"
    assert json.loads(plain.read_text()) == {"mode": "client"}
    secure = tmp_path / "secure"
    write_directory(secure, "triangle", "triangle", [1, 2, 3])
    foreign.prepare(config, str(tmp_path / "secured" / "r.mcap"), str(secure))
    (word,) = foreign.args(2, run="triangle", connect="tcp/x:1", rate_hz=50, lockstep=False)[1:]
    assert word == f"Z={(secure / 'agent-2.json5').resolve()}"
    assert not (tmp_path / "secured" / "r.zenoh.json5").exists()  # no copy of a secret


@pytest.mark.network
@pytest.mark.slow
def test_compose_secure_gives_a_foreign_agent_its_identity_as_zenoh_config(tmp_path):
    import yaml

    secure = tmp_path / "secure"
    made = harness.run_swarm("secure", "init", CONFIGS / "triangle.yaml", "--out", secure)
    assert made.returncode == 0, made.stderr
    out = tmp_path / "compose.yml"
    result = harness.run_swarm(
        "compose",
        CONFIGS / "triangle.yaml",
        "-o",
        out,
        "--secure",
        secure,
        "--agent-cmd-for",
        "3=my-agent --id {id} --connect {connect} --zenoh-config {zenoh_config}",
        timeout=60,
    )
    assert result.returncode == 0, result.stderr
    services = yaml.safe_load(out.read_text())["services"]
    mine = services["agent-3"]
    assert mine["command"] == [
        "my-agent",
        "--id",
        "3",
        "--connect",
        "tcp/router:7447",
        "--zenoh-config",
        "/run/secrets/agent-3.json5",
    ]  # the template as written: no --secure added to the user's command
    assert {"source": "agent-3", "target": "agent-3.json5"} in mine["secrets"]
    assert mine["user"] == services["agent-2"]["user"]  # the credentials' owner, as ours
    assert services["agent-2"]["command"][-2:] == ["--secure", "/run/secrets"]


@pytest.mark.network
@pytest.mark.slow
@pytest.mark.timeout(150)
def test_a_secured_run_with_minimal_agents_converges_through_the_routers_acl(tmp_path):
    """A foreign agent joins a --secure run with its identity ({zenoh_config}); the ACL
    still holds it to its own keys (docs/security.md), so converging needs every key right."""
    secure = tmp_path / "secure"
    made = harness.run_swarm("secure", "init", CONFIGS / "triangle.yaml", "--out", secure)
    assert made.returncode == 0, made.stderr
    record = tmp_path / "secured.mcap"
    result = harness.run_swarm(
        "up",
        CONFIGS / "triangle.yaml",
        "--secure",
        secure,
        "--lockstep",
        "--until-converged",
        "--json",
        "--record",
        record,
        "--agent-cmd-for",
        f"2,3={MINIMAL_CMD} --zenoh-config {{zenoh_config}}",
        timeout=120,
    )
    assert result.returncode == 0, (result.stdout[-2000:], result.stderr[-2000:])
    verdict = json.loads(result.stdout.strip().splitlines()[-1])
    assert verdict["converged"] and set(verdict["agent_logs"]) == {"2", "3"}
    secrets = [line.split(":", 1)[1] for line in (secure / "users.txt").read_text().splitlines()]
    for log in verdict["agent_logs"].values():
        assert not any(secret in Path(log).read_text() for secret in secrets)
    without = harness.run_swarm(
        "up",
        CONFIGS / "triangle.yaml",
        "--secure",
        secure,
        "--lockstep",
        "--duration",
        "1",
        "--json",
        "--agent-cmd-for",
        f"3={MINIMAL_CMD}",  # no identity: the router refuses its session
        timeout=120,
    )
    # refused, the agent exits before the run starts: the run ends at once, naming it and
    # its log, rather than blaming the law (issue 26)
    assert without.returncode == 1, (without.stdout[-2000:], without.stderr[-2000:])
    last = without.stderr.strip().splitlines()[-1]
    assert last.startswith("error: up: agent 3 exited with status") and "its log:" in last
