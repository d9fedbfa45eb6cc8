"""The CLI's shared vocabulary: the options several verbs take, each declared once, in the
flag table (tools/flags/table.py), and given here as typer annotations.

A verb declares `seed: Seed = None` instead of spelling the flag and its help again, so a
flag means the same, and reads the same in `--help`, wherever it appears. The run verbs
(`bridge`, `agent`, `host`, `up`, the pool's) are built from the table whole
(tools/cli/faces.py). Their validators live in tools/flags/values.py (without typer, for
the processes that read their flags without it: tools/launch/lean_entry.py). Options only
one verb has stay in its module.
"""

from __future__ import annotations

from swarm.tools.cli.faces import argument, option
from swarm.tools.flags import table
from swarm.tools.flags.values import check_live_port, check_tolerance

__all__ = ["check_live_port", "check_tolerance"]  # used by the verbs

# --- the formation and the run -----------------------------------------------------------

ConfigFile = argument(table.CONFIG[1])
Seed = option(table.SEED)
Duration = option(table.DURATION)
UntilConverged = option(table.UNTIL_CONVERGED)
Record = option(table.RECORD)
JsonVerdict = option(table.JSON)
Live = option(table.LIVE)

# --- an agent's side of the network (swarm agent, swarm host) -------------------------------

ConnectToBridge = option(table.CONNECT)
ZenohConfig = option(table.ZENOH_CONFIG)
AgentRun = option(table.RUN)
AnswerTicks = option(table.LOCKSTEP)
ConnectTimeout = option(table.CONNECT_TIMEOUT)
Secure = option(table.SECURE)

Ros2 = option(table.ROS2)

# --- the fault flags (over the config's `faults:` section, formation/faults_config.py) ------

DelayMs = option(table.DELAY_MS)
JitterMs = option(table.JITTER_MS)
Drop = option(table.DROP)
Burst = option(table.BURST)

# --- the sensing flags (over the config's `sensing:` section, docs/realism.md) --------------

Noise = option(table.NOISE)
NoiseRel = option(table.NOISE_REL)
Range = option(table.RANGE)
Tolerance = option(table.TOLERANCE)
