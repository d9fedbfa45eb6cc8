"""Hosts in network namespaces: the compose topology run for real (`pytest -m netns`).

Each test builds its own switch and hosts (tests/netns.py) and removes them at the end,
even on failure. Skipped, with the reason, where namespaces are not allowed.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import textwrap

import pytest

from netns import Lan, namespaces, remove_orphans, unavailable_reason, wait_for_line

pytestmark = [pytest.mark.netns, pytest.mark.network, pytest.mark.slow]

SWARM = shutil.which("swarm") or "swarm"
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
    router_process = lan.spawn(router, [SWARM, "router", "--listen", f"tcp/0.0.0.0:{ROUTER_PORT}"], router_log)
    wait_for_line(router_log, "router ready", 20, router_process)

    sub_log, pub_log = tmp_path / "sub.log", tmp_path / "pub.log"
    subscriber = lan.spawn(bob, zenoh_client_script("sub", router.endpoint(ROUTER_PORT), 6.0), sub_log)
    wait_for_line(sub_log, "connected", 20, subscriber)
    publisher = lan.spawn(alice, zenoh_client_script("pub", router.endpoint(ROUTER_PORT), 3.0), pub_log)
    wait_for_line(sub_log, r"^got \d+", 20, subscriber)

    assert publisher.wait(20) == 0, pub_log.read_text()
    assert subscriber.wait(20) == 0, sub_log.read_text()
    received = [int(line.split()[1]) for line in sub_log.read_text().splitlines() if line.startswith("got ")]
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
            1 / 0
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
