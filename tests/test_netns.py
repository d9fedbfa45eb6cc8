"""Hosts in network namespaces: the compose topology run for real (`pytest -m netns`).

Each test builds its own switch and hosts (tests/netns.py) and removes them at the end,
even on failure. Skipped, with the reason, where namespaces are not allowed.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

import harness
from netns import Deployment, Lan, namespaces, remove_orphans, unavailable_reason, wait_for_line

pytestmark = [pytest.mark.netns, pytest.mark.network, pytest.mark.slow]

# The `swarm` of this environment, even from a virtualenv that is not activated (the
# namespaces' shells search PATH, which may not have it).
_COMMAND = harness.SWARM
SWARM = _COMMAND[0] if len(_COMMAND) == 1 else (shutil.which("swarm") or "swarm")
ROUTER_PORT = 7447


@pytest.fixture
def lan(request):
    reason = unavailable_reason()
    if reason:
        pytest.skip(reason)
    remove_orphans()
    network = Lan(request.node.name)
    request.addfinalizer(network.close)
    return network


def zenoh_client_script(role: str, endpoint: str, seconds: float) -> list[str]:
    """A bare zenoh client (not our runtime): proves the router path on its own."""
    code = textwrap.dedent(
        f"""
        import json, sys, time, zenoh
        config = zenoh.Config()
        config.insert_json5("mode", '"client"')
        config.insert_json5("connect/endpoints", json.dumps([{endpoint!r}]))
        config.insert_json5("scouting/multicast/enabled", "false")
        session = zenoh.open(config)
        try:
            print("connected", flush=True)
            if {role!r} == "pub":
                end, i = time.monotonic() + {seconds}, 0
                while time.monotonic() < end:
                    session.put("netns/probe", str(i)); i += 1; time.sleep(0.05)
            else:
                session.declare_subscriber(
                    "netns/probe", lambda s: print("got", s.payload.to_string(), flush=True))
                time.sleep({seconds})
        finally:
            session.close()
        """
    )
    return [sys.executable, "-c", code]


@pytest.mark.timeout(60)
def test_a_publisher_reaches_a_subscriber_on_another_host_through_swarm_router(lan, tmp_path):
    router = lan.add_host("router")
    alice = lan.add_host("alice")
    bob = lan.add_host("bob")

    router_log = tmp_path / "router.log"
    router_process = lan.spawn(
        router, [SWARM, "router", "--listen", f"tcp/0.0.0.0:{ROUTER_PORT}"], router_log
    )
    wait_for_line(router_log, "router ready", 20, router_process)

    sub_log, pub_log = tmp_path / "sub.log", tmp_path / "pub.log"
    subscriber = lan.spawn(
        bob, zenoh_client_script("sub", router.endpoint(ROUTER_PORT), 6.0), sub_log
    )
    wait_for_line(sub_log, "connected", 20, subscriber)
    publisher = lan.spawn(
        alice, zenoh_client_script("pub", router.endpoint(ROUTER_PORT), 3.0), pub_log
    )
    wait_for_line(sub_log, r"^got \d+", 20, subscriber)

    assert publisher.wait(20) == 0, pub_log.read_text()
    assert subscriber.wait(20) == 0, sub_log.read_text()
    received = [
        int(line.split()[1]) for line in sub_log.read_text().splitlines() if line.startswith("got ")
    ]
    assert len(received) >= 20, received
    assert received == sorted(received)
    # The router saw both clients arrive from their own hosts.
    assert router_log.read_text().count("session opened: client") >= 2


def test_the_harness_removes_every_namespace_it_made_even_when_the_test_body_fails(tmp_path):
    reason = unavailable_reason()
    if reason:
        pytest.skip(reason)
    network = Lan("cleanup")
    prefix = network.prefix
    host = network.add_host("lonely")
    sleeper = network.spawn(host, ["sleep", "60"], tmp_path / "sleep.log")
    with pytest.raises(ZeroDivisionError):
        try:
            raise ZeroDivisionError
        finally:
            network.close()
    assert sleeper.poll() is not None
    assert [name for name in namespaces() if name.startswith(prefix)] == []


def test_namespaces_left_by_a_killed_run_are_removed_by_the_next_one():
    reason = unavailable_reason()
    if reason:
        pytest.skip(reason)
    gone = subprocess.Popen(["true"])
    gone.wait()
    orphan = f"swn{gone.pid}x0dead0-orphan"
    subprocess.run(["ip", "netns", "add", orphan], check=True)
    try:
        assert orphan in remove_orphans()
        assert orphan not in namespaces()
    finally:
        subprocess.run(["ip", "netns", "del", orphan], capture_output=True)


# --- the compose topology on real hosts: router host, bridge host, one host per agent -------

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "configs" / "paper-fig1.yaml"


# The paper's formation (graph, d, K, kappa, initial box) with a speed limit. Without one,
# the quartic terms make far-away agents so fast that a 50 Hz loop with a few ms of network
# latency overshoots: across router hops about half of the unsaturated runs diverge in the
# first 0.2 s (measured). Saturation keeps the direction of
# every command and so the equilibria.
DEPLOYED_V_MAX = 2.0


def opened(log: str, kind: str) -> set[str]:
    """The zenoh ids of the `kind` sessions a router's log says were opened: a set, for
    zenoh can report one transport's opening twice (seen in a `.ci/run`: one client's
    "session opened" twice after a router restart, with no close between)."""
    prefix = f"session opened: {kind} "
    return {line[len(prefix) :].strip() for line in log.splitlines() if line.startswith(prefix)}


def deployed_paper_config(tmp_path: Path) -> Path:
    import yaml

    from swarm.formation.config import with_overrides
    from swarm.runtime.run_config import load_config

    config = with_overrides(load_config(PAPER), v_max=DEPLOYED_V_MAX)
    path = tmp_path / "paper-fig1-vmax.yaml"
    path.write_text(yaml.safe_dump(config.model_dump(mode="json"), sort_keys=False))
    return path


def deploy(lan, tmp_path, sites: int = 1) -> Deployment:
    from swarm.formation.graph import Formation
    from swarm.runtime.run_config import load_config
    from swarm.tools.cli.cmd_deploy import compose_document

    config_path = deployed_paper_config(tmp_path)
    formation = Formation(load_config(config_path))
    compose = compose_document(formation, str(config_path), None, sites=sites, image="unused")
    return Deployment(
        lan, compose, config_path, tmp_path, SWARM, profiles=("sites",) if sites > 1 else ()
    )


def start_all(deployment: Deployment) -> float:
    """Routers first (ready), then the bridge and every agent; returns the wall time of the
    bridge's `start` (all agents alive, plant time 0)."""
    for name in deployment.names("router"):
        process = deployment.start(name)
        wait_for_line(deployment.logs[name], "router ready", 30, process)
    bridge = deployment.start("bridge")
    for name in deployment.names("agent"):
        deployment.start(name)
    wait_for_line(deployment.logs["bridge"], r"bridge: start at t", 60, bridge)
    return time.monotonic()


def finish(deployment: Deployment, timeout: float = 90) -> tuple[int, object]:
    """Wait for the bridge to end the run by itself; return its exit code and the recording."""
    from swarm.tools.recording.reader import read_run

    bridge = deployment.processes["bridge"]
    try:
        code = bridge.wait(timeout)
    except subprocess.TimeoutExpired:
        raise AssertionError(
            f"bridge still running after {timeout} s:\n{deployment.logs['bridge'].read_text()[-3000:]}"
        ) from None
    (record,) = [arg for arg in deployment.argv("bridge") if arg.endswith(".mcap")]
    return code, read_run(record, agent_messages=True)


def delivered_times(run, agent: int) -> np.ndarray:
    return np.array(
        sorted(
            m["delivered_at"] for m in run.cmd.get(agent, []) if m.get("delivered_at") is not None
        )
    )


def longest_gap(
    times: np.ndarray, start: float = 0.0, end: float = float("inf")
) -> tuple[float, float]:
    """(from, to) of the longest silence between deliveries inside [start, end]."""
    inside = times[(times >= start) & (times <= end)]
    if len(inside) < 2:
        return (start, end)
    gaps = np.diff(inside)
    i = int(np.argmax(gaps))
    return float(inside[i]), float(inside[i + 1])


CUT_AGENT = 5  # parents 3 and 2; agents 4 and 6 depend on it, and 8, 9 on them
CUT_AT, CUT_FOR = 1.0, 3.0  # s after the plant starts (the formation converges at ~9 s)


def dependants(formation, agent: int) -> list[int]:
    return [a for a, role in formation.roles.items() if agent in role.parents]


def distance_errors(run, agent: int, others: list[int], t: float) -> list[float]:
    row = int(np.searchsorted(run.times, t))
    p = run.positions[min(row, len(run.times) - 1)]
    formation = run.formation
    errors = []
    for other in others:
        role = formation.roles[other]
        d = role.distances[role.parents.index(agent)]
        errors.append(abs(float(np.linalg.norm(p[other - 1] - p[agent - 1])) - d))
    return errors


@pytest.mark.timeout(150)
def test_across_two_linked_site_routers_an_agent_cut_off_goes_stale_its_dependants_hold_and_all_converge(
    lan, tmp_path
):
    # One run for two things: the formation converges across hosts through two linked site
    # routers, and an agent cut off (agent 5, at the main site) goes stale and comes back.
    deployment = deploy(lan, tmp_path, sites=2)
    assert sorted(deployment.names("router")) == ["router", "router-b"]
    start_all(deployment)
    time.sleep(CUT_AT)
    lan.unplug(deployment.hosts[f"agent-{CUT_AGENT}"])
    time.sleep(CUT_FOR)
    lan.plug(deployment.hosts[f"agent-{CUT_AGENT}"])
    code, run = finish(deployment)
    assert code == 0, deployment.logs["bridge"].read_text()[-3000:]
    assert run.verdict["converged"] and run.verdict["flipped_cliques"] == []
    assert run.verdict["agents_alive"] == 10
    for agent in run.formation.ids:
        assert len(delivered_times(run, agent)) > 50, agent
    # Site b's five agents came in through router-b, which is linked to the main router.
    site_b = deployment.logs["router-b"].read_text()
    assert len(opened(site_b, "client")) == 5, site_b
    assert "session opened: router" in site_b
    main_router = deployment.logs["router"].read_text()
    # the main site's five, each once (the cut agent's may have been opened again)
    assert len(opened(main_router, "client")) == 5, main_router
    assert "session opened: router" in main_router and "session opened: peer" in main_router

    # The bridge heard nothing from the cut agent for most of the cut, and the others went on.
    gap_from, gap_to = longest_gap(delivered_times(run, CUT_AGENT))
    assert gap_to - gap_from >= CUT_FOR - 1.0, (gap_from, gap_to)
    assert gap_from < CUT_AT + 2.0
    for agent in run.formation.ids:
        if agent != CUT_AGENT:
            quiet_from, quiet_to = longest_gap(delivered_times(run, agent), gap_from, gap_to)
            assert quiet_to - quiet_from < 0.5, (agent, quiet_from, quiet_to)
    assert len(delivered_times(run, CUT_AGENT)[delivered_times(run, CUT_AGENT) > gap_to]) > 50

    # Its last command expired (cmd_timeout) and the watchdog held it in place.
    hold_from = gap_from + run.config.cmd_timeout + 0.1
    held = (run.times >= hold_from) & (run.times <= gap_to)
    track = run.positions[held, CUT_AGENT - 1]
    assert len(track) > 10 and np.ptp(track, axis=0).max() < 1e-9

    # The agent itself saw its measurements go stale and counted it.
    stale = {
        agent: max((s["stale_ticks"] for s in run.status if s["id"] == agent), default=0)
        for agent in run.formation.ids
    }
    expected = (gap_to - gap_from - run.config.stale_after) * run.config.rate_hz
    assert stale[CUT_AGENT] >= 0.5 * expected, stale
    assert all(stale[agent] < 0.2 * stale[CUT_AGENT] for agent in stale if agent != CUT_AGENT), (
        stale
    )

    # Its dependants (their commands kept coming, above) closed up on where it stood: their
    # distance errors to it shrank while it was held, instead of waiting or running off.
    held_dependants = dependants(run.formation, CUT_AGENT)
    assert sorted(held_dependants) == [4, 6, 8, 9]
    before = distance_errors(run, CUT_AGENT, held_dependants, hold_from)
    after = distance_errors(run, CUT_AGENT, held_dependants, gap_to)
    assert max(after) <= max(0.5 * max(before), 0.05), (before, after)


ROUTER_DOWN_AT, ROUTER_DOWN_FOR = 1.5, 1.5  # s after the plant starts


@pytest.mark.timeout(150)
def test_after_a_router_restart_every_session_reconnects_without_restarting_any_agent(
    lan, tmp_path
):
    deployment = deploy(lan, tmp_path)
    start_all(deployment)
    agents = {name: deployment.processes[name] for name in deployment.names("agent")}
    time.sleep(ROUTER_DOWN_AT)
    assert lan.stop(deployment.processes["router"]) == 0
    first_router_log = deployment.logs["router"]
    time.sleep(ROUTER_DOWN_FOR)
    router = deployment.start("router", log_suffix="-restarted")
    wait_for_line(deployment.logs["router"], "router ready", 30, router)
    code, run = finish(deployment)
    assert code == 0, deployment.logs["bridge"].read_text()[-3000:]
    assert run.verdict["converged"]

    # The same agent processes ran throughout; none exited or was started again.
    assert all(process.poll() is None for process in agents.values())
    assert (
        deployment.processes["router"] is router and first_router_log != deployment.logs["router"]
    )
    # Every session came back to the new router: the bridge (a peer) and all ten agents.
    log = deployment.logs["router"].read_text()
    assert len(opened(log, "client")) == 10 and opened(log, "peer"), log
    # In the recording: every agent fell silent while the router was away, then came back.
    for agent in run.formation.ids:
        times = delivered_times(run, agent)
        gap_from, gap_to = longest_gap(times)
        assert gap_to - gap_from >= ROUTER_DOWN_FOR - 0.5, (agent, gap_from, gap_to)
        assert len(times[times > gap_to]) > 25, agent
