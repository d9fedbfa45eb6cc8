"""The `state` key of a real bridge process: valid JSON of the `State` schema, in the same
bytes as the recording's `/state` (one encoder, runtime.messages.StateEncoder)."""

from __future__ import annotations

import json

import pytest

import harness
from harness import CONFIGS

TRIANGLE = CONFIGS / "triangle.yaml"


@pytest.mark.network
@pytest.mark.slow
@pytest.mark.timeout(120)
def test_a_bridge_publishes_state_as_the_schema_says_and_in_the_recordings_bytes(tmp_path):
    from swarm.runtime.keys import Keys
    from swarm.runtime.messages import State, StateEncoder
    from swarm.runtime.run_config import TransportConfig
    from swarm.runtime.session import open_session, zenoh_config

    endpoint = harness.free_endpoint()
    keys = Keys("state-wire")
    received: list[bytes] = []
    session = open_session(zenoh_config(TransportConfig(), "bridge", listen=[endpoint]))
    try:
        session.declare_subscriber(keys.state, lambda s: received.append(s.payload.to_bytes()))
        record = tmp_path / "run.mcap"
        # no agents: the plant stands still, so every position on the wire is the recorded one
        result = harness.run_swarm(
            "bridge",
            TRIANGLE,
            "--run",
            keys.run,
            "--connect",
            endpoint,
            "--duration",
            "1",
            "--start-timeout",
            "0.5",
            "--record",
            record,
            "--json",
            timeout=90,
        )
        assert result.returncode == 3, result.stderr[-2000:]
    finally:
        session.close()
    assert len(received) >= 3, result.stderr[-2000:]
    from mcap.reader import make_reader

    with open(record, "rb") as handle:
        recorded = [m.data for _, _, m in make_reader(handle).iter_messages(topics=["/state"])]
    first = json.loads(recorded[0])
    flat = [x for agent in ("1", "2", "3") for x in first["positions"][agent]]
    encoder = StateEncoder([1, 2, 3])
    assert recorded[0] == encoder.encode(first["t"], flat)
    for payload in received:
        state = json.loads(payload, parse_constant=lambda constant: pytest.fail(constant))
        assert State.model_validate_json(payload).positions.keys() == {1, 2, 3}
        assert payload == encoder.encode(state["t"], flat)
