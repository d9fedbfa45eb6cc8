"""The zenoh config of a `swarm router`: a zenoh session in router mode.

Kept next to the session helper and built the same way: a user's JSON5 file
(`--zenoh-config`, else `ZENOH_CONFIG`) is the base; command-line endpoints
override it; our safe defaults (loopback only, multicast scouting off) fill
only what the file leaves unset, so TLS, access control or custom endpoints in
the file are kept as written.
"""

from __future__ import annotations

import json
import os
import re

import zenoh

from formation.errors import ConfigError

DEFAULT_ROUTER_PORT = 7447
DEFAULT_ROUTER_LISTEN = f"tcp/127.0.0.1:{DEFAULT_ROUTER_PORT}"


def zenoh_error_text(error: BaseException) -> str:
    """zenoh's messages span lines and end with a Rust source location; keep one line."""
    text = re.sub(r"\s+at \S+\.rs:\d+\.?", "", str(error))
    inner = re.search(r'msg: "(.*?)", location', text)  # serde's Json5Err(Message { msg: ... })
    if inner:
        text = inner.group(1)
    text = " ".join(text.split())
    return text or type(error).__name__


def user_zenoh_config(config_file: str | None = None) -> tuple[zenoh.Config, str | None]:
    """The base config: the given file, else the file named by ZENOH_CONFIG, else zenoh's
    defaults. Returns the config and the path it came from (None for defaults)."""
    path = config_file or os.environ.get("ZENOH_CONFIG") or None
    if path is None:
        return zenoh.Config(), None
    if not os.path.isfile(path):
        raise ConfigError([f"{path}: zenoh config file not found"])
    try:
        return zenoh.Config.from_file(path), path
    except zenoh.ZError as error:
        raise ConfigError([f"{path}: invalid zenoh config: {zenoh_error_text(error)}"]) from None


def is_unset(config: zenoh.Config, key: str) -> bool:
    """True when `key` still holds zenoh's built-in default (the user's file did not set it)."""
    return json.loads(config.get_json(key)) == json.loads(zenoh.Config().get_json(key))


def insert(config: zenoh.Config, key: str, value, source: str) -> None:
    try:
        config.insert_json5(key, json.dumps(value))
    except zenoh.ZError as error:
        raise ConfigError([f"{source}: {zenoh_error_text(error)}"]) from None


def router_config(
    listen: list[str] | None = None,
    connect: list[str] | None = None,
    config_file: str | None = None,
) -> zenoh.Config:
    """A zenoh config for router mode.

    listen: endpoints to accept sessions on (default: the file's, else tcp/127.0.0.1:7447;
    listening beyond loopback must be asked for). connect: other routers to link to
    (several sites). Raises ConfigError with one line per problem.
    """
    config, path = user_zenoh_config(config_file)
    insert(config, "mode", "router", "mode")
    if listen:
        insert(config, "listen/endpoints", list(listen), "--listen")
    elif path is None or is_unset(config, "listen/endpoints"):
        insert(config, "listen/endpoints", [DEFAULT_ROUTER_LISTEN], "--listen")
    if connect:
        insert(config, "connect/endpoints", list(connect), "--connect")
    if path is None or is_unset(config, "scouting/multicast/enabled"):
        insert(config, "scouting/multicast/enabled", False, "scouting")
    # The admin space tells us the endpoints actually bound (port 0 resolved); read-only.
    if path is None or is_unset(config, "adminspace/enabled"):
        insert(config, "adminspace/enabled", True, "adminspace")
    return config


def router_locators(session: zenoh.Session, timeout: float = 2.0) -> list[str]:
    """The endpoints this router really listens on, from its own admin space."""
    zid = str(session.zid())
    for reply in session.get(f"@/{zid}/router", timeout=timeout):
        if reply.ok is not None:
            try:
                info = json.loads(reply.ok.payload.to_string())
            except (ValueError, UnicodeDecodeError):
                continue
            return [str(locator) for locator in info.get("locators", [])]
    return []
