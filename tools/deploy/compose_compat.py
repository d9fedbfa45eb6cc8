"""`swarm compose --compat v1`: the compose file in the form docker-compose 1.29 accepts.

Compose v1 (the Python docker-compose, last 1.29) predates two things the v2 file uses:
- the top-level `name` (the project name): v1 takes it from `-p NAME` (or the folder);
- file `configs` outside swarm mode (v1 ignores them): the formation file becomes a
  read-only bind mount at the same place;
- `depends_on: {service: {required: false}}` (Compose v2.20+): v1 has no optional
  dependency, so a site agent depends on the main router only. It still tries its own site
  router first and falls back to the main one, so with the `sites` profile an agent that
  starts before its site router is up links to the main router instead.
"""

from __future__ import annotations

from swarm.tools.errors import fail

COMPAT_LEVELS = ("v2", "v1")


def v1_document(document: dict) -> dict:
    document = dict(document)
    document.pop("name", None)
    configs = document.pop("configs", {})
    inline = sorted(name for name, config in configs.items() if "file" not in config)
    if inline:  # `--agent-cmd`'s formation JSON is an inline config (`content:`, Compose 2.23+)
        fail(
            f"--compat v1: not yet with --agent-cmd / --agent-cmd-for (config {inline[0]!r} is "
            "inline, which Compose v1 cannot mount); use --compat v2"
        )
    files = {name: config["file"] for name, config in configs.items()}
    for service in document["services"].values():
        mounts = [f"{files[c['source']]}:{c['target']}:ro" for c in service.pop("configs", [])]
        if mounts:
            service["volumes"] = [*mounts, *service.get("volumes", [])]
        depends_on = service.get("depends_on")
        if not depends_on:
            continue
        kept = {
            name: {k: v for k, v in dependency.items() if k != "required"}
            for name, dependency in depends_on.items()
            if dependency.get("required", True)
        }
        service["depends_on"] = kept
    return document


def v1_header(project: str) -> list[str]:
    return [
        f"# Compose v1 form (docker-compose 1.29): give the project name with -p {project}, e.g.",
        f"# docker-compose -p {project} up --exit-code-from bridge",
    ]
