"""The processes of a run read their flags without typer (tools/launch/lean_entry.py), and read them
as typer does: the same flags, kinds and defaults, the same values from the same line, and
typer keeps every line that is not plainly well formed (help, errors, odd values)."""

from __future__ import annotations

import json
import subprocess
import sys
import typing

import pytest
import typer.main
from typer.testing import CliRunner

import harness
from swarm.tools.cli import cmd_host, cmd_pool, cmd_run
from swarm.tools.cli.main import LEAN_VERBS, build_app
from swarm.tools.launch import lean_entry as lean_cli
from swarm.tools.launch import pool_verbs, run_verbs

FUNCTIONS = {
    "agent": cmd_run.agent_command,
    "bridge": cmd_run.bridge_command,
    "up": cmd_run.up_command,
    "host": cmd_host.host_command,
    "pool-bridge": cmd_pool.pool_bridge_command,
    "pool-agent": cmd_pool.pool_agent_command,
}
# where lean_cli hands each verb's values (tools/launch/run_verbs.py, tools/launch/pool_verbs.py)
TARGETS = {
    **{verb: (run_verbs, verb) for verb in ("agent", "bridge", "up", "host")},
    "pool-bridge": (pool_verbs, "pool_bridge"),
    "pool-agent": (pool_verbs, "pool_agent"),
}
CONFIG = str(harness.CONFIGS / "triangle.yaml")


def _kind(annotation) -> str:
    """int, float, str, flag or strs, from a typer function's annotation."""
    args = [a for a in typing.get_args(annotation) if a is not type(None)]
    base = args[0] if typing.get_origin(annotation) is typing.Union else annotation
    if typing.get_origin(base) is list:
        assert typing.get_args(base) == (str,)
        return "strs"
    return {int: "int", float: "float", str: "str", bool: "flag"}[base]


@pytest.mark.parametrize("verb", LEAN_VERBS)
def test_the_table_has_every_flag_of_the_typer_command_with_its_kind_and_default(verb):
    command = typer.main.get_command(build_app(verb)).commands[verb]
    hints = typing.get_type_hints(FUNCTIONS[verb])
    positional, flags = lean_cli.SPECS[verb]
    seen = set()
    arguments = []
    for param in command.params:
        if param.param_type_name == "argument":
            arguments.append(param.name)
            continue
        assert param.secondary_opts == [], param.name  # no --no-x forms to read
        for opt in param.opts:
            flag = flags[opt]
            seen.add(opt)
            assert flag.param == param.name, opt
            assert flag.kind == _kind(hints[param.name]), opt
            assert flag.kind == "flag" if param.is_flag else flag.kind != "flag", opt
            assert (flag.kind == "strs") == param.multiple, opt
            assert flag.required == param.required, opt
            assert flag.default == param.default, opt
    assert tuple(arguments) == positional
    assert seen == set(flags)


LINES = {
    "agent": [
        [CONFIG, "--id", "2"],
        [CONFIG, "--id=3", "--run", "r-1", "--connect", "tcp/127.0.0.1:7447", "--lockstep"],
        ["--id", "1", CONFIG, "--connect", "a", "--connect=b", "--connect-timeout", "2.5"],
        [CONFIG, "--id", "1", "--misbehave", "hang", "--secure", "dir", "--zenoh-config", "z"],
    ],
    "host": [[CONFIG, "--ids", "1-3", "--run", "r", "--connect", "e", "--lockstep"]],
    "bridge": [
        [CONFIG, "--run", "r", "--jsonl", "--finish-grace", "3.0", "--duration", "0.1"],
        [CONFIG, "--lockstep", "--until-converged", "--record", "x.mcap", "--seed", "4"],
        [CONFIG, "--delay-ms", "25", "--jitter-ms", "1e1", "--drop", ".1", "--burst", "light"],
        [CONFIG, "--noise", "0.01", "--range", "3", "--live", "8765", "--live-host", "::1"],
        [CONFIG, "--listen", "tcp/127.0.0.1:0", "--connect", "c", "--json", "--start-timeout", "9"],
    ],
    "up": [
        [CONFIG, "--lockstep", "--until-converged", "--record", "r.mcap", "--seed", "1"],
        [CONFIG, "--hosts", "2", "--duration", "0.5", "--json", "--run", "x"],
        [CONFIG, "--misbehave", "3:hang", "--misbehave", "2:junk", "--drop", "0.2"],
        [CONFIG, "--agent-cmd", "my-agent --id {id}", "--agent-cmd-for", "1,2=a {id}"],
    ],
    "pool-bridge": [
        [CONFIG, "--pool", "pool-1a2b3c4d"],
        [CONFIG, "--pool=p", "--listen", "tcp/127.0.0.1:7447", "--listen", "udp/x"],
    ],
    "pool-agent": [
        [CONFIG, "--pool", "p", "--ids", "1", "--connect", "tcp/127.0.0.1:7447"],
        ["--ids=1-3", CONFIG, "--pool", "p", "--connect-timeout", "2.5"],
    ],
}


@pytest.mark.parametrize(
    "verb, line", [(verb, line) for verb, lines in LINES.items() for line in lines]
)
def test_lean_and_typer_hand_the_verb_the_same_values(verb, line, monkeypatch):
    given = {}

    def record(**keywords):
        given.update(keywords)
        return 0

    monkeypatch.setattr(*TARGETS[verb], record)
    result = CliRunner().invoke(build_app(verb), [verb, *line])
    assert result.exit_code == 0, result.output
    assert lean_cli.parse(verb, line) == given


@pytest.mark.parametrize(
    "verb, line",
    [
        ("agent", [CONFIG, "--id", "2", "--help"]),
        ("agent", [CONFIG]),  # --id missing
        ("agent", [CONFIG, "--id", "1_0"]),
        ("agent", [CONFIG, "--id", "-1"]),
        ("agent", [CONFIG, "--id", "x"]),
        ("agent", [CONFIG, "--id", "1", "--id", "2"]),
        ("agent", [CONFIG, "--id", "1", "--lockstep=yes"]),
        ("agent", [CONFIG, "--id", "1", "--duration", "3"]),  # another verb's flag
        ("agent", [CONFIG, "--id", "1", "--run"]),  # no value
        ("agent", [CONFIG, "--id", "1", "-h"]),
        ("agent", [CONFIG, "extra", "--id", "1"]),
        ("agent", ["--id", "1"]),  # no config
        ("agent", [CONFIG, "--id", "1", "--", "x"]),
        ("bridge", [CONFIG, "--duration", "nan"]),
        ("bridge", [CONFIG, "--seed", " 3"]),
        ("up", [CONFIG, "--hosts", "-1"]),
        ("pool-agent", [CONFIG, "--ids", "1"]),  # --pool missing
        ("pool-bridge", [CONFIG, "--pool", "p", "--lockstep"]),
    ],
)
def test_lines_not_plainly_well_formed_are_left_to_typer(verb, line):
    assert lean_cli.parse(verb, line) is None


# An agent process, run as `swarm up` starts it, up to its session: what it imported.
AGENT_IMPORTS = """
import atexit, json, sys
atexit.register(lambda: print(json.dumps(sorted(sys.modules)), file=sys.stderr))
from swarm.tools.cli.main import main
sys.argv = ["swarm", "agent", sys.argv[1], "--id", "1", "--run", "lean-imports",
            "--connect", "tcp/127.0.0.1:9", "--connect-timeout", "0.2"]
main()
"""
NOT_IN_AGENTS = ("typer", "click", "rich", "numba", "llvmlite", "matplotlib", "mcap", "foxglove")


def test_an_agent_process_imports_neither_typer_nor_anything_heavy():
    out = subprocess.run(
        [sys.executable, "-c", AGENT_IMPORTS, CONFIG],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=harness.ROOT,
        start_new_session=True,
    )
    # nothing listens there: the agent gives up after --connect-timeout, with one line
    assert out.returncode == 1, out.stderr
    modules_line = out.stderr.strip().splitlines()[-1]
    loaded = {name.split(".")[0] for name in json.loads(modules_line)}
    assert {"swarm", "zenoh"} <= loaded
    assert sorted(loaded & set(NOT_IN_AGENTS)) == []
    assert "swarm.agent.driver" in json.loads(modules_line)
