"""Start-up stays cheap: the processes of a run import only what they use (docs/performance.md,
"Start-up"). `swarm up` starts ten or a thousand of them, each paying its own imports."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

import harness
from swarm.tools.bench.importtime import HEAVY, heavy_loaded, parse

# what each process's verb imports when it runs (the imports inside its command functions)
ENTRY_MODULES = {
    "agent": [
        "swarm.agent.main",
        "swarm.agent.agent_bus",
        "swarm.agent.core",
        "swarm.agent.loop",
        "swarm.runtime.session",
        "swarm.runtime.signals",
        "swarm.formation.laws",
    ],
    "host": [
        "swarm.agent.host",
        "swarm.agent.agent_bus",
        "swarm.agent.core",
        "swarm.agent.loop",
        "swarm.runtime.session",
        "swarm.runtime.signals",
        "swarm.formation.laws",
    ],
    "bridge": [
        "swarm.sim_bridge.main",
        "swarm.sim_bridge.bridge",
        "swarm.sim_bridge.bridge_bus",
        "swarm.sim_bridge.live",
        "swarm.tools.launch.up",
        "swarm.runtime.session",
        "swarm.runtime.signals",
    ],
}

SCRIPT = """
import json, sys
import typer.main
from swarm.tools.cli.main import build_app
for verb, modules in json.loads(sys.argv[1]).items():
    typer.main.get_command(build_app(verb))
    for module in modules:
        __import__(module)
print(json.dumps(sorted(sys.modules)))
"""


def test_each_verb_builds_only_its_own_module_and_every_verb_is_listed():
    import typer.main

    from swarm.tools.cli.main import VERBS, build_app

    every = typer.main.get_command(build_app())
    assert list(every.commands) == list(VERBS)
    for verb, module in VERBS.items():
        own = typer.main.get_command(build_app(verb)).commands
        assert set(own) == {v for v, m in VERBS.items() if m == module}, verb


@pytest.mark.network
@pytest.mark.slow
def test_the_entry_modules_of_agent_host_and_bridge_load_nothing_heavy():
    out = subprocess.run(
        [sys.executable, "-c", SCRIPT, json.dumps(ENTRY_MODULES)],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=harness.ROOT,
    )
    assert out.returncode == 0, out.stderr
    loaded = json.loads(out.stdout)
    assert (
        "swarm.agent.loop" in loaded and "swarm.sim_bridge.bridge" in loaded
    )  # the check saw them
    heavy = sorted({name.split(".")[0] for name in loaded} & set(HEAVY))
    assert heavy == [], f"loaded by the entry modules: {heavy}"
    # the other verbs' modules: offline, certify, deploy, sweep, bench and their imports
    others = [
        name
        for name in (
            "swarm.tools.cli.cmd_offline",
            "swarm.tools.cli.cmd_certify",
            "swarm.tools.cli.cmd_deploy",
            "swarm.tools.cli.cmd_sweep",
            "swarm.tools.cli.cmd_bench",
            "swarm.tools.cmd_record",
        )
        if name in loaded
    ]
    assert others == []


@pytest.mark.slow
@pytest.mark.network
@pytest.mark.parametrize("hosts", [0, 1])
def test_a_real_run_loads_nothing_heavy_in_any_process(hosts):
    env = dict(os.environ, PYTHONPROFILEIMPORTTIME="1")  # inherited by the bridge and agents
    result = harness.run_swarm(
        "up",
        harness.CONFIGS / "triangle.yaml",
        "--lockstep",
        "--duration",
        "0.5",
        "--hosts",
        str(hosts),
        env=env,
        timeout=90,
    )
    assert result.returncode in (0, 3), result.stderr[-2000:]
    imports = parse(result.stderr.splitlines())
    names = {item.name for item in imports}
    # up, the bridge and the agent processes (or the host) all wrote their imports
    assert {"swarm.tools.launch.up", "swarm.sim_bridge.bridge", "swarm.agent.loop"} <= names
    assert ("swarm.agent.host" in names) == (hosts == 1)
    assert heavy_loaded(imports) == []
    # each of them read its flags without typer (tools/launch/lean_entry.py)
    assert sorted(name for name in names if name.split(".")[0] == "typer") == []


class _Terminal:
    def __init__(self):
        self.written = ""

    def isatty(self):
        return True

    def write(self, text):
        self.written += text

    def flush(self):
        pass


def test_up_progress_keeps_one_live_line_and_prints_notes_whole():
    from swarm.tools.launch.up import Progress

    terminal = _Terminal()
    progress = Progress(3, stream=terminal)
    progress.show("t = 1.00 s")
    progress.note("up: agent 2 died (no answer)")
    progress.show("t = 2.00 s")
    progress.close()
    clear = Progress.CLEAR
    assert terminal.written == (
        f"{clear}t = 1.00 s{clear}up: agent 2 died (no answer)\n"
        f"{clear}t = 1.00 s{clear}t = 2.00 s{clear}"
    )
