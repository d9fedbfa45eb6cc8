"""The bridge's JSON-line events (runtime/bridge_events.py): typed, encoded to the very lines
the bridge always printed, decoded back, and dispatched by type (`swarm up`'s supervisor)."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from swarm.runtime import bridge_events as ev
from swarm.runtime.bridge_events import ABSENT, KINDS, EventError, Handlers, decode, read_line

ROOT = Path(__file__).resolve().parents[1]
VERDICT = {"converged": True, "exit_status": 0, "per_agent": {"1": {"alive": True}}}

# Each event beside the dict the bridge built by hand before the events had types: the line
# must stay byte for byte what `json.dumps` made of that dict (swarm up, sweeps and scripts
# read it).
AS_BEFORE = [
    (ev.Starting(run="tri-1"), {"event": "starting", "run": "tri-1"}),
    (ev.Starting(pool="p"), {"event": "starting", "pool": "p"}),
    (
        ev.Ready(
            run="tri-1", endpoints=["tcp/127.0.0.1:7"], connect="tcp/127.0.0.1:7", record=None
        ),
        {
            "event": "ready",
            "run": "tri-1",
            "endpoints": ["tcp/127.0.0.1:7"],
            "connect": "tcp/127.0.0.1:7",
            "record": None,
        },
    ),
    (
        ev.Ready(
            run="r", endpoints=["a", "b"], connect="a", record="r.mcap", live="ws://127.0.0.1:8765"
        ),
        {
            "event": "ready",
            "run": "r",
            "endpoints": ["a", "b"],
            "connect": "a",
            "record": "r.mcap",
            "live": "ws://127.0.0.1:8765",
        },
    ),
    (
        ev.Ready(pool="p", endpoints=["a"], connect="a"),
        {"event": "ready", "pool": "p", "endpoints": ["a"], "connect": "a"},
    ),
    (ev.Waiting(alive=2, n=3), {"event": "waiting", "alive": 2, "n": 3}),
    (ev.Start(0.0, missing=[3]), {"event": "start", "t": 0.0, "missing": [3]}),
    (
        ev.Progress(t=1.25, max_edge_error=None, alive=3, n=3),
        {"event": "progress", "t": 1.25, "max_edge_error": None, "alive": 3, "n": 3},
    ),
    (ev.Joined(0.1, agent=2), {"event": "joined", "t": 0.1, "agent": 2}),
    (
        ev.Died(0.2, agent=3, reason="no answer"),
        {"event": "died", "t": 0.2, "agent": 3, "reason": "no answer"},
    ),
    (
        ev.FallingBehind(4.0, realtime={"late_share": 0.5}),
        {"event": "falling_behind", "t": 4.0, "realtime": {"late_share": 0.5}},
    ),
    (ev.Stop(9.5, reason="converged"), {"event": "stop", "t": 9.5, "reason": "converged"}),
    (
        ev.Finished(9.5, stopped_by=None),
        {"event": "finished", "t": 9.5, "stopped_by": None},
    ),
    (ev.Verdict(VERDICT), {"event": "verdict", "verdict": VERDICT}),
    (ev.NothingRan(), {"event": "nothing_ran"}),
    (ev.GustStart(0.4, index=0), {"event": "gust_start", "t": 0.4, "index": 0}),
    (ev.GustEnd(0.7, index=0), {"event": "gust_end", "t": 0.7, "index": 0}),
    (ev.FaultStart(1.0, index=1), {"event": "fault_start", "t": 1.0, "index": 1}),
    (ev.FaultEnd(1.5, index=1), {"event": "fault_end", "t": 1.5, "index": 1}),
    (
        ev.BlindStart(2.0, index=2, agent=3, parents=[1]),
        {"event": "blind_start", "t": 2.0, "index": 2, "agent": 3, "parents": [1]},
    ),
    (
        ev.BlindEnd(2.5, index=2, agent=3),
        {"event": "blind_end", "t": 2.5, "index": 2, "agent": 3},
    ),
    (ev.WaypointChange(3.0, index=3), {"event": "waypoint", "t": 3.0, "index": 3}),
    (
        ev.AgentKill(4.0, index=4, agent=2),
        {"event": "agent_kill", "t": 4.0, "index": 4, "agent": 2},
    ),
    (
        ev.AgentStop(5.0, index=5, agent=2),
        {"event": "agent_stop", "t": 5.0, "index": 5, "agent": 2},
    ),
    (
        ev.AgentContinue(5.5, index=5, agent=2),
        {"event": "agent_continue", "t": 5.5, "index": 5, "agent": 2},
    ),
    (
        ev.AgentStart(6.0, index=4, agent=2),
        {"event": "agent_start", "t": 6.0, "index": 4, "agent": 2},
    ),
    (
        ev.Ros2Problem("agent 4: a Twist of another type hash"),
        {"event": "ros2_problem", "text": "agent 4: a Twist of another type hash"},
    ),
    (ev.BadMessage("run: not JSON"), {"event": "bad_message", "error": "run: not JSON"}),
    (ev.Done("r-3", error=None), {"event": "done", "run": "r-3", "error": None}),
]


@pytest.mark.parametrize("event, before", AS_BEFORE, ids=lambda x: getattr(x, "name", ""))
def test_an_event_encodes_to_the_line_the_bridge_printed_before_and_decodes_back(event, before):
    line = event.encode()
    assert line == json.dumps(before)
    assert decode(line) == event
    assert read_line(line.encode() + b"\n") == event


def test_every_kind_of_event_has_a_case_above():
    assert {event.name for event, _ in AS_BEFORE} == set(KINDS)


def test_a_field_left_out_is_not_null():
    ready = decode('{"event": "ready", "pool": "p", "endpoints": [], "connect": "a"}')
    assert ready.run is ABSENT and ready.record is ABSENT and not ready.live
    assert "record" not in ready.to_dict()
    assert ev.Ready(run="r", endpoints=[], connect="a", record=None).to_dict()["record"] is None


@pytest.mark.parametrize(
    "line, text",
    [
        ("bridge: plain text", "bridge: plain text"),
        ("[1, 2]", "[1, 2]"),
        ('{"no_event": 1}', '{"no_event": 1}'),
        ('{"event": 5}', '{"event": 5}'),
    ],
)
def test_a_line_that_is_no_event_is_text(line, text):
    assert decode(line) == ev.Text(text)


def test_an_event_of_a_kind_this_version_does_not_know_is_unknown_and_kept():
    assert decode('{"event": "teleported", "agent": 2}') == ev.Unknown(
        {"event": "teleported", "agent": 2}
    )


@pytest.mark.parametrize(
    "line, problem",
    [
        (
            '{"event": "died", "t": 0.2, "agent": "3", "reason": "x"}',
            "died: agent = '3' is not int",
        ),
        (
            '{"event": "died", "t": 0.2, "agent": true, "reason": "x"}',
            "died: agent = True is not int",
        ),
        ('{"event": "died", "t": 0.2, "reason": "x"}', "died: no 'agent'"),
        ('{"event": "waiting", "alive": 1, "n": 3, "x": 0}', "waiting: unknown field 'x'"),
        (
            '{"event": "progress", "t": null, "max_edge_error": 0, "alive": 1, "n": 1}',
            "progress: t",
        ),
        ('{"event": "ready", "connect": 7}', "ready: connect = 7 is not str or null"),
    ],
)
def test_a_known_kind_with_wrong_fields_is_an_event_error_and_a_reader_shows_it_as_text(
    line, problem
):
    with pytest.raises(EventError) as raised:
        decode(line)
    assert str(raised.value).startswith(problem) and "\n" not in str(raised.value)
    assert read_line(line) == ev.Text(line)  # a reader never dies of a line


def test_an_integer_is_a_float_field_and_a_blank_line_is_nothing():
    assert decode('{"event": "start", "t": 0, "missing": []}') == ev.Start(0, missing=[])
    assert read_line(b"  \n") is None


def test_handlers_dispatch_on_the_type_and_ignore_what_has_none():
    seen = []
    handlers = Handlers({ev.Died: lambda e: seen.append(e.agent) or "dead", ev.Text: seen.append})
    assert handlers.dispatch(ev.Died(0.0, agent=4, reason="x")) == "dead"
    assert handlers.dispatch(ev.Joined(0.0, agent=4)) is None
    assert seen == [4]
    with pytest.raises(TypeError):
        Handlers({dict: print})


def test_every_event_is_in_the_contracts_table_of_the_design():
    """docs/design.md lists the events as a contract; a new kind is added there too."""
    design = (ROOT / "docs" / "design.md").read_text()
    row = next(
        line
        for line in design.splitlines()
        if line.startswith("|") and "`runtime/bridge_events.py`" in line
    )
    listed = set(re.findall(r"`(\w+)`", row.split("|")[1]))
    assert set(KINDS) <= listed


# ---- `swarm up`'s supervisor: its handlers, fed events without a process -----------------------


class Feed:
    """What `up` reads from the bridge (tools/launch/up.py's BridgeEvents), from a list."""

    def __init__(self, events):
        self.events = list(events)

    def get(self, timeout: float):
        import queue

        if not self.events:
            raise queue.Empty
        return self.events.pop(0)


class Lines:
    def __init__(self):
        self.notes, self.shown = [], []

    def note(self, text):
        self.notes.append(text)

    def show(self, text):
        self.shown.append(text)


class ExitedBridge:
    pid = -1  # never signalled: the tests replace signal_group

    def wait(self):
        return 0


def supervise(events, monkeypatch, interrupted=False):
    from types import SimpleNamespace

    from swarm.runtime.signals import StopFlag
    from swarm.tools.launch import up

    signalled = []
    monkeypatch.setattr(up, "signal_group", lambda proc, sig: signalled.append(proc))
    flag = StopFlag()
    if interrupted:
        flag.set()
    lines = Lines()
    formation = SimpleNamespace(ids=(1, 2, 3))
    supervisor = up._Supervisor(
        "c.yaml",
        formation,
        "r",
        up.UpOptions(),
        ["swarm"],
        ExitedBridge(),
        [],
        Feed(events),
        flag,
        lines,
    )
    return supervisor.supervise(), lines, signalled


def test_up_hands_each_event_to_its_handler_and_ends_with_the_verdict(monkeypatch):
    from swarm.tools.launch.up import progress_text

    progress = ev.Progress(t=0.5, max_edge_error=0.1234, alive=3, n=3)
    outcome, lines, _ = supervise(
        [
            ev.Starting(run="r"),
            ev.Unknown({"event": "teleported"}),
            ev.Text("a line of the bridge's"),
            progress,
            ev.Joined(0.0, agent=1),
            ev.Died(1.0, agent=2, reason="liveliness"),
            ev.Finished(2.0, stopped_by="duration"),
            ev.Died(2.5, agent=3, reason="liveliness"),  # after the stop: not a death to tell
            ev.Verdict(VERDICT),
            ev.Ended(),
        ],
        monkeypatch,
    )
    assert outcome == (VERDICT, None)
    assert lines.notes == [
        "up: bridge process running, opening its zenoh session",
        "a line of the bridge's",
        "up: agent 2 died (liveliness) at t = 1.00 s",
    ]
    assert lines.shown == [progress_text(progress)]
    assert progress_text(progress) == (
        "t =    0.50 s   max edge error   12.34 %   agents alive 3/3"
    )


@pytest.mark.parametrize(
    "events, interrupted, error",
    [
        (
            [ev.Ready(run="r", endpoints=[], connect=None, record=None)],
            False,
            "the bridge announced no endpoint",
        ),
        ([ev.Ended()], False, "the bridge exited with status 0 before its verdict"),
        ([ev.NothingRan(), ev.Ended()], True, "interrupted before the run started"),
    ],
)
def test_up_ends_with_one_error_when_the_bridge_gives_no_verdict(
    events, interrupted, error, monkeypatch
):
    (verdict, text), _, signalled = supervise(events, monkeypatch, interrupted=interrupted)
    assert verdict is None and text.startswith(error)
    assert len(signalled) == (1 if interrupted else 0)  # a signal stops the bridge's group


def test_swarm_bridge_prints_the_events_as_lines_or_in_words(capsys):
    from swarm.tools.launch.run_verbs import _Reporter

    events = [
        ev.Ready(run="tri", endpoints=["tcp/127.0.0.1:7"], connect="tcp/127.0.0.1:7", record=None),
        ev.Waiting(alive=1, n=3),
        ev.Joined(0.0, agent=2),
        ev.Start(0.0, missing=[]),
        ev.Progress(t=0.5, max_edge_error=None, alive=3, n=3),
        ev.Died(0.2, agent=3, reason="no answer"),
        ev.Stop(3.12, reason="converged"),
        ev.Finished(3.12, stopped_by="converged"),  # said by the verdict, not in words
    ]
    jsonl = _Reporter(jsonl=True, config_path="c.yaml")
    for event in events:
        jsonl(event)
    assert capsys.readouterr().out.splitlines() == [event.encode() for event in events]
    words = _Reporter(jsonl=False, config_path="c.yaml", agent_flags=" --lockstep")
    for event in events:
        words(event)
    assert capsys.readouterr().err.splitlines() == [
        "bridge: run tri listening on tcp/127.0.0.1:7",
        "bridge: start the agents with: swarm agent c.yaml --id N --run tri "
        "--connect tcp/127.0.0.1:7 --lockstep",
        "bridge: waiting for agents (1/3 alive)",
        "bridge: joined at t = 0.00 s {'agent': 2}",
        "bridge: start at t = 0.00 s {'missing': []}",
        "bridge: t =    0.50 s   max edge error         -   agents alive 3/3",
        "bridge: died at t = 0.20 s {'agent': 3, 'reason': 'no answer'}",
        "bridge: stop at t = 3.12 s {'reason': 'converged'}",
    ]


def test_every_event_has_a_row_in_the_running_docs():
    running = (ROOT / "docs" / "running.md").read_text()
    section = running.split("### The bridge's events", 1)[1].split("\n## ", 1)[0]
    rows = [line.split("|")[1] for line in section.splitlines() if line.startswith("| `")]
    assert set(KINDS) <= {name for row in rows for name in re.findall(r"`(\w+)`", row)}
