"""`swarm --help` is printed from tools/cli/help_text.py, without typer, and is what typer
prints."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

import harness
from swarm.tools.cli import help_text

HELP_IMPORTS = """
import atexit, json, sys
atexit.register(lambda: print(json.dumps(sorted(sys.modules)), file=sys.stderr))
from swarm.tools.cli.main import main
sys.argv = ["swarm", "--help"]
main()
"""


def _swarm_help(columns: str, script: str = HELP_IMPORTS) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-c", script],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=harness.ROOT,
        env=dict(os.environ, COLUMNS=columns),
        start_new_session=True,
    )


@pytest.mark.network
def test_the_kept_help_is_what_typer_prints():
    assert help_text.TOP_HELP == help_text.render(), (
        "swarm --help changed: run `python -m swarm.tools.cli.help_text` to keep it again"
    )


@pytest.mark.network
def test_swarm_help_prints_it_without_importing_typer_or_the_verbs():
    out = _swarm_help("120")
    assert out.returncode == 0, out.stderr
    assert out.stdout == help_text.TOP_HELP
    loaded = json.loads(out.stderr.strip().splitlines()[-1])
    assert "swarm.tools.cli.main" in loaded
    assert [name for name in loaded if name.split(".")[0] == "typer"] == []
    assert [name for name in loaded if name.startswith("swarm.tools.cmd_")] == []


@pytest.mark.network
def test_on_a_narrow_terminal_typer_prints_its_narrower_help():
    out = _swarm_help("60")
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith("Usage: swarm [OPTIONS] COMMAND [ARGS]...")
    assert out.stdout != help_text.TOP_HELP
    assert max(len(line) for line in out.stdout.splitlines()) <= 60
    assert "typer" in {name.split(".")[0] for name in json.loads(out.stderr.splitlines()[-1])}
