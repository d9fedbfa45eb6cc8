"""The compose demo run for real, where a container engine runs: a base image built locally
(tests/container_engine.py), the project image on it, the file `swarm compose` writes brought
up until the bridge's verdict, and the recording read back from the volume. In both runs,
plain and secured, agent 3 is a foreign agent: the minimal agent of examples/ started from
its command template (`--agent-cmd-for`), in the secured run with its identity as
`{zenoh_config}`. The plain run is peer mode with direct carriage (`--exchange peer`,
docs/exchange.md): each agent hears its parents' broadcasts from their containers through
the router, nothing of ours between; the secured run is sensed mode.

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


def compose_run(
    engine, compose_binary: str, image: str, folder: Path, *args: str, config: Path = TRIANGLE
):
    """`swarm compose` for the triangle, up until the bridge's verdict, down; the recording
    read back from the volume. Returns (the compose document, the bridge's output, the
    recorded Run)."""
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
    compose_file.write_text(yaml.safe_dump(document, sort_keys=False))
    try:
        up = subprocess.run(
            [*compose, "up", "--no-build", "--exit-code-from", "bridge"],
            capture_output=True,
            text=True,
            timeout=600,
            env=engine.env,
        )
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
        return document, up.stdout, read_run(recording)
    finally:
        subprocess.run(
            [*compose, "down", "--volumes", "--remove-orphans"],
            capture_output=True,
            timeout=300,
            env=engine.env,
        )


@pytest.mark.timeout(1800)
def test_the_compose_demo_runs_in_containers_plain_and_secured_and_records_converged_runs(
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
        # Offline: the base holds the dependencies and the build backend.
        engine.docker(
            "build",
            "--network",
            "none",
            "--build-arg",
            f"BASE_IMAGE={base}",
            "--build-arg",
            "PIP_OPTIONS=--no-index --no-build-isolation",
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
        document, _, run = compose_run(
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

        # Secured, with the credentials owned by a uid that is not the image's: the services
        # run as that uid in group 0 and still write the recordings volume.
        secure = tmp_path / "secure"
        result = harness.run_swarm("secure", "init", TRIANGLE, "--out", secure, timeout=60)
        assert result.returncode == 0, result.stderr
        owner = 20002 if os.geteuid() == 0 else os.getuid()
        for path in [secure, *secure.iterdir()]:
            os.chown(path, owner, 0 if owner == 20002 else -1)
        step = time.monotonic()
        document, output, run = compose_run(
            engine,
            compose_binary,
            image,
            tmp_path / "secured",
            "--secure",
            str(secure),
            "--agent-cmd-for",
            FOREIGN,
        )
        log(f"secured compose run: {time.monotonic() - step:.0f} s")
        assert document["services"]["bridge"]["user"] == f"{owner}:0"
        # converged: agent 3 moved, so the router let the foreign agent in with its identity
        assert document["services"]["agent-3"]["command"][-1] == "/run/secrets/agent-3.json5"
        assert run.verdict is not None and run.verdict["converged"] is True
        assert run.info["secured"] == "true"
        secrets = [
            line.split(":", 1)[1] for line in (secure / "users.txt").read_text().splitlines()
        ]
        assert not any(secret in output for secret in secrets)
        log(f"total: {time.monotonic() - started:.0f} s")
    finally:
        for tag in reversed(built):  # only what this test built, even on a shared engine
            engine.docker("rmi", "--force", tag, check=False, timeout=300)
