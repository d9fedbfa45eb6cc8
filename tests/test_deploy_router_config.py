"""The router's zenoh config from the one session helper (role "router"): safe defaults,
a user's JSON5 file, command-line overrides."""

from __future__ import annotations

import json

import pytest

from swarm.formation.errors import ConfigError
from swarm.runtime.run_config import TransportConfig
from swarm.runtime.session import zenoh_config, zenoh_error_text


def router_config(listen=None, connect=None, config_file=None):
    return zenoh_config(
        TransportConfig(config_file=config_file), "router", listen=listen, connect=connect
    )


def value(config, key):
    return json.loads(config.get_json(key))


@pytest.fixture(autouse=True)
def no_zenoh_config_env(monkeypatch):
    monkeypatch.delenv("ZENOH_CONFIG", raising=False)


def test_a_router_listens_on_loopback_port_7447_with_multicast_scouting_off_by_default():
    config = router_config()
    assert value(config, "mode") == "router"
    assert value(config, "listen/endpoints") == ["tcp/127.0.0.1:7447"]
    assert value(config, "scouting/multicast/enabled") is False
    assert value(config, "connect/endpoints") == []


def test_listen_and_connect_flags_set_the_endpoints():
    config = router_config(["tcp/0.0.0.0:7447", "tcp/127.0.0.1:7500"], ["tcp/10.0.0.1:7447"])
    assert value(config, "listen/endpoints") == ["tcp/0.0.0.0:7447", "tcp/127.0.0.1:7500"]
    assert value(config, "connect/endpoints") == ["tcp/10.0.0.1:7447"]


def test_a_users_file_keeps_its_endpoints_and_scouting_unless_flags_override_them(tmp_path):
    file = tmp_path / "site.json5"
    file.write_text(
        """{ // a user's file: JSON5, comments allowed
          listen: { endpoints: ["tcp/127.0.0.1:7600"] },
          scouting: { multicast: { enabled: true } },
          transport: { link: { tx: { lease: 3000 } } },
        }"""
    )
    config = router_config(config_file=str(file))
    assert value(config, "mode") == "router"
    assert value(config, "listen/endpoints") == ["tcp/127.0.0.1:7600"]
    assert value(config, "scouting/multicast/enabled") is True
    assert value(config, "transport/link/tx/lease") == 3000

    overridden = router_config(listen=["tcp/127.0.0.1:7601"], config_file=str(file))
    assert value(overridden, "listen/endpoints") == ["tcp/127.0.0.1:7601"]


def test_a_file_that_sets_nothing_about_endpoints_still_gets_the_loopback_default(tmp_path):
    file = tmp_path / "lease.json5"
    file.write_text("{ transport: { link: { tx: { lease: 4000 } } } }")
    config = router_config(config_file=str(file))
    assert value(config, "listen/endpoints") == ["tcp/127.0.0.1:7447"]
    assert value(config, "scouting/multicast/enabled") is False
    assert value(config, "transport/link/tx/lease") == 4000


def test_the_zenoh_config_environment_variable_names_the_file(tmp_path, monkeypatch):
    file = tmp_path / "env.json5"
    file.write_text('{ listen: { endpoints: ["tcp/127.0.0.1:7602"] } }')
    monkeypatch.setenv("ZENOH_CONFIG", str(file))
    assert value(router_config(), "listen/endpoints") == ["tcp/127.0.0.1:7602"]


def test_a_flag_file_wins_over_the_environment_variable(tmp_path, monkeypatch):
    env_file, flag_file = tmp_path / "env.json5", tmp_path / "flag.json5"
    env_file.write_text('{ listen: { endpoints: ["tcp/127.0.0.1:7603"] } }')
    flag_file.write_text('{ listen: { endpoints: ["tcp/127.0.0.1:7604"] } }')
    monkeypatch.setenv("ZENOH_CONFIG", str(env_file))
    assert value(router_config(config_file=str(flag_file)), "listen/endpoints") == [
        "tcp/127.0.0.1:7604"
    ]


@pytest.mark.parametrize(
    "text, expected",
    [
        ("{ listen: ", "expected"),
        ('{ mode: "rooter" }', "unknown variant `rooter`"),
        ("{ no_such_key: 1 }", "unknown field `no_such_key`"),
    ],
)
def test_a_broken_zenoh_file_is_one_clear_line_naming_the_file(tmp_path, text, expected):
    file = tmp_path / "broken.json5"
    file.write_text(text)
    with pytest.raises(ConfigError) as raised:
        router_config(config_file=str(file))
    (line,) = raised.value.lines
    assert line.startswith(f"transport.config_file: {file}: ")
    assert expected in line
    assert "\n" not in line and ".rs:" not in line and "Json5Err" not in line


def test_a_missing_zenoh_file_is_reported_as_not_found(tmp_path):
    with pytest.raises(ConfigError, match="zenoh config file not found"):
        router_config(config_file=str(tmp_path / "absent.json5"))


def test_zenoh_error_text_drops_the_rust_source_location_and_newlines():
    error = RuntimeError("bad thing\n  | here\n at /root/.cargo/x/src/lib.rs:1486.")
    assert zenoh_error_text(error) == "bad thing | here"


def test_zenoh_error_text_keeps_only_the_message_of_a_json5_error():
    error = RuntimeError(
        'Json5Err(Message { msg: "unknown variant `rooter`", location: Some(Location '
        "{ line: 1, column: 1 }) }) at /root/.cargo/x/config.rs:86."
    )
    assert zenoh_error_text(error) == "unknown variant `rooter`"
