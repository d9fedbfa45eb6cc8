"""`swarm compose --secure DIR`: the compose file of a secured run (docs/security.md).

Each service gets, as compose `secrets` (files mounted under /run/secrets), the run's
manifest and only its own credentials: agent k its `agent-k.json5`, the bridge
`bridge.json5`, every router `router.json5` and the password dictionary. Every swarm
command gets `--secure /run/secrets`.

Compose mounts file secrets as they are on the host (it ignores `uid` and `mode` outside
swarm mode), and the credentials are readable by their owner only; so the services that
read them run as the files' owner (numeric uid, group 0, which may write the recordings
volume, see the Dockerfile).
"""

from __future__ import annotations

import os
from pathlib import Path

from swarm.runtime.secure import BRIDGE_ID, DICTIONARY, MANIFEST, ROUTER_CONFIG, agent_identity

SECRETS_DIR = "/run/secrets"


def _secret(name: str, file_name: str) -> dict:
    return {"source": name, "target": file_name}


def _secure_command(command: list[str]) -> list[str]:
    return [*command, "--secure", SECRETS_DIR]


def secure_document(document: dict, directory: Path, relative_dir: str) -> dict:
    """The compose dict with the secrets of `directory` (written `relative_dir` from the
    compose file) added to every service that talks on the bus."""
    owner = directory.stat().st_uid
    files = {
        "secure-manifest": MANIFEST,
        "router-config": ROUTER_CONFIG,
        "router-users": DICTIONARY,
    }
    manifest = _secret("secure-manifest", MANIFEST)
    for service in document["services"].values():
        role = service.get("labels", {}).get("swarm.role")
        if role == "router":
            wanted = [
                manifest,
                _secret("router-config", ROUTER_CONFIG),
                _secret("router-users", DICTIONARY),
            ]
        elif role == "bridge":
            wanted = [manifest, _secret(BRIDGE_ID, f"{BRIDGE_ID}.json5")]
            files[BRIDGE_ID] = f"{BRIDGE_ID}.json5"
        elif role == "agent":
            identity = agent_identity(int(service["labels"]["swarm.agent"]))
            wanted = [manifest, _secret(identity, f"{identity}.json5")]
            files[identity] = f"{identity}.json5"
        else:
            continue  # `analyze` reads the recording only
        service["command"] = _secure_command(service["command"])
        service["secrets"] = wanted
        service["user"] = f"{owner}:0"
    document["secrets"] = {name: {"file": f"{relative_dir}/{file}"} for name, file in files.items()}
    return document


def inside(path: Path, folder: Path) -> bool:
    path, folder = path.resolve(), folder.resolve()
    return path == folder or folder in path.parents


def relative_to(path: Path, out_dir: Path) -> str:
    rel = Path(os.path.relpath(path.resolve(), out_dir)).as_posix()
    return rel if rel.startswith((".", "/")) else f"./{rel}"
