"""`swarm compose-impair`: kernel impairments on a running compose project's containers,
applied from the host and removed when it ends (tools/launch/container_impair.py)."""

from __future__ import annotations

import signal
import time
from typing import Optional

import typer

from swarm.tools.errors import UserError, fail, user_errors

POLL_S = 0.5  # how often the --until container is looked at


def compose_impair(
    containers: Optional[list[str]] = typer.Argument(
        None, help="containers to impair (names or ids); with --project, added to its own"
    ),
    impair: str = typer.Option(
        ..., "--impair", help="'delay=30ms jitter=5ms loss=10% rate=1mbit' (docs/network.md)"
    ),
    project: Optional[str] = typer.Option(
        None, "--project", "-p", help="every running container of this compose project"
    ),
    until: Optional[str] = typer.Option(
        None, "--until", help="hold until this container exits (e.g. PROJECT-bridge-1)"
    ),
    seconds: Optional[float] = typer.Option(
        None, "--for", help="hold this many seconds at most (default: until --until or Ctrl-C)"
    ),
) -> None:
    """Impair the containers' links at the kernel, from the host (root), until they end."""
    from swarm.tools.launch import container_impair
    from swarm.tools.launch.impair_spec import parse

    with user_errors(ValueError, prefix="--impair"):
        impairment = parse(impair)
    problems = container_impair.missing(impairment)
    if problems:
        fail(f"compose-impair: {problems[0]}")
    names = list(containers or [])
    if project is not None:
        found = container_impair.project_containers(project)
        if not found:
            fail(f"compose-impair: no running container in project {project!r}")
        names += [name for name in found if name not in names]
    if not names:
        fail("compose-impair: name the containers, or a project with --project")
    with user_errors(UserError, prefix="compose-impair"):
        pids = {name: container_impair.container_pid(name) for name in names}
    if until is not None and until not in pids:
        fail(f"compose-impair: --until {until}: not one of the impaired containers")

    def stop(signum, frame):  # SIGTERM ends the hold like Ctrl-C, through the cleanup
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, stop)
    impaired = container_impair.ContainerImpairment(impairment, pids)
    try:
        with user_errors(UserError, prefix="compose-impair"), impaired:
            print(f"impaired {impairment.text()}: {', '.join(pids)}", flush=True)
            deadline = None if seconds is None else time.monotonic() + seconds
            while deadline is None or time.monotonic() < deadline:
                if until is not None and not container_impair.running(until):
                    break
                time.sleep(POLL_S)
    except KeyboardInterrupt:
        pass
    for line in impaired.stats_lines():
        print(line, flush=True)
    print("impairments removed", flush=True)


def register(app: typer.Typer) -> None:
    app.command("compose-impair")(compose_impair)
