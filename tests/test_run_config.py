"""The run's config: the formation's schema plus `transport:`, one file (docs/design.md#the-config)."""

from __future__ import annotations

import pytest

from swarm.formation import config as formation_config
from swarm.formation.config import FormationConfig, with_overrides
from swarm.formation.errors import ConfigError
from swarm.runtime.run_config import RunConfig, TransportConfig, load_config, parse_config

TRIANGLE = {"name": "t", "d": 1.0, "K": 20.0, "triangles": [[1, 2, 3]]}


def test_a_run_config_carries_transport_and_is_a_formation_config():
    config = parse_config({**TRIANGLE, "transport": {"connect": ["tcp/127.0.0.1:7447"]}})
    assert isinstance(config, RunConfig) and isinstance(config, FormationConfig)
    assert config.transport == TransportConfig(connect=["tcp/127.0.0.1:7447"])
    assert parse_config(TRIANGLE).transport == TransportConfig()
    assert "transport" not in FormationConfig.model_fields


def test_the_pure_schema_refuses_transport_as_an_unknown_key():
    with pytest.raises(ConfigError) as error:
        formation_config.parse_config({**TRIANGLE, "transport": {}})
    assert error.value.lines == ["transport: unknown key"]


def test_bad_transport_values_are_one_line_each_naming_the_field():
    document = {**TRIANGLE, "transport": {"mode": "router", "lowlatency": 3, "bogus": 1}}
    with pytest.raises(ConfigError) as error:
        parse_config(document)
    assert error.value.lines == [
        "transport.mode: Input should be 'peer' or 'client'",
        "transport.lowlatency: Input should be a valid boolean, unable to interpret input",
        "transport.bogus: unknown key",
    ]


def test_overrides_and_round_trips_keep_the_run_schema(tmp_path):
    config = parse_config({**TRIANGLE, "transport": {"lowlatency": True}})
    changed = with_overrides(config, K=5.0)
    assert type(changed) is RunConfig and changed.transport.lowlatency and changed.K == 5.0
    assert parse_config(config.model_dump(mode="json")) == config
    path = tmp_path / "run.yaml"
    path.write_text("name: t\nd: 1.0\nK: 20.0\ntriangles: [[1, 2, 3]]\ntransport: {mode: peer}\n")
    assert load_config(path).transport.mode == "peer"


def test_the_twin_models_a_run_config_whatever_its_transport():
    from swarm.formation.twin import unsupported

    config = parse_config({**TRIANGLE, "transport": {"lowlatency": True, "mode": "peer"}})
    assert unsupported(config) is None
    assert "law" in unsupported(with_overrides(config, law="distance_only"))
