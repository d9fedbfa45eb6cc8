"""Broken agents for the conformance kit's tests: each is examples/minimal_agent/agent.py
with one mistake, made by replacing text in its source (each old text must occur exactly
once, so a change to the agent that moves the mistake's place fails loudly).

    python tests/broken_agents.py KIND --id {id} --run {run} ...   # the agent's own flags

MISTAKES maps each kind to the one check of `swarm conformance` it must fail, the time
mode it shows in, and the replacements (tests/test_conformance.py runs every kind).
ROS2_MISTAKES are made the same way in examples/ros2_sdk_agent/agent.py, a node written
with zenoh-ros2-sdk, for `swarm conformance --ros2` (tests/test_ros2_network.py).
"""

from __future__ import annotations

import sys
from pathlib import Path

AGENT = Path(__file__).resolve().parents[1] / "examples" / "minimal_agent" / "agent.py"
SDK_AGENT = AGENT.parents[1] / "ros2_sdk_agent" / "agent.py"

KEEP_NEWEST = (
    'if held is not None and m["seq"] <= held["seq"] and age(now, plant_now) <= stale_after: return'
)
NUMBER = "def number(x, low=-1e9): return type(x) in (int, float) and low <= x <= 1e9"
COUNT = "def count(x): return type(x) is int and 0 <= x <= 2**53"
SENSE_PARSE = 'm = json.loads(payload, parse_constant=no_constant)\n        ok = (set(m) == {"v", "seq", "t", "rel"}'

# kind: (the check it fails, its time mode, [(old, new), ...])
MISTAKES: dict[str, tuple[str, str, list[tuple[str, str]]]] = {
    # wall clock: takes whichever measurement arrived last (lockstep is right)
    "wall-last-arrived": (
        "newest",
        "wall",
        [(KEEP_NEWEST, KEEP_NEWEST.replace("if held", "if plant_now is not None and held"))],
    ),
    # wall clock: never takes a lower seq, so a restarted bridge's measurements are ignored
    "wall-never-lower": (
        "restart",
        "wall",
        [
            (
                KEEP_NEWEST,
                KEEP_NEWEST.replace(
                    "age(now, plant_now) <= stale_after",
                    "(plant_now is None or age(now, plant_now) <= stale_after)",
                ),
            )
        ],
    ),
    # reads NaN and Infinity as Python's json does, and checks no range
    "no-range-check": (
        "out-of-range",
        "lockstep",
        [
            (SENSE_PARSE, SENSE_PARSE.replace(", parse_constant=no_constant", "")),
            (NUMBER, "def number(x, low=-1e9): return type(x) in (int, float)"),
        ],
    ),
    # seq as any non-negative int: 2^53 + 2 passes
    "big-seq": (
        "out-of-range",
        "lockstep",
        [(COUNT, "def count(x): return type(x) is int and 0 <= x")],
    ),
    # isinstance(True, int) is true in Python: `true` passes as a seq
    "bool-seq": (
        "out-of-range",
        "lockstep",
        [(COUNT, "def count(x): return isinstance(x, int) and 0 <= x <= 2**53")],
    ),
    # wall clock: stamps a command with its measurement's plant time, not its own clock
    "wall-plant-t": (
        "wall-stamps",
        "wall",
        [
            (
                'act(stats["ticks"], now - start, age(now)); news, last_act',
                'act(stats["ticks"], held["t"], age(now)); news, last_act',
            )
        ],
    ),
    # wall clock: a tick for every measurement, however fast they come
    "no-throttle": (
        "throttle",
        "wall",
        [
            ("if news and now >= last_act + period / 4:", "if news:"),
            ("got = pending[:]; pending.clear()", "got = pending[:1]; del pending[:1]"),
            ("wake.clear()\n", "wake.clear() if not pending else None\n"),
        ],
    ),
    # lockstep: answers with zenoh's default congestion control (drop when the queue is full)
    "lockstep-drop": (
        "congestion",
        "lockstep",
        [
            (
                "congestion = zenoh.CongestionControl.BLOCK if lockstep else zenoh.CongestionControl.DROP",
                "congestion = zenoh.CongestionControl.DROP",
            )
        ],
    ),
}


# Peer mode's mistakes (docs/protocol.md#peer-mode), each failing one check of the kit on a
# peer config (agent 3 of a triangle: two parents).
BROADCAST = (
    'peer_pub.put(json.dumps({"v": 1, "id": me, "seq": seq, "t": held["t"], "p": held["p"]}))'
)
KEEP_HIGHEST = 'm["seq"] > old["seq"] or not fresh(old, now)'
PEER_HEAD = 'set(m) == {"v", "id", "seq", "t", "p"} and m["v"] == 1 and type(m["id"]) is int'
USE_FRESH = "if not fresh(m, now): return None"
# (mode "both": the mistake shows in both time modes, and the kit runs both)
PEER_MISTAKES: dict[str, tuple[str, str, list[tuple[str, str]]]] = {
    # broadcasts itself every other tick only: half its rate
    "peer-half-rate": ("peer-publish", "lockstep", [(BROADCAST, "seq % 2 or " + BROADCAST)]),
    # takes its parents' positions relative to its own in the world's frame, not its own
    "peer-world-frame": (
        "peer-frame",
        "lockstep",
        [("rel[str(a)] = (c * dx + s * dy, -s * dx + c * dy)", "rel[str(a)] = (dx, dy)")],
    ),
    # judges every parent by its first parent's age, not each on its own
    "peer-first-parent-age": (
        "peer-stale",
        "lockstep",
        [
            (
                USE_FRESH,
                "if m is None or not fresh(heard.get(parents[0]), now): return None",
            )
        ],
    ),
    # takes any broadcast it hears for its first parent's (the one-parent shortcut)
    "peer-any-sender": (
        "peer-parents",
        "lockstep",
        [
            (
                'if m["id"] not in parents: continue',
                'if m["id"] not in parents: m = {**m, "id": parents[0]}',
            )
        ],
    ),
    # keeps the broadcast that arrived last, whatever its seq
    "peer-last-arrived": (
        "peer-newest",
        "lockstep",
        [(KEEP_HIGHEST, 'm["seq"] != old["seq"] or not fresh(old, now)')],
    ),
    # takes a broadcast of another version of the protocol
    "peer-any-version": (
        "malformed",
        "lockstep",
        [(PEER_HEAD, PEER_HEAD.replace(' and m["v"] == 1', ""))],
    ),
    # takes any JSON number as an id: 1.0 passes as parent 1 (1.0 == 1 in Python)
    "peer-float-id": (
        "out-of-range",
        "lockstep",
        [(PEER_HEAD, PEER_HEAD.replace('type(m["id"]) is int', 'number(m["id"])'))],
    ),
    # never takes a lower seq from a parent, so a restarted parent (or bridge) is ignored
    "peer-never-lower": ("restart", "both", [(KEEP_HIGHEST, 'm["seq"] > old["seq"]')]),
    # wall clock: broadcasts its fix's seq, not its tick's (the same number in lockstep)
    "peer-wall-fix-seq": (
        "peer-publish",
        "wall",
        [(BROADCAST, BROADCAST.replace('"seq": seq', '"seq": held["seq"]'))],
    ),
    # wall clock: never judges a parent's broadcast stale (in lockstep it does)
    "peer-wall-no-stale": (
        "peer-stale",
        "wall",
        [(USE_FRESH, "if m is None or (lockstep and not fresh(m, now)): return None")],
    ),
    # wall clock: keeps the broadcast that arrived last (in lockstep the highest seq)
    "peer-wall-last-arrived": (
        "peer-newest",
        "wall",
        [(KEEP_HIGHEST, KEEP_HIGHEST.replace(" or not fresh", " or not lockstep or not fresh"))],
    ),
}


# The ROS 2 face's mistakes, in the zenoh-ros2-sdk agent (checked with --ros2)
ROS2_MISTAKES: dict[str, tuple[str, str, list[tuple[str, str]]]] = {
    # wall clock: a Twist for every measurement on its arrival, however fast they come
    "ros2-no-throttle": (
        "throttle",
        "wall",
        [
            (
                "        lock.notify_all()\n    news.set()\n",
                "        lock.notify_all()\n    answer()\n",
            )
        ],
    ),
}


def agent_of(kind: str) -> Path:
    return SDK_AGENT if kind in ROS2_MISTAKES else AGENT


def source(kind: str) -> str:
    """The agent's source with `kind`'s mistake; ValueError if it does not apply."""
    every = {**MISTAKES, **PEER_MISTAKES, **ROS2_MISTAKES}
    if kind not in every:
        raise ValueError(f"unknown kind {kind!r}; choose from {', '.join(every)}")
    agent = agent_of(kind)
    text = agent.read_text()
    for old, new in every[kind][2]:
        if text.count(old) != 1:
            raise ValueError(f"{kind}: {old!r} occurs {text.count(old)} times in {agent}")
        text = text.replace(old, new)
    return text


if __name__ == "__main__":
    if len(sys.argv) < 2:
        kinds = ", ".join([*MISTAKES, *PEER_MISTAKES, *ROS2_MISTAKES])
        sys.exit(f"usage: {sys.argv[0]} KIND AGENT-FLAGS...; kinds: {kinds}")
    try:
        agent = agent_of(sys.argv[1])
        code = compile(source(sys.argv[1]), str(agent), "exec")
    except ValueError as error:
        sys.exit(f"error: {error}")
    sys.argv = [str(agent), *sys.argv[2:]]
    exec(code, {"__name__": "__main__", "__file__": str(agent)})
