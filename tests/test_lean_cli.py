"""The processes of a run read their flags without typer (tools/launch/lean_entry.py), and read them
as typer does: the same flags, kinds and defaults, the same values from the same line, and
typer keeps every line that is not plainly well formed (help, errors, odd values)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
import typer.main
from typer.testing import CliRunner

import harness
from swarm.tools.cli.main import LEAN_VERBS, build_app
from swarm.tools.flags import table
from swarm.tools.launch import pool_verbs, run_verbs

# where the lean entry hands each verb's values (tools/launch/run_verbs.py, tools/launch/pool_verbs.py)
TARGETS = {
    **{verb: (run_verbs, verb) for verb in ("agent", "bridge", "up", "host")},
    "pool-bridge": (pool_verbs, "pool_bridge"),
    "pool-agent": (pool_verbs, "pool_agent"),
}
CONFIG = str(harness.CONFIGS / "triangle.yaml")


@pytest.mark.parametrize("verb", LEAN_VERBS)
def test_the_typer_command_reads_the_flags_of_the_table_and_no_others(verb):
    """The typer commands are built from the table (tools/cli/faces.py): this checks the
    building, not a copy kept in sync by hand."""
    command = typer.main.get_command(build_app(verb)).commands[verb]
    spec = table.VERBS[verb]
    options = [param for param in command.params if param.param_type_name == "option"]
    arguments = [param.name for param in command.params if param.param_type_name == "argument"]
    assert arguments == [name for name, _ in spec.arguments]
    assert {opt for param in options for opt in param.opts} == {f.name for f in spec.flags}
    for param in options:
        assert param.secondary_opts == [], param.name  # no --no-x forms to read
        flag = spec.flag(param.name)
        assert param.is_flag == (flag.kind == "flag"), flag.name
        assert param.multiple == (flag.kind == "strs"), flag.name
        assert (param.required, param.default, param.hidden) == (
            flag.required,
            flag.default,
            flag.hidden,
        ), flag.name


def test_the_argv_writer_writes_what_both_parsers_read_back(monkeypatch):
    values = dict(
        run="r-1",
        lockstep=True,
        duration=0.25,
        seed=7,
        delay_ms=25.0,
        drop=0.1,
        misbehave=["3:hang", "2:junk"],
        hosts=2,
        record="x.mcap",
    )
    line = table.argv("up", CONFIG, **values)
    assert line[:2] == ["up", CONFIG] and "--hosts" in line and "--json" not in line
    read = table.parse("up", line[1:])
    assert {key: read[key] for key in values} == values
    given = {}
    monkeypatch.setattr(run_verbs, "up", lambda **keywords: given.update(keywords) or 0)
    result = CliRunner().invoke(build_app("up"), line)
    assert result.exit_code == 0, result.output
    assert given == read


def test_the_argv_writer_refuses_a_flag_the_verb_does_not_have():
    with pytest.raises(KeyError):
        table.argv("agent", CONFIG, agent_id=1, duration=3.0)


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
    assert table.parse(verb, line) == given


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
    assert table.parse(verb, line) is None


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


@pytest.mark.network
@pytest.mark.slow  # 1.05 s measured: a process start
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
