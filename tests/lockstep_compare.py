"""Lockstep recordings compared bit for bit, and, when two differ, what can explain it.

A lockstep run is a function of its config and seed, so two runs that should be equal and
are not point at something timing got into: an agent declared dead or joining late, an
answer computed from an older measurement than its tick's, ticks an agent spent waiting.
`assert_same_states` compares the `/state` records and fails with one paragraph that
names the first differing sample, the agents that differ there and those anomalies of
either recording, instead of a diff of hundreds of lines whose head a CI log cuts off.
The anomalies only explain; a run with faults has some by design.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

MAX_LISTED = 5  # of each kind of anomaly, per recording


def state_records(path) -> list[tuple[int, bytes]]:
    """(log_time ns, bytes) of every `/state` message of a recording, in file order."""
    from mcap.reader import make_reader

    with open(path, "rb") as handle:
        messages = make_reader(handle).iter_messages(topics=["/state"])
        return [(m.log_time, bytes(m.data)) for _s, _c, m in messages]


def anomalies(path) -> list[str]:
    """What in a lockstep recording could make it differ from another of the same run."""
    from mcap.reader import make_reader

    events, older, waiting = [], [], {}
    started = False  # the agents up before the start joined before its event, at t = 0
    with open(path, "rb") as handle:
        for _s, channel, message in make_reader(handle).iter_messages(log_time_order=False):
            topic = channel.topic
            if topic == "/events":
                event = json.loads(message.data)
                started = started or event.get("kind") == "start"
                # after it, even at t = 0: an agent that joined while tick 0 was out was not
                # measured at tick 0 (a run one tick late for it)
                if event.get("kind") in ("died", "joined") and (started or event["t"] > 0):
                    events.append(f"{event['kind']} {event.get('agent')} at t={event['t']}")
            elif topic.endswith("/cmd"):
                cmd = json.loads(message.data)
                if cmd.get("sense_seq") != cmd.get("seq"):
                    agent = topic.split("/")[-2]
                    older.append(f"{agent}: tick {cmd.get('seq')} from {cmd.get('sense_seq')}")
            elif topic == "/status":
                status = json.loads(message.data)
                if status.get("waiting_ticks") or status.get("stale_ticks"):
                    waiting[status.get("id")] = (
                        status.get("waiting_ticks"),
                        status.get("stale_ticks"),
                    )
    found = []
    if events:
        found.append(f"{len(events)} deaths/joins ({', '.join(events[:MAX_LISTED])})")
    if older:
        found.append(
            f"{len(older)} answers from an older measurement ({', '.join(older[:MAX_LISTED])})"
        )
    if waiting:
        listed = ", ".join(f"{a}: {w} waiting, {s} stale" for a, (w, s) in sorted(waiting.items()))
        found.append(f"ticks without a fresh measurement ({listed})")
    return found


def first_difference(a: list[tuple[int, bytes]], b: list[tuple[int, bytes]]) -> str:
    """Where two `/state` record lists part, in a line."""
    for (time_a, data_a), (time_b, data_b) in zip(a, b):
        if (time_a, data_a) == (time_b, data_b):
            continue
        if time_a != time_b:
            return f"sample times part at {time_a / 1e9:g} s against {time_b / 1e9:g} s"
        positions_a = json.loads(data_a)["positions"]
        positions_b = json.loads(data_b)["positions"]
        agents = sorted((k for k in positions_a if positions_a[k] != positions_b.get(k)), key=int)
        return f"first at t={time_a / 1e9:g} s, agents {', '.join(agents)}"
    return f"equal while both last; {len(a)} samples against {len(b)}"


def assert_same_states(path_a, path_b, what: str = "") -> list[tuple[int, bytes]]:
    """The `/state` records of two recordings, which must be equal; else a one-paragraph
    failure saying where they part and what either recording shows that could explain it."""
    a, b = state_records(path_a), state_records(path_b)
    if a == b:
        return a
    lines = [f"{what + ': ' if what else ''}the /state records differ, {first_difference(a, b)}"]
    for path in (path_a, path_b):
        found = anomalies(path)
        lines.append(f"  {Path(path).name}: {'; '.join(found) if found else 'no anomaly recorded'}")
    pytest.fail("\n".join(lines), pytrace=False)
