"""The bridge and the agents reaching each other only through zenoh routers, on loopback:
one router, two linked routers ("two sites"), and a zenoh JSON5 file instead of flags."""

from __future__ import annotations

import json
import os

import pytest

import harness

pytestmark = [pytest.mark.network, pytest.mark.slow]

TRIANGLE = harness.CONFIGS / "triangle.yaml"


def start_router(*args: str) -> tuple[harness.Proc, str]:
    router = harness.swarm("router", "--listen", "tcp/127.0.0.1:0", *args, timeout=120)
    line = router.wait_for_line(lambda text: "listening on" in text, timeout=20)
    router.wait_for_line(lambda text: text.strip() == "router ready", timeout=20)
    return router, line.split("listening on ")[1].strip()


def sessions(router: harness.Proc, kind: str) -> int:
    return router.stdout.count(f"session opened: {kind}")


def run_bridge(*args: str, env: dict | None = None) -> harness.Proc:
    return harness.swarm(
        "bridge",
        *args,
        "--until-converged",
        "--duration",
        "30",
        "--json",
        timeout=90,
        env=None if env is None else {**os.environ, **env},
    )


def verdict_of(bridge: harness.Proc) -> dict:
    code = bridge.wait(timeout=80)
    assert code == 0, bridge.stderr[-3000:]
    return json.loads(bridge.stdout.strip().splitlines()[-1])


def agents(
    *connects: list[str], extra: tuple[str, ...] = (), env: dict | None = None
) -> list[harness.Proc]:
    started = []
    for agent, connect in enumerate(connects, start=1):
        flags = [arg for endpoint in connect for arg in ("--connect", endpoint)]
        started.append(
            harness.swarm(
                "agent",
                TRIANGLE,
                "--id",
                agent,
                *flags,
                *extra,
                timeout=90,
                env=None if env is None else {**os.environ, **env},
            )
        )
    return started


def stop(processes: list[harness.Proc]) -> None:
    for process in processes:
        process.terminate()
    for process in processes:
        assert process.wait(10) == 0, process.stderr[-2000:]


@pytest.mark.timeout(120)
def test_the_bridge_and_the_agents_meet_only_through_one_router_and_converge(tmp_path):
    router, endpoint = start_router()
    record = tmp_path / "run.mcap"
    bridge = run_bridge(TRIANGLE, "--connect", endpoint, "--record", record)
    started = agents([endpoint], [endpoint], [endpoint])
    verdict = verdict_of(bridge)
    assert verdict["converged"] and verdict["agents_alive"] == 3
    assert all(stats["delivered"] > 20 for stats in verdict["per_agent"].values())
    assert sessions(router, "client") == 3 and sessions(router, "peer") == 1, router.stdout
    assert record.stat().st_size > 0
    stop(started)


@pytest.mark.timeout(120)
def test_agents_at_a_second_site_reach_the_bridge_through_two_linked_routers():
    site_a, endpoint_a = start_router()
    site_b, endpoint_b = start_router("--connect", endpoint_a)
    site_b.wait_for_line(lambda line: "session opened: router" in line, timeout=20)
    bridge = run_bridge(TRIANGLE, "--connect", endpoint_a)
    # As in the compose file's `sites` profile: own router first, the main one as fallback.
    started = agents([endpoint_a], [endpoint_b, endpoint_a], [endpoint_b, endpoint_a])
    verdict = verdict_of(bridge)
    assert verdict["converged"] and verdict["agents_alive"] == 3
    assert sessions(site_a, "client") == 1 and sessions(site_a, "peer") == 1, site_a.stdout
    assert sessions(site_b, "client") == 2, site_b.stdout
    stop(started)


@pytest.mark.timeout(120)
def test_every_process_takes_its_endpoints_from_a_zenoh_file_by_flag_environment_or_config(
    tmp_path,
):
    router, endpoint = start_router()
    zenoh_file = tmp_path / "site.json5"
    zenoh_file.write_text(
        f'{{ connect: {{ endpoints: ["{endpoint}"] }} }}  // JSON5, as users write it'
    )

    # transport.config_file in the formation config: agent 1, with no endpoint flag at all.
    in_config = tmp_path / "triangle-with-file.yaml"
    in_config.write_text(TRIANGLE.read_text() + f"transport:\n  config_file: {zenoh_file}\n")
    bridge = run_bridge(TRIANGLE, env={"ZENOH_CONFIG": str(zenoh_file)})  # the environment variable
    first = harness.swarm("agent", in_config, "--id", 1, timeout=90)
    rest = [
        harness.swarm("agent", TRIANGLE, "--id", agent, "--zenoh-config", zenoh_file, timeout=90)
        for agent in (2, 3)
    ]  # the flag
    verdict = verdict_of(bridge)
    assert verdict["converged"] and verdict["agents_alive"] == 3
    assert sessions(router, "client") == 3 and sessions(router, "peer") == 1, router.stdout
    stop([first, *rest])
