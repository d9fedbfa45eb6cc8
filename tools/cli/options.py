"""The CLI's shared vocabulary: the options several verbs take, each written once.

A verb declares `lockstep: AnswerTicks = False` instead of spelling the flag and its help
again, so a flag means the same, and reads the same in `--help`, wherever it appears.
Their validators live in tools/flags/values.py (without typer, for the processes that
read their flags without it: tools/launch/lean_entry.py). Options only one verb has stay in its module.
"""

from __future__ import annotations

from typing import Annotated, Optional

import typer

from swarm.tools.flags.values import check_live_port, check_tolerance, with_zenoh_config

__all__ = ["check_live_port", "check_tolerance", "with_zenoh_config"]  # used by the verbs

# --- the formation and the run -----------------------------------------------------------

ConfigFile = Annotated[str, typer.Argument(help="formation config (YAML)")]
Seed = Annotated[
    Optional[int],
    typer.Option("--seed", help="seed of frame rotations and faults (default: config seed)"),
]
Duration = Annotated[
    Optional[float],
    typer.Option("--duration", help="plant seconds to run (default 10; 60 with --until-converged)"),
]
UntilConverged = Annotated[
    bool, typer.Option("--until-converged", help="stop once converged for 1 s")
]
Record = Annotated[Optional[str], typer.Option("--record", help="write the run to this MCAP file")]
JsonVerdict = Annotated[bool, typer.Option("--json", help="print the verdict as JSON on stdout")]
Live = Annotated[
    Optional[int],
    typer.Option(
        "--live",
        metavar="[PORT]",
        help=(
            "serve the run to Foxglove over WebSocket on this port (alone: 8765; 0: a free one); "
            "docs/live.md"
        ),
    ),
]

# --- an agent's side of the network (swarm agent, swarm host) -------------------------------

ConnectToBridge = Annotated[
    Optional[list[str]],
    typer.Option(
        "--connect", help="the bridge's zenoh endpoint (repeatable); default: transport.connect"
    ),
]
ZenohConfig = Annotated[
    Optional[str],
    typer.Option(
        "--zenoh-config",
        help=(
            "zenoh JSON5 config file (TLS, access control, endpoints); default: "
            "transport.config_file, else $ZENOH_CONFIG"
        ),
    ),
]
AgentRun = Annotated[Optional[str], typer.Option("--run", help="run id (default: config name)")]
AnswerTicks = Annotated[
    bool, typer.Option("--lockstep", help="answer the bridge's ticks instead of a clock")
]
ConnectTimeout = Annotated[
    float, typer.Option("--connect-timeout", help="s to keep trying to reach the bridge")
]
Secure = Annotated[
    Optional[str],
    typer.Option(
        "--secure",
        help=("credentials directory (swarm secure init); connect to its secured router"),
    ),
]

Ros2 = Annotated[
    bool,
    typer.Option(
        "--ros2",
        help="speak the ROS 2 face: rmw_zenoh's keys, CDR, attachments, tokens (docs/ros2.md)",
    ),
]

# --- the fault flags (over the config's `faults:` section, formation/faults_config.py) ------

DelayMs = Annotated[
    Optional[float],
    typer.Option("--delay-ms", help="delay every message by this many ms (plant time)"),
]
JitterMs = Annotated[
    Optional[float], typer.Option("--jitter-ms", help="normal jitter (std dev, ms) on the delay")
]
Drop = Annotated[
    Optional[float],
    typer.Option("--drop", help="lose every message with this probability (i.i.d.)"),
]
Burst = Annotated[
    Optional[str],
    typer.Option("--burst", help="bursty loss: a Gilbert-Elliott preset (light, moderate, heavy)"),
]

# --- the sensing flags (over the config's `sensing:` section, docs/realism.md) --------------

Noise = Annotated[
    Optional[float],
    typer.Option(
        "--noise", help="sensor noise: std dev per axis of every measured vector (length units)"
    ),
]
NoiseRel = Annotated[
    Optional[float],
    typer.Option(
        "--noise-rel", help="sensor noise growing with range: extra std dev per unit of distance"
    ),
]
Range = Annotated[
    Optional[float],
    typer.Option("--range", help="sensor range: neighbours farther than this are not measured"),
]
Tolerance = Annotated[
    Optional[float],
    typer.Option("--tolerance", help="relative edge error that counts as converged (default 0.01)"),
]
