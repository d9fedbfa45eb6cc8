"""`--live`: the run served over the Foxglove WebSocket protocol while it runs (docs/live.md).

A real `websockets` client speaks the protocol to a real bridge: it negotiates the
subprotocol, reads serverInfo and the advertised channels, subscribes, and decodes the
`/scene` messages it receives as `foxglove.SceneUpdate` (JSON, checked against the
advertised JSON Schema) with the agents where `/state` has them.
"""

from __future__ import annotations

import json
import re

import jsonschema
import numpy as np
import pytest
from foxglove_client import FoxgloveClient

import harness
from swarm.sim_bridge.foxglove_scene import SCENE_UPDATE_SCHEMA
from swarm.tools.cli.main import with_live_port

TRIANGLE = str(harness.CONFIGS / "triangle.yaml")


def _lockstep_agents(ready: dict) -> list:
    """The triangle's three agents, answering the ticks of the bridge that said `ready`."""
    return [
        harness.swarm(
            "agent",
            TRIANGLE,
            "--id",
            str(a),
            "--run",
            ready["run"],
            "--connect",
            ready["connect"],
            "--lockstep",
            timeout=120,
        )
        for a in (1, 2, 3)
    ]


def test_live_alone_means_foxglove_s_default_port():
    assert with_live_port(["up", "c.yaml", "--live"]) == ["up", "c.yaml", "--live", "8765"]
    assert with_live_port(["up", "--live", "--lockstep", "c"]) == [
        "up",
        "--live",
        "8765",
        "--lockstep",
        "c",
    ]
    assert with_live_port(["up", "c.yaml", "--live", "0"]) == ["up", "c.yaml", "--live", "0"]


def _ready(bridge) -> dict:
    return json.loads(bridge.wait_for_line(lambda text: '"ready"' in text, timeout=60))


@pytest.mark.network
@pytest.mark.slow
def test_a_foxglove_client_sees_the_scene_of_a_running_bridge_with_agents_where_state_has_them():
    # pictures go out at a wall-clock rate and lockstep runs as fast as the machine allows, so
    # the run is long in plant time and ends when the viewer has seen enough
    bridge = harness.swarm(
        "bridge", TRIANGLE, "--lockstep", "--jsonl", "--duration", "600", "--live", "0", timeout=120
    )
    ready = _ready(bridge)
    assert ready["live"].startswith("ws://127.0.0.1:")
    client = FoxgloveClient(ready["live"])
    assert client.subprotocol == "foxglove.sdk.v1"
    assert client.server_info["op"] == "serverInfo"
    scene = client.channels["/scene"]
    assert (scene["encoding"], scene["schemaName"], scene["schemaEncoding"]) == (
        "json",
        "foxglove.SceneUpdate",
        "jsonschema",
    )
    assert {"/state", "/status", "/events", "/agent/1/sense", "/agent/3/cmd"} <= set(
        client.channels
    )
    advertised_schema = json.loads(scene["schema"])
    assert advertised_schema == SCENE_UPDATE_SCHEMA
    client.subscribe("/scene", "/state", "/agent/3/cmd")

    # the run starts only once every agent is alive: nothing is missed while subscribing
    agents = _lockstep_agents(ready)
    scenes, states, cmds = {}, {}, 0
    for topic, log_time, payload in client.messages(timeout=60):
        if topic == "/scene":
            scenes[log_time] = json.loads(payload)
        elif topic == "/state":
            states[log_time] = json.loads(payload)
        elif topic == "/agent/3/cmd":
            cmds += 1
            assert json.loads(payload)["delivered_at"] is not None
        if len(set(scenes) & set(states)) >= 3 and cmds:
            break
    client.close()
    bridge.terminate()
    assert bridge.wait(60) in (0, 3)
    for agent in agents:  # agents run until stopped
        agent.terminate()
        assert agent.wait(30) == 0

    both = sorted(set(scenes) & set(states))
    assert len(both) >= 3, (len(scenes), len(states))
    assert cmds > 0
    for log_time in both:
        update = scenes[log_time]
        jsonschema.validate(update, advertised_schema)
        (entity,) = update["entities"]
        assert entity["timestamp"]["sec"] * 10**9 + entity["timestamp"]["nsec"] == log_time
        drawn = np.array(
            [[s["pose"]["position"]["x"], s["pose"]["position"]["y"]] for s in entity["spheres"]]
        )
        state = states[log_time]
        assert round(state["t"] * 1e9) == log_time
        truth = np.array([state["positions"][str(a)] for a in (1, 2, 3)])
        assert np.allclose(drawn, truth, atol=1e-4)
    # the agents moved while the viewer watched
    assert not np.allclose(states[both[0]]["positions"]["3"], states[both[-1]]["positions"]["3"])


def _stalled_client(port: int):
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "live_stalled_client", harness.ROOT / "benchmarks" / "live_stalled_client.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.stalled_client(port)


def _bridge_run(live_client: bool) -> tuple[dict, float]:
    """A lockstep triangle run by hand; with `live_client`, a client that subscribes to every
    topic and never reads is connected before the agents start. (verdict, s from finish to exit)"""
    import time

    port = harness.free_port()
    args = ["bridge", TRIANGLE, "--lockstep", "--jsonl", "--duration", "3"]
    if live_client:
        args += ["--live", str(port)]
    bridge = harness.swarm(*args, timeout=120)
    ready = _ready(bridge)
    client = _stalled_client(port) if live_client else None
    agents = _lockstep_agents(ready)
    try:
        bridge.wait_for_line(lambda text: '"finished"' in text, timeout=90)
        finished = time.monotonic()
        for agent in agents:
            agent.terminate()
        assert bridge.wait(60) in (0, 3)
        exit_after = time.monotonic() - finished
    finally:
        if client is not None:
            client.close()
    verdict = next(
        json.loads(line)["verdict"] for line in bridge.stdout.splitlines() if '"verdict"' in line
    )
    return verdict, exit_after


@pytest.mark.network
@pytest.mark.slow
def test_a_stalled_viewer_changes_nothing_in_the_run_and_does_not_hold_the_bridge_at_the_end():
    alone, _ = _bridge_run(live_client=False)
    watched, exit_after = _bridge_run(live_client=True)
    for key in (
        "converged",
        "convergence_time",
        "final_max_edge_error",
        "flips",
        "duration",
        "samples",
    ):
        assert watched[key] == alone[key], key
    # the agents' final statuses (--finish-grace 0 here) and a 1 s wait for the live server at most
    assert exit_after < 15, exit_after


@pytest.mark.network
@pytest.mark.slow
def test_swarm_up_live_announces_where_to_connect_and_runs_as_without():
    result = harness.run_swarm(
        "up", TRIANGLE, "--lockstep", "--duration", "1", "--live", "0", "--json", timeout=120
    )
    assert result.returncode in (0, 3), result.stderr
    assert re.search(r"^up: live: open ws://127\.0\.0\.1:\d+ in Foxglove", result.stderr, re.M), (
        result.stderr
    )
    assert json.loads(result.stdout)["duration"] == pytest.approx(1.0)


def test_the_live_server_takes_every_call_the_recorder_takes():
    """The bridge hands the same calls to both (sim_bridge/live.py's Tee); a keyword the
    recorder grew and the live server lacks would kill the bridge of a --live run."""
    import inspect

    from swarm.sim_bridge.live import LiveServer, Tee
    from swarm.sim_bridge.recorder import Recorder

    for name in Tee.CALLS:
        recorded = inspect.signature(getattr(Recorder, name)).parameters
        served = inspect.signature(getattr(LiveServer, name)).parameters
        assert set(recorded) <= set(served), (name, set(recorded) - set(served))
    bridge_calls = {
        "state",
        "scene",
        "plant",
        "sense_raw",
        "cmd_raw",
        "status",
        "event",
        "maybe_flush",
        "close",
    }
    assert bridge_calls <= set(Tee.CALLS)
