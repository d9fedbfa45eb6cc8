"""The generated JSON Schemas: every message a real run sends validates against them, and
the recording embeds the same schemas (docs/protocol.md, "Messages")."""

from __future__ import annotations

import json
import threading

import jsonschema
import pytest

import harness
from harness import CONFIGS
from swarm.runtime.schemas import MODELS, recorded_schema, wire_schema, wire_schemas

TRIANGLE = CONFIGS / "triangle.yaml"


def test_every_schema_is_a_valid_draft_2020_12_schema_and_status_lists_every_field():
    for schema in wire_schemas().values():
        jsonschema.Draft202012Validator.check_schema(schema)
    status = wire_schema("status")
    assert set(status["properties"]) == set(MODELS["status"].model_fields)


def test_the_schemas_reject_what_the_decoders_reject():
    sense = jsonschema.Draft202012Validator(wire_schema("sense"))
    assert sense.is_valid({"v": 1, "seq": 3, "t": 0.06, "rel": {"1": [0.5, -1.0]}})
    for bad in (
        {"v": 2, "seq": 3, "t": 0.06, "rel": {}},
        {"v": 1, "seq": -1, "t": 0.0, "rel": {}},
        {"v": 1, "seq": 3, "t": 0.0, "rel": {"x": [0, 0]}},
        {"v": 1, "seq": 3, "t": 0.0, "rel": {}, "z": 1},
        {"v": 1, "seq": 3, "t": 0.0, "rel": {"1": [0.0]}},
    ):
        assert not sense.is_valid(bad), bad


@pytest.mark.network
def test_swarm_schema_writes_one_file_per_wire_message(tmp_path):
    result = harness.run_swarm("schema", "--out", tmp_path / "s", timeout=60)
    assert result.returncode == 0, result.stderr
    for name in MODELS:
        assert json.loads((tmp_path / "s" / f"{name}.json").read_text()) == wire_schema(name)


@pytest.mark.network
@pytest.mark.slow
@pytest.mark.timeout(120)
@pytest.mark.parametrize("mode", ["lockstep", "wall"])
def test_every_message_of_a_real_run_validates_and_the_recording_embeds_the_same_schemas(
    tmp_path, mode
):
    """A triangle run, with a zenoh subscriber of the test listening to everything."""
    import zenoh
    from mcap.reader import make_reader

    endpoint = harness.free_endpoint()
    run = f"schemas-check-{mode}"
    lockstep = ["--lockstep"] if mode == "lockstep" else []
    record = tmp_path / "run.mcap"
    bridge = harness.swarm(
        "bridge",
        TRIANGLE,
        "--run",
        run,
        "--listen",
        endpoint,
        *lockstep,
        "--duration",
        "1.5",
        "--record",
        record,
        "--finish-grace",
        "3",
        "--jsonl",
        timeout=90,
    )
    bridge.wait_for_line(lambda line: '"ready"' in line, timeout=30)
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    seen: list[tuple[str, bytes]] = []
    lock = threading.Lock()

    def capture(sample) -> None:
        with lock:
            seen.append((str(sample.key_expr), sample.payload.to_bytes()))

    session = zenoh.open(conf)
    try:
        subscriber = session.declare_subscriber(f"swarm/{run}/**", capture)
        agents = [
            harness.swarm(
                "agent",
                TRIANGLE,
                "--id",
                agent,
                "--run",
                run,
                "--connect",
                endpoint,
                *lockstep,
                timeout=90,
            )
            for agent in (1, 2, 3)
        ]
        bridge.wait_for_line(lambda line: '"finished"' in line, timeout=60)
        for agent in agents:
            agent.terminate()
        for agent in agents:
            assert agent.wait(10) == 0
        assert bridge.wait(30) in (0, 3), bridge.stderr  # 3: not converged in 1.5 s, which is fine
        subscriber.undeclare()
    finally:
        session.close()

    kind_of = {
        "sense": "sense",
        "cmd": "cmd",
        "status": "status",
        "clock": "tick",
        "state": "state",
    }
    counts = dict.fromkeys(kind_of.values(), 0)
    validators = {
        name: jsonschema.Draft202012Validator(schema) for name, schema in wire_schemas().items()
    }
    for key, payload in seen:
        kind = kind_of[key.rsplit("/", 1)[1]]
        errors = list(validators[kind].iter_errors(json.loads(payload)))
        assert not errors, f"{key}: {payload[:200]!r}: {errors[0].message}"
        counts[kind] += 1
    if not lockstep:
        assert counts.pop("tick") == 0  # no clock on the wall clock
    assert all(counts.values()), counts  # every kind of message was seen (and validated)
    finals = [json.loads(p) for k, p in seen if k.endswith("/status") and json.loads(p)["final"]]
    assert len(finals) == 3

    embedded, validators = {}, {}
    recorded = 0
    with open(record, "rb") as handle:
        for schema, channel, message in make_reader(handle).iter_messages():
            name = channel.topic.rsplit("/", 1)[1]
            if name not in ("sense", "cmd", "status", "state"):
                continue
            if name not in embedded:  # each schema checked once, then used for each message
                embedded[name] = json.loads(schema.data)
                jsonschema.Draft202012Validator.check_schema(embedded[name])
                validators[name] = jsonschema.Draft202012Validator(embedded[name])
            validators[name].validate(json.loads(message.data))
            recorded += 1
    assert recorded > 0
    assert embedded == {name: recorded_schema(name) for name in ("sense", "cmd", "status", "state")}
