"""The command lines of `swarm bridge`, `agent`, `host`, `up`, `pool-bridge` and
`pool-agent`, read without typer.

`swarm up` starts a bridge and one process per agent, `swarm sweep --pool` a pool's
members; typer would cost each of them its import and a pydantic adapter per flag, on the
path to the plant's first step, only to read a handful of flags that `swarm up` or
`swarm sweep` itself wrote. A well-formed line is read here from a table of each verb's
flags and handed to tools/launch/run_verbs.py (tools/launch/pool_verbs.py for a pool's); anything
else (--help, an unknown, misspelt or repeated flag, a value that is not plainly a number,
a missing argument) returns None, and typer reads the line as always, with its messages.
tests/test_lean_cli.py checks the table against the typer commands (names, kinds,
defaults) and that both read the same lines alike.
"""

from __future__ import annotations

import re
import sys
from typing import Any, NamedTuple, Optional

from swarm.runtime.exit_codes import EXIT_ERROR


class Flag(NamedTuple):
    param: str  # the keyword of tools/launch/run_verbs.py
    kind: str  # "str", "int", "float", "flag" (no value) or "strs" (repeatable)
    default: Any = None
    required: bool = False


def _flags(*rows: tuple) -> dict[str, Flag]:
    return {row[0]: Flag(*row[1:]) for row in rows}


_AGENT_SIDE = (
    ("--connect", "connect", "strs"),
    ("--zenoh-config", "zenoh_config_file", "str"),
    ("--run", "run", "str"),
    ("--lockstep", "lockstep", "flag", False),
    ("--connect-timeout", "connect_timeout", "float", 30.0),
)
_FAULTS = (
    ("--delay-ms", "delay_ms", "float"),
    ("--jitter-ms", "jitter_ms", "float"),
    ("--drop", "drop", "float"),
    ("--burst", "burst", "str"),
)
_SENSING = (
    ("--noise", "noise", "float"),
    ("--noise-rel", "noise_rel", "float"),
    ("--range", "range_", "float"),
    ("--tolerance", "tolerance", "float"),
)
_RUN = (
    ("--duration", "duration", "float"),
    ("--until-converged", "until_converged", "flag", False),
    ("--record", "record", "str"),
    ("--lockstep", "lockstep", "flag", False),
    ("--seed", "seed", "int"),
    ("--json", "json_out", "flag", False),
    ("--secure", "secure", "str"),
    ("--live", "live", "int"),
)

# verb -> (its positional arguments, its flags); every flag of the typer command is here
SPECS: dict[str, tuple[tuple[str, ...], dict[str, Flag]]] = {
    "agent": (
        ("config",),
        _flags(
            ("--id", "agent_id", "int", None, True),
            *_AGENT_SIDE,
            ("--misbehave", "misbehave", "str"),
            ("--secure", "secure", "str"),
            ("--ros2", "ros2", "flag", False),
        ),
    ),
    "host": (
        ("config",),
        _flags(("--ids", "ids", "str", None, True), *_AGENT_SIDE, ("--secure", "secure", "str")),
    ),
    "bridge": (
        ("config",),
        _flags(
            ("--listen", "listen", "strs"),
            ("--connect", "connect", "strs"),
            ("--zenoh-config", "zenoh_config_file", "str"),
            ("--run", "run", "str"),
            *_RUN,
            ("--jsonl", "jsonl", "flag", False),
            ("--start-timeout", "start_timeout", "float", 30.0),
            ("--finish-grace", "finish_grace", "float", 0.0),
            ("--lockstep-timeout", "lockstep_timeout", "float", 2.0),
            *_FAULTS,
            *_SENSING,
            ("--live-host", "live_host", "str", "127.0.0.1"),
            ("--ros2", "ros2", "flag", False),
        ),
    ),
    "up": (
        ("config",),
        _flags(
            *_RUN,
            ("--run", "run", "str"),
            *_FAULTS,
            ("--misbehave", "misbehave", "strs"),
            ("--hosts", "hosts", "int", 0),
            *_SENSING,
            ("--agent-cmd", "agent_cmd", "str"),
            ("--agent-cmd-for", "agent_cmd_for", "strs"),
            ("--ros2", "ros2", "flag", False),
        ),
    ),
    "pool-bridge": (
        ("config",),
        _flags(("--pool", "pool", "str", None, True), ("--listen", "listen", "strs")),
    ),
    "pool-agent": (
        ("config",),
        _flags(
            ("--pool", "pool", "str", None, True),
            ("--ids", "ids", "str", None, True),
            ("--connect", "connect", "strs"),
            ("--connect-timeout", "connect_timeout", "float", 30.0),
        ),
    ),
}

# verb -> (module, function) where it is not run_verbs.<verb>
FUNCTIONS = {
    "pool-bridge": ("swarm.tools.launch.pool_verbs", "pool_bridge"),
    "pool-agent": ("swarm.tools.launch.pool_verbs", "pool_agent"),
}

# Only plain numbers: anything fancier ("1_0", " 5", "nan", "0x10") is typer's to judge.
_INT = re.compile(r"[0-9]+")
_FLOAT = re.compile(r"([0-9]+\.?[0-9]*|\.[0-9]+)([eE][-+]?[0-9]+)?")


def _value(kind: str, text: str):
    """The value of a flag's text, or None when typer should judge it."""
    if kind == "int":
        return int(text) if _INT.fullmatch(text) else None
    if kind == "float":
        return float(text) if _FLOAT.fullmatch(text) else None
    return text


def parse(verb: str, args: list[str]) -> Optional[dict]:
    """The keywords of run_verbs.<verb> for `args` (after the verb), or None for typer."""
    positional_names, flags = SPECS[verb]
    values: dict[str, Any] = {}
    positional: list[str] = []
    index = 0
    while index < len(args):
        arg = args[index]
        index += 1
        if not arg.startswith("-"):
            positional.append(arg)
            continue
        name, has_value, text = arg.partition("=")
        flag = flags.get(name)
        if flag is None:  # --help, -h, --, a flag of another verb, a misspelt one
            return None
        if flag.kind == "flag":
            if has_value or flag.param in values:
                return None
            values[flag.param] = True
            continue
        if not has_value:
            if index >= len(args):
                return None
            text = args[index]
            index += 1
        if text.startswith("-") or (not text and flag.kind != "str"):
            return None  # a flag where a value belongs, or a negative number: typer's to say
        value = _value("str" if flag.kind == "strs" else flag.kind, text)
        if value is None:
            return None
        if flag.kind == "strs":
            values.setdefault(flag.param, []).append(value)
        elif flag.param in values:
            return None  # given twice
        else:
            values[flag.param] = value
    if len(positional) != len(positional_names):
        return None
    for flag in flags.values():
        if flag.param not in values:
            if flag.required:
                return None
            values[flag.param] = flag.default
    return {**dict(zip(positional_names, positional)), **values}


def run_lean(verb: str, args: list[str]) -> Optional[int]:
    """Run `swarm <verb> <args>` without typer and return its exit status, or None when
    typer should read the line. Errors are reported as tools/cli/app.py does: one
    `error: ...` line each, exit 1."""
    keywords = parse(verb, args)
    if keywords is None:
        return None
    import importlib

    from swarm.tools.errors import LAYER_ERRORS, error_lines

    module, function = FUNCTIONS.get(verb, ("swarm.tools.launch.run_verbs", verb))
    try:
        return getattr(importlib.import_module(module), function)(**keywords)
    except LAYER_ERRORS as error:
        for line in error_lines(error):
            print(f"error: {line}", file=sys.stderr)
        return EXIT_ERROR
