"""The flags of the run verbs, each declared once: its name, keyword, kind, default and help.

Three things are built from this table, so that none of them can drift from another:

- the typer faces of `swarm bridge`, `agent`, `host`, `up`, `pool-bridge` and
  `pool-agent` (tools/cli/faces.py), and the options other verbs share with them
  (tools/cli/options.py);
- the lean parser that reads a well-formed command line of the processes a run starts
  without importing typer (`parse`, called by tools/launch/lean_entry.py);
- `argv(verb, ...)`, the command line of a child process (`swarm up`'s bridge and agents,
  a sweep's pool, the benchmarks), written from keyword values.

No typer here: the processes a run starts import this module on their way to the first
plant step.
"""

from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass
from typing import Any, Optional


@dataclass(frozen=True)
class Flag:
    name: str  # "--delay-ms"
    param: str  # the keyword of the verb's body (tools/launch/run_verbs.py)
    kind: str  # "str", "int", "float", "flag" (no value) or "strs" (repeatable)
    default: Any = None
    help: str = ""
    required: bool = False
    hidden: bool = False
    metavar: Optional[str] = None

    def but(self, **changes) -> Flag:
        """The same flag with another help, default, ...: one verb's reading of it."""
        return dataclasses.replace(self, **changes)


@dataclass(frozen=True)
class Verb:
    arguments: tuple[tuple[str, str], ...]  # (keyword, help) of each positional argument
    flags: tuple[Flag, ...]  # in the order `swarm VERB --help` lists them

    def flag(self, param: str) -> Flag:
        return next(flag for flag in self.flags if flag.param == param)


# --- the vocabulary: flags several verbs share ---------------------------------------------

CONFIG = ("config", "formation config (YAML)")

SEED = Flag(
    "--seed", "seed", "int", help="seed of frame rotations and faults (default: config seed)"
)
DURATION = Flag(
    "--duration",
    "duration",
    "float",
    help="plant seconds to run (default 10; 60 with --until-converged)",
)
UNTIL_CONVERGED = Flag(
    "--until-converged", "until_converged", "flag", False, "stop once converged for 1 s"
)
RECORD = Flag("--record", "record", "str", help="write the run to this MCAP file")
JSON = Flag("--json", "json_out", "flag", False, "print the verdict as JSON on stdout")
LIVE = Flag(
    "--live",
    "live",
    "int",
    help=(
        "serve the run to Foxglove over WebSocket on this port (alone: 8765; 0: a free one); "
        "docs/live.md"
    ),
    metavar="[PORT]",
)
RUN = Flag("--run", "run", "str", help="run id (default: config name)")
LOCKSTEP = Flag(
    "--lockstep", "lockstep", "flag", False, "answer the bridge's ticks instead of a clock"
)
CONNECT = Flag(
    "--connect",
    "connect",
    "strs",
    help="the bridge's zenoh endpoint (repeatable); default: transport.connect",
)
LISTEN = Flag(
    "--listen",
    "listen",
    "strs",
    help="zenoh endpoint to listen on (repeatable); default tcp/127.0.0.1:<free port>",
)
ZENOH_CONFIG = Flag(
    "--zenoh-config",
    "zenoh_config_file",
    "str",
    help=(
        "zenoh JSON5 config file (TLS, access control, endpoints); default: "
        "transport.config_file, else $ZENOH_CONFIG"
    ),
)
CONNECT_TIMEOUT = Flag(
    "--connect-timeout", "connect_timeout", "float", 30.0, "s to keep trying to reach the bridge"
)
SECURE = Flag(
    "--secure",
    "secure",
    "str",
    help="credentials directory (swarm secure init); connect to its secured router",
)
MISBEHAVE = Flag(
    "--misbehave",
    "misbehave",
    "str",
    help="chaos and conformance tests: a kind of agent/misbehave.py",
    hidden=True,
)

# over the config's `faults:` section (formation/faults_config.py, tools/flags/overlay.py)
DELAY_MS = Flag(
    "--delay-ms", "delay_ms", "float", help="delay every message by this many ms (plant time)"
)
JITTER_MS = Flag(
    "--jitter-ms", "jitter_ms", "float", help="normal jitter (std dev, ms) on the delay"
)
DROP = Flag("--drop", "drop", "float", help="lose every message with this probability (i.i.d.)")
BURST = Flag(
    "--burst", "burst", "str", help="bursty loss: a Gilbert-Elliott preset (light, moderate, heavy)"
)
FAULTS = (DELAY_MS, JITTER_MS, DROP, BURST)

# over the config's `sensing:` section (docs/realism.md)
NOISE = Flag(
    "--noise",
    "noise",
    "float",
    help="sensor noise: std dev per axis of every measured vector (length units)",
)
NOISE_REL = Flag(
    "--noise-rel",
    "noise_rel",
    "float",
    help="sensor noise growing with range: extra std dev per unit of distance",
)
RANGE = Flag(
    "--range", "range_", "float", help="sensor range: neighbours farther than this are not measured"
)
TOLERANCE = Flag(
    "--tolerance",
    "tolerance",
    "float",
    help="relative edge error that counts as converged (default 0.01)",
)
SENSING = (NOISE, NOISE_REL, RANGE, TOLERANCE)

EXCHANGE = Flag(
    "--exchange",
    "exchange",
    "str",
    help="sensed (the bridge measures relative positions) or peer (the agents broadcast their "
    "own localisation to their children); overrides the config's exchange: (docs/exchange.md)",
)

ROS2 = Flag(
    "--ros2",
    "ros2",
    "flag",
    False,
    "speak the ROS 2 face: rmw_zenoh's keys, CDR, attachments, tokens (docs/ros2.md)",
)

AGENT_SIDE = (
    CONNECT,
    ZENOH_CONFIG,
    RUN,
    LOCKSTEP,
    CONNECT_TIMEOUT,
)

# --- the verbs ----------------------------------------------------------------------------

VERBS: dict[str, Verb] = {
    "bridge": Verb(
        (CONFIG,),
        (
            LISTEN,
            CONNECT.but(
                help="a zenoh router to connect to (repeatable); default: transport.connect"
            ),
            ZENOH_CONFIG,
            RUN.but(help="run id; keys live under swarm/<run>/ (default: config name)"),
            DURATION,
            UNTIL_CONVERGED,
            RECORD,
            LOCKSTEP.but(help="virtual time: each tick waits for every live agent"),
            SEED,
            Flag(
                "--jsonl",
                "jsonl",
                "flag",
                False,
                "events as JSON lines on stdout (used by swarm up)",
            ),
            JSON,
            Flag(
                "--start-timeout",
                "start_timeout",
                "float",
                30.0,
                "s to wait for all agents before starting anyway",
            ),
            Flag(
                "--finish-grace",
                "finish_grace",
                "float",
                0.0,
                "s to wait for the agents' final statuses at the end",
            ),
            Flag(
                "--lockstep-timeout",
                "lockstep_timeout",
                "float",
                2.0,
                "s without an answer before a lockstep agent is dead",
            ),
            *FAULTS,
            *SENSING,
            SECURE,
            LIVE,
            Flag(
                "--live-host", "live_host", "str", "127.0.0.1", "address the live server listens on"
            ),
            EXCHANGE,
            ROS2,
        ),
    ),
    "agent": Verb(
        (CONFIG,),
        (
            Flag("--id", "agent_id", "int", help="this agent's id (1..n)", required=True),
            *AGENT_SIDE,
            MISBEHAVE,
            SECURE,
            EXCHANGE,
            ROS2,
        ),
    ),
    "host": Verb(
        (CONFIG,),
        (
            Flag(
                "--ids",
                "ids",
                "str",
                help="the agents to run here: 1-250, or 1-5,9,12-14",
                required=True,
            ),
            *AGENT_SIDE,
            ROS2,
            SECURE.but(
                help="credentials directory (swarm secure init): each agent on a session of "
                "its own, with its own identity"
            ),
            EXCHANGE,
        ),
    ),
    "up": Verb(
        (CONFIG,),
        (
            DURATION,
            UNTIL_CONVERGED,
            RECORD,
            LOCKSTEP.but(help="virtual time owned by the bridge; same seed, same run"),
            SEED,
            JSON,
            RUN.but(help="run id (default: config name plus a random suffix)"),
            *FAULTS,
            Flag(
                "--misbehave",
                "misbehave",
                "strs",
                help="chaos tests: ID:KIND, e.g. 3:ignore-sigterm",
                hidden=True,
            ),
            Flag(
                "--hosts",
                "hosts",
                "int",
                0,
                "run the agents in this many `swarm host` processes (0: one process per agent)",
            ),
            *SENSING,
            SECURE.but(
                help="credentials directory (swarm secure init): through a secured router on loopback"
            ),
            LIVE,
            Flag(
                "--agent-cmd",
                "agent_cmd",
                "str",
                help=(
                    "your agent's command template for every agent, e.g. 'my-agent --id {id} --connect "
                    "{connect}' (placeholders {id} {run} {connect} {config} {rate_hz} {lockstep} "
                    "{lockstep_flag} {zenoh_config} {ros_namespace}; docs/protocol.md)"
                ),
            ),
            Flag(
                "--agent-cmd-for",
                "agent_cmd_for",
                "strs",
                help="your agent for these agents only, e.g. 4,5,6='my-agent --id {id}' (repeatable)",
                metavar="IDS=TEMPLATE",
            ),
            Flag(
                "--hosts-netns",
                "hosts_netns",
                "int",
                help=(
                    "root: the bridge and N groups of agents on hosts made of network "
                    "namespaces (docs/network.md)"
                ),
            ),
            Flag(
                "--impair",
                "impair",
                "str",
                help=(
                    "with --hosts-netns: kernel impairments on every link, each way, e.g. "
                    "'delay=30ms jitter=5ms loss=10% rate=1mbit reorder=5%'"
                ),
            ),
            Flag(
                "--transport",
                "transport",
                "str",
                "tcp",
                "zenoh transport: tcp, udp (best effort) or quic (TLS, certificates made per run)",
            ),
            EXCHANGE,
            ROS2,
        ),
    ),
    "pool-bridge": Verb(
        (("config", "formation config (YAML): its transport"),),
        (
            Flag("--pool", "pool", "str", help="the pool's id", required=True),
            LISTEN.but(help="zenoh endpoint to listen on; default tcp/127.0.0.1:<free port>"),
        ),
    ),
    "pool-agent": Verb(
        (("config", "formation config (YAML): its transport"),),
        (
            Flag("--pool", "pool", "str", help="the pool's id", required=True),
            Flag(
                "--ids", "ids", "str", help="the agents to run here: 1-250, or 1,3", required=True
            ),
            CONNECT.but(help="the pool bridge's zenoh endpoint"),
            CONNECT_TIMEOUT,
        ),
    ),
}

# --- reading a command line without typer --------------------------------------------------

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
    """The keywords of the verb's body for `args` (after the verb), or None when the line is
    not plainly well formed: --help, an unknown, misspelt or repeated flag, a value that is
    not plainly a number, a missing argument. Typer then reads it, with its messages."""
    spec = VERBS[verb]
    flags = {flag.name: flag for flag in spec.flags}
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
    if len(positional) != len(spec.arguments):
        return None
    for flag in spec.flags:
        if flag.param not in values:
            if flag.required:
                return None
            values[flag.param] = flag.default
    return {**dict(zip((name for name, _ in spec.arguments), positional)), **values}


# --- writing one ---------------------------------------------------------------------------


def _text(flag: Flag, value) -> str:
    if flag.kind == "float":
        return repr(float(value))
    if flag.kind == "int":
        return str(int(value))
    return str(value)


def argv(verb: str, *arguments: str, **values) -> list[str]:
    """`[verb, *arguments, flags...]`: the command line that gives the verb these values.

    A value equal to its flag's default (None for most) is left out; a `flag` is written
    when true; a `strs` value (a list) once per item. An unknown keyword is a KeyError, so a
    caller cannot pass a flag the verb does not have.
    """
    spec = VERBS[verb]
    if len(arguments) != len(spec.arguments):
        raise TypeError(f"{verb}: {len(spec.arguments)} argument(s), got {len(arguments)}")
    by_param = {flag.param: flag for flag in spec.flags}
    line = [verb, *arguments]
    for param, value in values.items():
        flag = by_param[param]
        if value is None or (value == flag.default and not flag.required):
            continue
        if flag.kind == "flag":
            line.append(flag.name)
        elif flag.kind == "strs":
            for item in [value] if isinstance(value, str) else value:
                line += [flag.name, str(item)]
        else:
            line += [flag.name, _text(flag, value)]
    return line
