"""`swarm compose --compat v1`: a file docker-compose 1.29 accepts, checked by its own
`config` command where a v1 is installed (Debian's docker-compose package)."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import pytest
import yaml
from test_compose import Compose, generated, run_swarm

ROOT = Path(__file__).resolve().parents[1]
TRIANGLE = str(ROOT / "configs/triangle.yaml")
FOREIGN = "3=my-agent --id {id} --connect {connect} --config {config} --zenoh-config {zenoh_config}"


def compose_v1() -> str | None:
    """A docker-compose 1.x executable, if one is installed (a v2 may come first on PATH)."""
    for candidate in {shutil.which("docker-compose"), "/usr/bin/docker-compose"}:
        if not candidate or not Path(candidate).exists():
            continue
        try:
            version = subprocess.run(
                [candidate, "version", "--short"], capture_output=True, text=True, timeout=60
            ).stdout.strip()
        except (OSError, subprocess.TimeoutExpired):
            continue
        if version.startswith("1."):
            return candidate
    return None


@pytest.mark.parametrize("args", [[], ["--sites", "3"]])
def test_the_v1_form_has_no_name_no_optional_dependency_and_mounts_the_formation(tmp_path, args):
    v2 = generated(tmp_path / "v2", TRIANGLE, *args)
    v1 = generated(tmp_path / "v1", TRIANGLE, *args, "--compat", "v1")
    assert "name" not in v1.doc and "configs" not in v1.doc
    assert f"-p {v2.doc['name']}" in v1.path.read_text()
    assert v1.services.keys() == v2.services.keys()
    for name, service in v1.services.items():
        assert "configs" not in service
        for dependency in service.get("depends_on", {}).values():
            assert "required" not in dependency
        if v2.services[name].get("configs"):
            (mount,) = [
                v for v in service["volumes"] if v.endswith(":/etc/swarm/formation.yaml:ro")
            ]
            assert (v1.path.parent / mount.split(":")[0]).resolve() == Path(TRIANGLE).resolve()
        assert service["command"] == v2.services[name]["command"]


def test_an_unknown_compat_level_is_one_error_line():
    result = run_swarm("compose", TRIANGLE, "--compat", "v3")
    assert result.exit_code == 1
    assert result.output.strip() == "error: --compat: 'v3' is not one of v2, v1"


@pytest.mark.network
@pytest.mark.slow
@pytest.mark.parametrize(
    "args", [[], ["--sites", "3"], ["--sites", "1", "--agent-cmd-for", FOREIGN]]
)
def test_docker_compose_1_29_accepts_the_v1_form_and_rejects_the_v2_one(tmp_path, args):
    v1_binary = compose_v1()
    if v1_binary is None:
        pytest.skip("no docker-compose 1.x installed (Debian: apt-get install docker-compose)")
    v1 = generated(tmp_path / "v1", TRIANGLE, *args, "--compat", "v1")
    v2 = generated(tmp_path / "v2", TRIANGLE, *args)

    def check(compose: Compose) -> subprocess.CompletedProcess:
        return subprocess.run(
            [v1_binary, "-f", str(compose.path), "--profile", "sites", "config", "-q"],
            capture_output=True,
            text=True,
            timeout=60,
            cwd=compose.path.parent,
        )

    accepted = check(v1)
    assert accepted.returncode == 0, accepted.stderr
    assert "will be ignored" not in accepted.stderr
    assert check(v2).returncode != 0
    parsed = yaml.safe_load(
        subprocess.run(
            [v1_binary, "-f", str(v1.path), "config"], capture_output=True, text=True, timeout=60
        ).stdout
    )
    assert parsed["services"].keys() == v1.services.keys()


def test_the_v1_form_with_foreign_agents_writes_their_configs_beside_it_or_refuses(tmp_path):
    v1 = generated(tmp_path, TRIANGLE, "--compat", "v1", "--agent-cmd-for", FOREIGN)
    assert "configs" not in v1.doc
    folder = v1.path.parent
    mounts = v1.services["agent-3"]["volumes"]
    assert mounts == [
        "./compose.formation-json.json:/etc/swarm/formation.json:ro",
        "./compose.zenoh-client.json:/etc/swarm/zenoh.json5:ro",
    ]
    assert json.loads((folder / "compose.formation-json.json").read_text())["name"] == "triangle"
    assert json.loads((folder / "compose.zenoh-client.json").read_text()) == {"mode": "client"}
    refused = run_swarm("compose", TRIANGLE, "--compat", "v1", "--agent-cmd-for", FOREIGN)
    assert refused.exit_code == 1 and len(refused.output.strip().splitlines()) == 1
    assert refused.output.startswith("error: --compat v1 with --agent-cmd: give -o FILE")
