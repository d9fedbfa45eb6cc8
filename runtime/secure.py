"""Identities and key-level access control of one secured run (docs/security.md).

A secure directory, written by `swarm secure init`, holds:

    secure.json          the run id, the formation's name, the identities' names (no secrets)
    router.json5         the router's zenoh config: user/password authentication and the ACL
    users.txt            the router's password dictionary (user:password lines), mode 0600
    <identity>.json5     one zenoh client config per identity (agent-<k>, bridge, viewer),
                         with that identity's user and password, mode 0600 (the router's
                         own identity, for links between routers, is in router.json5)

Authentication is zenoh's `transport/auth/usrpwd`; authorisation is zenoh's
`access_control`, default deny, subjects by username, enforced by the router. So every
secured process is a zenoh client of a secured router and none of them listens.

The ACL is generated from the formation here and nowhere else:
- agent k puts `agent/k/cmd` and `agent/k/status`, declares the liveliness token
  `alive/k`, and subscribes to `agent/k/sense` and `clock`; in peer mode
  (docs/exchange.md) it also puts its own `agent/k/peer` and subscribes to its own `loc`
  and `heard` (the simulated channel) and to its parents' `peer` (direct carriage), and
  to no other agent's;
- the bridge puts every `sense`, `clock` and `state` (peer mode: every `loc` and
  `heard`), subscribes to every `cmd` and `status` (peer mode: every `peer`), declares
  `alive/bridge` and watches `alive/*`;
- a viewer subscribes to `state` and every `status`, and puts nothing;
- a router (the link of a site router to the main one) carries the run's keys.
"""

from __future__ import annotations

import json
import os
import secrets
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Mapping, Optional

from swarm.runtime import ros2_acl
from swarm.runtime.errors import SwarmRuntimeError
from swarm.runtime.keys import BRIDGE, Keys
from swarm.runtime.ros2_face import Ros2Names

MANIFEST = "secure.json"
ROUTER_CONFIG = "router.json5"
DICTIONARY = "users.txt"
BRIDGE_ID = "bridge"
VIEWER_ID = "viewer"
ROUTER_ID = "router"
SECRET_MODE = 0o600
FORMAT_VERSION = 1

# The router's own limits (docs/security.md, "What an outsider can still do"). zenoh's
# defaults let 100 idle TCP connections that never start a handshake lock every new
# session out for 10 s at a time; handshakes of honest processes take milliseconds.
ACCEPT_PENDING = 512  # handshakes in progress at once (zenoh: 100); each holds a socket
ACCEPT_TIMEOUT_MS = 2000  # to finish one (zenoh: 10 s), then the connection is closed
# No message through the router is longer: the receivers refuse (and count) anything over
# runtime.messages.MAX_MESSAGE_BYTES; this stops the far larger ones before they cost anyone.
ROUTER_MAX_MESSAGE_BYTES = 1 << 20

# Every message kind zenoh's ACL knows; a rule names the ones it allows.
PUB = ["put", "delete"]
WATCH = ["declare_liveliness_subscriber", "liveliness_query"]  # ingress: watching tokens
WATCHED = ["liveliness_token", "reply"]  # egress: the tokens (and a query's replies) it gets


class SecureError(SwarmRuntimeError, ValueError):
    """A secure directory is missing, incomplete or does not fit the formation; one line."""


def agent_identity(agent: int) -> str:
    return f"agent-{agent}"


def identities(agent_ids: Iterable[int]) -> list[str]:
    return [*(agent_identity(a) for a in agent_ids), BRIDGE_ID, VIEWER_ID, ROUTER_ID]


def _rule(rule_id: str, flows: list[str], messages: list[str], key_exprs: list[str]) -> dict:
    return {
        "id": rule_id,
        "permission": "allow",
        "flows": flows,
        "messages": messages,
        "key_exprs": key_exprs,
    }


def access_control(
    keys: Keys, agent_ids: Iterable[int], parents: Optional[Mapping[int, Iterable[int]]] = None
) -> dict:
    """zenoh's `access_control` section for the run: default deny, one policy per identity.

    A put is checked where it enters the router (ingress, from the publisher) and where it
    leaves (egress, to each subscriber); a declaration likewise. Both ends are listed, so a
    sample passes only when its sender may send it and its receiver may receive it.
    `parents`: each agent's parents in the formation, whose broadcasts it may hear directly
    (peer mode, direct carriage); none without it. The peer rules are always written: the
    exchange is a run flag (`--exchange peer`), not fixed when the directory is made.
    """
    agent_ids = list(agent_ids)
    parents = {} if parents is None else {a: list(p) for a, p in parents.items()}
    ros2 = Ros2Names(keys.run)  # the same run on the ROS 2 face (runtime/ros2_acl.py)
    every_sense = f"{keys.prefix}/agent/*/sense"
    rules: list[dict] = []
    subjects: list[dict] = []
    policies: list[dict] = []

    def grant(identity: str, identity_rules: list[dict]) -> None:
        rules.extend(identity_rules)
        subjects.append({"id": identity, "usernames": [identity]})
        policies.append(
            {"id": identity, "rules": [r["id"] for r in identity_rules], "subjects": [identity]}
        )

    for agent in agent_ids:
        me = agent_identity(agent)
        own_out = [keys.cmd(agent), keys.status(agent), keys.peer(agent)]
        # peer mode: its own fix and what the channel hands it, or its parents' broadcasts
        heard = [keys.loc(agent), keys.heard(agent), *map(keys.peer, parents.get(agent, ()))]
        own_in = [keys.sense(agent), keys.clock, *heard]
        grant(
            me,
            [
                _rule(f"{me}-put", ["ingress"], PUB, own_out),
                _rule(f"{me}-token", ["ingress"], ["liveliness_token"], [keys.alive(agent)]),
                _rule(f"{me}-subscribe", ["ingress"], ["declare_subscriber"], own_in),
                _rule(f"{me}-receive", ["egress"], ["put"], own_in),
                # Whoever subscribes to what it publishes (write-side filtering needs to know).
                _rule(
                    f"{me}-interest",
                    ["egress"],
                    ["declare_subscriber"],
                    [*own_out, keys.every_cmd, keys.every_status, keys.every_peer],
                ),
                *_ros2_agent_rules(me, ros2, agent, parents.get(agent, ())),
            ],
        )
    every_loc, every_heard = f"{keys.prefix}/agent/*/loc", f"{keys.prefix}/agent/*/heard"
    bridge_out = [every_sense, keys.clock, keys.state, every_loc, every_heard]
    bridge_in = [keys.every_cmd, keys.every_status, keys.every_peer]
    grant(
        BRIDGE_ID,
        [
            _rule("bridge-put", ["ingress"], PUB, bridge_out),
            _rule("bridge-subscribe", ["ingress"], ["declare_subscriber"], bridge_in),
            _rule("bridge-receive", ["egress"], ["put"], bridge_in),
            _rule("bridge-interest", ["egress"], ["declare_subscriber"], bridge_out),
            _rule("bridge-token", ["ingress"], ["liveliness_token"], [keys.alive(BRIDGE)]),
            _rule(
                "bridge-watch",
                ["ingress"],
                ["declare_liveliness_subscriber", "liveliness_query"],
                [keys.every_alive],
            ),
            _rule(
                "bridge-watch-receive",
                ["egress"],
                ["liveliness_token", "reply"],
                [keys.every_alive],
            ),
            *_ros2_bridge_rules(ros2),
        ],
    )
    viewer_in = [keys.state, keys.every_status]
    grant(
        VIEWER_ID,
        [
            _rule("viewer-subscribe", ["ingress"], ["declare_subscriber"], viewer_in),
            _rule("viewer-receive", ["egress"], ["put"], viewer_in),
            *_ros2_viewer_rules(ros2),
        ],
    )
    everything = [f"{keys.prefix}/**", *ros2_acl.everything(ros2)]
    all_messages = [
        "put",
        "delete",
        "declare_subscriber",
        "query",
        "declare_queryable",
        "reply",
        "liveliness_token",
        "declare_liveliness_subscriber",
        "liveliness_query",
    ]
    grant(ROUTER_ID, [_rule("router-link", ["ingress", "egress"], all_messages, everything)])
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def _ros2_agent_rules(me: str, ros2: Ros2Names, agent: int, parents=()) -> list[dict]:
    """Agent k on the ROS 2 face (`--ros2`): its own topics and tokens (peer mode: its
    parents' broadcasts too), and the graph."""
    own_out = ros2_acl.agent_puts(ros2, agent)
    own_in = ros2_acl.agent_subscribes(ros2, agent, parents)
    graph = [ros2_acl.graph(ros2)]
    return [
        _rule(f"{me}-ros2-put", ["ingress"], PUB, own_out),
        _rule(
            f"{me}-ros2-tokens",
            ["ingress"],
            ["liveliness_token"],
            ros2_acl.agent_tokens(ros2, agent, parents),
        ),
        _rule(f"{me}-ros2-subscribe", ["ingress"], ["declare_subscriber"], own_in),
        _rule(f"{me}-ros2-receive", ["egress"], ["put"], own_in),
        _rule(
            f"{me}-ros2-interest",
            ["egress"],
            ["declare_subscriber"],
            [*own_out, *ros2_acl.bridge_subscribes(ros2)],
        ),
        _rule(f"{me}-ros2-watch", ["ingress"], WATCH, graph),
        _rule(f"{me}-ros2-watch-receive", ["egress"], WATCHED, graph),
    ]


def _ros2_bridge_rules(ros2: Ros2Names) -> list[dict]:
    """The bridge on the ROS 2 face: every agent's neighbors, /clock, state; every cmd_vel."""
    out, into = ros2_acl.bridge_puts(ros2), ros2_acl.bridge_subscribes(ros2)
    graph = [ros2_acl.graph(ros2)]
    return [
        _rule("bridge-ros2-put", ["ingress"], PUB, out),
        _rule("bridge-ros2-subscribe", ["ingress"], ["declare_subscriber"], into),
        _rule("bridge-ros2-receive", ["egress"], ["put"], into),
        _rule("bridge-ros2-interest", ["egress"], ["declare_subscriber"], out),
        _rule(
            "bridge-ros2-tokens", ["ingress"], ["liveliness_token"], ros2_acl.bridge_tokens(ros2)
        ),
        _rule("bridge-ros2-watch", ["ingress"], WATCH, graph),
        _rule("bridge-ros2-watch-receive", ["egress"], WATCHED, graph),
    ]


def _ros2_viewer_rules(ros2: Ros2Names) -> list[dict]:
    """A viewer on the ROS 2 face: the state's PoseArray, and the graph (to find it)."""
    into, graph = ros2_acl.viewer_subscribes(ros2), [ros2_acl.graph(ros2)]
    return [
        _rule("viewer-ros2-subscribe", ["ingress"], ["declare_subscriber"], into),
        _rule("viewer-ros2-receive", ["egress"], ["put"], into),
        _rule("viewer-ros2-watch", ["ingress"], WATCH, graph),
        _rule("viewer-ros2-watch-receive", ["egress"], WATCHED, graph),
    ]


def router_config(
    keys: Keys,
    agent_ids: Iterable[int],
    dictionary_file: str,
    router_password: str,
    parents: Optional[Mapping[int, Iterable[int]]] = None,
) -> dict:
    """The router's zenoh config: usrpwd (its dictionary, and its own identity for links to
    other routers) and the ACL. Endpoints are left to `swarm router --listen`."""
    return {
        "mode": "router",
        "transport": {
            "auth": {
                "usrpwd": {
                    "user": ROUTER_ID,
                    "password": router_password,
                    "dictionary_file": dictionary_file,
                }
            },
            "unicast": {"accept_pending": ACCEPT_PENDING, "accept_timeout": ACCEPT_TIMEOUT_MS},
            "link": {"rx": {"max_message_size": ROUTER_MAX_MESSAGE_BYTES}},
        },
        "access_control": access_control(keys, agent_ids, parents),
    }


def client_config(identity: str, password: str) -> dict:
    return {
        "mode": "client",
        "transport": {"auth": {"usrpwd": {"user": identity, "password": password}}},
    }


# --- writing a secure directory ---------------------------------------------------------


def _write_new(path: Path, text: str, mode: int = SECRET_MODE) -> None:
    """Create the file, which must not exist yet (O_EXCL; a symlink there is not followed),
    with its mode from the start (a secret is never world-readable, even briefly)."""
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW
    fd = os.open(path, flags, mode)
    try:
        os.fchmod(fd, mode)
        data = text.encode()
        while data:
            data = data[os.write(fd, data) :]
    finally:
        os.close(fd)


def check_out_directory(out: Path) -> None:
    """An existing `--out` must be a directory of ours that nobody else can write: else
    another user could have planted a file or a link there for us to write through."""
    try:
        info = os.stat(out)
    except FileNotFoundError:
        return
    except OSError as error:
        raise SecureError(f"--out {out}: cannot read ({error.strerror or error})") from None
    import stat

    if not stat.S_ISDIR(info.st_mode):
        raise SecureError(f"--out {out}: exists and is not a directory")
    if info.st_uid != os.geteuid():
        raise SecureError(f"--out {out}: owned by another user (uid {info.st_uid}); not writing")
    if info.st_mode & 0o022:
        raise SecureError(
            f"--out {out}: others can write it (mode {stat.S_IMODE(info.st_mode):o}); not writing"
        )


def new_password() -> str:
    return secrets.token_urlsafe(24)  # 192 bits; no ':' (the dictionary's separator)


def write_directory(
    out: Path,
    run: str,
    formation_name: str,
    agent_ids: list[int],
    parents: Optional[Mapping[int, Iterable[int]]] = None,
) -> list[str]:
    """Write every file of a secure directory for the run; returns the identities written.
    New passwords every time: running it again over a directory rotates every credential.
    `parents`: each agent's parents (for peer mode's direct carriage; `access_control`)."""
    import tempfile

    keys = Keys(run)
    check_out_directory(out)
    out.mkdir(mode=0o700, parents=True, exist_ok=True)
    check_out_directory(out)  # as made (or found by now)
    os.chmod(out, 0o700)
    names = identities(agent_ids)
    passwords = {name: new_password() for name in names}
    files = {
        f"{name}.json5": json.dumps(client_config(name, passwords[name]), indent=2) + "\n"
        for name in names
        if name != ROUTER_ID  # the router's goes into router.json5
    }
    files[DICTIONARY] = "".join(f"{name}:{passwords[name]}\n" for name in names)
    dictionary = str((out / DICTIONARY).resolve())
    router = router_config(keys, agent_ids, dictionary, passwords[ROUTER_ID], parents)
    files[ROUTER_CONFIG] = json.dumps(router, indent=2) + "\n"
    manifest = {
        "format": FORMAT_VERSION,
        "run": run,
        "formation": formation_name,
        "agents": agent_ids,
        "identities": names,
    }
    # Every file is made new in a fresh private directory, then renamed into place: a rename
    # replaces whatever entry was there (a symlink itself, never its target).
    fresh = Path(tempfile.mkdtemp(prefix=".new-", dir=out))
    try:
        for name, text in files.items():
            _write_new(fresh / name, text)
        _write_new(fresh / MANIFEST, json.dumps(manifest, indent=2) + "\n", 0o644)
        for name in [*files, MANIFEST]:
            os.replace(fresh / name, out / name)
    finally:
        for left in fresh.iterdir():
            left.unlink()
        fresh.rmdir()
    return names


# --- reading one ------------------------------------------------------------------------


@dataclass(frozen=True)
class SecureDir:
    path: Path
    run: str
    formation: str
    agents: tuple[int, ...]

    def identity_file(self, identity: str) -> Path:
        file = self.path / f"{identity}.json5"
        if not file.is_file():
            raise SecureError(
                f"--secure {self.path}: no credentials for {identity} ({file.name} missing)"
            )
        return file

    def router_file(self) -> Path:
        file = self.path / ROUTER_CONFIG
        if not file.is_file():
            raise SecureError(f"--secure {self.path}: {ROUTER_CONFIG} missing")
        return file

    def dictionary_file(self) -> Path:
        file = self.path / DICTIONARY
        if not file.is_file():
            raise SecureError(f"--secure {self.path}: {DICTIONARY} missing")
        return file

    def check_formation(self, name: str, agent_ids: Iterable[int]) -> None:
        if name != self.formation or tuple(agent_ids) != self.agents:
            raise SecureError(
                f"--secure {self.path}: made for formation {self.formation!r} "
                f"({len(self.agents)} agents), not {name!r}; run `swarm secure init` for it"
            )

    def check_run(self, run: Optional[str]) -> str:
        """The run id: the directory's; a different --run cannot pass its ACL."""
        if run is not None and run != self.run:
            raise SecureError(
                f"--run {run}: the credentials in {self.path} are for run {self.run!r} only"
            )
        return self.run


def load(path: str | Path) -> SecureDir:
    path = Path(path)
    manifest_file = path / MANIFEST
    if not manifest_file.is_file():
        raise SecureError(
            f"--secure {path}: not a secure directory ({MANIFEST} missing; "
            "make one with `swarm secure init CONFIG --out DIR`)"
        )
    try:
        manifest = json.loads(manifest_file.read_text())
        return SecureDir(
            path=path,
            run=str(manifest["run"]),
            formation=str(manifest["formation"]),
            agents=tuple(int(a) for a in manifest["agents"]),
        )
    except (OSError, ValueError, KeyError, TypeError) as error:
        raise SecureError(f"--secure {path}: {MANIFEST} is unreadable ({error})") from None


# --- using one --------------------------------------------------------------------------


def secured_client(config, identity_file: Path, connect: list[str]):
    """Turn a process's zenoh config into a secured client's: its identity's user and
    password, client mode, the router's endpoints, and no listener (a listener would be a
    way in around the router's ACL). Returns the same `zenoh.Config`."""
    try:
        identity = json.loads(identity_file.read_text())["transport"]["auth"]["usrpwd"]
        user, password = str(identity["user"]), str(identity["password"])
    except (OSError, ValueError, KeyError, TypeError):
        raise SecureError(f"{identity_file}: unreadable credentials") from None
    if not connect:
        raise SecureError(
            "connect: a secured process needs the router's endpoint (--connect ENDPOINT)"
        )
    config.insert_json5("mode", '"client"')
    config.insert_json5("listen/endpoints", "[]")
    config.insert_json5("connect/endpoints", json.dumps(connect))
    config.insert_json5("transport/auth/usrpwd/user", json.dumps(user))
    config.insert_json5("transport/auth/usrpwd/password", json.dumps(password))
    return config


def secured_router(config, secure: SecureDir):
    """The router's zenoh config with the directory's dictionary, wherever it is mounted now."""
    config.insert_json5(
        "transport/auth/usrpwd/dictionary_file", json.dumps(str(secure.dictionary_file().resolve()))
    )
    return config
