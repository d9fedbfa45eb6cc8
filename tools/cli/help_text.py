"""`swarm --help` as typer prints it on a terminal of 80 columns or more, kept here so that
printing it needs neither typer nor every verb's module (tools/cli/main.py). It is derived from
the verbs' help: tests/test_help_text.py checks it against typer's, and after a change to
the verbs `python -m swarm.tools.cli.help_text` writes it again."""

from __future__ import annotations

TOP_HELP = (
    "Usage: swarm [OPTIONS] COMMAND [ARGS]...\n"
    "\n"
    "  Deployment-style testing of reflection-free formation control over zenoh.\n"
    "\n"
    "Options:\n"
    "  --help  Show this message and exit.\n"
    "\n"
    "Commands:\n"
    "  validate        Check a formation config; print every problem as...\n"
    "  make-config     Print a generated formation config as YAML (a...\n"
    "  simulate        Integrate the layered flow for a batch of starts; print...\n"
    "  plot-basin      Agent k's trajectories from a grid of starts, with i, j...\n"
    "  bridge          The plant: integrates p' = u, simulates every agent's...\n"
    "  agent           One agent: its role's law at rate_hz in its own frame;...\n"
    "  up              The bridge plus one `swarm agent` process per agent;...\n"
    "  host            Many agents in one process, each with its own state,...\n"
    "  analyze         Recompute a run's verdict from its recording (exit 0...\n"
    "  plot            Draw trajectories, edge error over time (log scale) and...\n"
    "  certify         Certify the gain K per triangle: K_unique, K_safe, and...\n"
    "  sweep           Run the grid in parallel; write results.json,...\n"
    "  router          Run a zenoh router until SIGINT or SIGTERM; prints the...\n"
    "  compose         Write the docker-compose file running CONFIG: routers,...\n"
    "  compose-impair  Impair the containers' links at the kernel, from the...\n"
    "  bench           Run the benchmarks (see tools/bench) and print what...\n"
    "  schema          Write the JSON Schema (draft 2020-12) of every wire...\n"
    "  conformance     Run one agent alone against a scripted bridge over real...\n"
    "  docs            Generate the documentation derived from the code...\n"
    "  secure          Identities and access control for a secured run...\n"
)


def render() -> str:
    """`swarm --help` from typer, 80 columns wide (click's widest), in a process of its own
    as a user's `swarm --help` would run it."""
    import os
    import subprocess
    import sys

    script = (
        "import sys; sys.argv[0] = 'swarm'\n"
        "from swarm.tools.cli.app import build_app; build_app()(args=['--help'])"
    )
    return subprocess.run(
        [sys.executable, "-c", script],
        capture_output=True,
        text=True,
        check=True,
        timeout=60,
        env=dict(os.environ, COLUMNS="80"),
    ).stdout


def source(text: str) -> str:
    """This module's text with `text` as TOP_HELP."""
    from pathlib import Path

    here = Path(__file__).read_text(encoding="utf-8")
    head, _, rest = here.partition("\nTOP_HELP = ")
    _, _, tail = rest.partition("\n\n\n")
    lines = "".join(f"    {line!r}\n" for line in text.splitlines(keepends=True))
    return f"{head}\nTOP_HELP = (\n{lines})\n\n\n{tail}"


if __name__ == "__main__":
    from pathlib import Path

    Path(__file__).write_text(source(render()), encoding="utf-8")
