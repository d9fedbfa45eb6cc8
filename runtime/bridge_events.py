"""The bridge's events: the JSON lines `swarm bridge --jsonl` and `swarm pool-bridge` print
on stdout, one event a line, for `swarm up`, the sweeps and the benchmarks to read
(docs/design.md, "Contracts and their owners").

    {"event": "ready", "run": "tri-1a2b3c", "endpoints": [...], "connect": "tcp/...", "record": null}

Each kind is a frozen dataclass named by its `name` (`Ready` is `ready`), its fields in the
order the line has them: `encode()` gives the line, `decode(line)` the event. The bridge
builds events, never dicts, so a field cannot be misspelt on one side only. A field whose
value is `ABSENT` is not in the line at all (`Ready.live` without a live viewer), which
is not the same as null (`Ready.record` of a run that records nothing).

A reader also meets what is not an event: a line that is not JSON, or not an event,
decodes as `Text` (shown as it came), an event of a kind this version does not know as
`Unknown` (ignored), and the end of the stream is `Ended`. Readers dispatch on the type,
through `Handlers`, the way ROS 2 launch hands its typed events (`ProcessExited`, ...) to
the handlers registered for them.

A new kind: a class here (registered by `@event`), a case in tests/test_bridge_events.py,
a row in docs/running.md's table and its name in docs/design.md's contracts (tested).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, fields
from typing import Any, Callable, ClassVar, Optional, TypeVar, Union, get_args, get_origin

from swarm.runtime.errors import SwarmRuntimeError


class _Absent:
    """The value of a field that is not in the line (falsy, like a missing key's .get())."""

    _instance: Optional[_Absent] = None

    def __new__(cls):
        if cls._instance is None:
            cls._instance = super().__new__(cls)
        return cls._instance

    def __bool__(self) -> bool:
        return False

    def __repr__(self) -> str:
        return "ABSENT"


ABSENT: Any = _Absent()


class EventError(SwarmRuntimeError, ValueError):
    """A line that names a known event but does not hold its fields (one line)."""


@dataclass(frozen=True)
class Event:
    """One of the bridge's events. `name` is its `"event"` value on the line."""

    name: ClassVar[str] = ""

    def to_dict(self) -> dict:
        """The line as a dict: `event` first, then the fields in order, ABSENT ones left out."""
        out = {"event": self.name}
        for name in _names(type(self)):
            value = getattr(self, name)
            if value is not ABSENT:
                out[name] = value
        return out

    def encode(self) -> str:
        """The JSON line (without its newline): `json.dumps` of `to_dict()`."""
        return json.dumps(self.to_dict())


KINDS: dict[str, type[Event]] = {}  # name -> class, every event this version knows
E = TypeVar("E", bound=type[Event])


def event(name: str) -> Callable[[E], E]:
    """Register an event class under its name on the line."""

    def register(cls: E) -> E:
        cls.name = name
        KINDS[name] = cls
        return cls

    return register


# ---- the bridge's events, in the order a run has them ----------------------------------------


@event("starting")
@dataclass(frozen=True)
class Starting(Event):
    """The process runs and opens its zenoh session (`pool` for a pool's bridge member)."""

    run: str = ABSENT
    pool: str = ABSENT


@event("ready")
@dataclass(frozen=True)
class Ready(Event):
    """The session is open: agents connect to `connect` (a pool member has no run or record)."""

    run: str = ABSENT
    pool: str = ABSENT
    endpoints: list = ABSENT
    connect: Optional[str] = None
    record: Optional[str] = ABSENT
    live: str = ABSENT  # the Foxglove viewer's URL, with --live


@event("waiting")
@dataclass(frozen=True)
class Waiting(Event):
    """Not every agent is alive yet (about once a second until they are, or the start timeout)."""

    alive: int
    n: int


@event("start")
@dataclass(frozen=True)
class Start(Event):
    """The plant started at plant time `t`, without the agents in `missing`."""

    t: float
    missing: list


@event("progress")
@dataclass(frozen=True)
class Progress(Event):
    """About once a second: the largest edge error now (None if not finite), agents alive."""

    t: float
    max_edge_error: Optional[float]
    alive: int
    n: int


@event("joined")
@dataclass(frozen=True)
class Joined(Event):
    t: float
    agent: int


@event("died")
@dataclass(frozen=True)
class Died(Event):
    """An agent's liveliness token went, or (lockstep) it did not answer in time."""

    t: float
    agent: int
    reason: str


@event("falling_behind")
@dataclass(frozen=True)
class FallingBehind(Event):
    """A wall-clock run does not keep up (sim_bridge/realtime.py's judgement)."""

    t: float
    realtime: dict


@event("stop")
@dataclass(frozen=True)
class Stop(Event):
    t: float
    reason: str


@event("finished")
@dataclass(frozen=True)
class Finished(Event):
    """The plant stopped: the agents may leave (they publish their final statuses first)."""

    t: float
    stopped_by: Optional[str]


@event("verdict")
@dataclass(frozen=True)
class Verdict(Event):
    """The run's verdict (docs/running.md), once the recording is closed with it."""

    verdict: dict


@event("nothing_ran")
@dataclass(frozen=True)
class NothingRan(Event):
    """Stopped before the first plant step: no verdict follows, nothing was recorded."""


@event("gust_start")
@dataclass(frozen=True)
class GustStart(Event):
    """A scenario's gust starts (formation/scenario.py); `index`: its place in `scenario:`."""

    t: float
    index: int


@event("gust_end")
@dataclass(frozen=True)
class GustEnd(Event):
    """A scenario's gust ends; `index`: its place in `scenario:`."""

    t: float
    index: int


@event("fault_start")
@dataclass(frozen=True)
class FaultStart(Event):
    """A scenario's fault window opens: its link rule is on; `index`: its place in `scenario:`."""

    t: float
    index: int


@event("fault_end")
@dataclass(frozen=True)
class FaultEnd(Event):
    t: float
    index: int


@event("blind_start")
@dataclass(frozen=True)
class BlindStart(Event):
    """A scenario's sensor failure: agent `agent`'s links to `parents` go blind."""

    t: float
    index: int
    agent: int
    parents: list


@event("blind_end")
@dataclass(frozen=True)
class BlindEnd(Event):
    t: float
    index: int
    agent: int


@event("waypoint")
@dataclass(frozen=True)
class WaypointChange(Event):
    """A scenario's waypoint change: the leader leaves for its new legs."""

    t: float
    index: int


# Process events: the bridge says when (plant time), `swarm up`'s supervisor acts on the
# real process (tools/launch/up.py); in lockstep the bridge waits for the effect.


@event("agent_kill")
@dataclass(frozen=True)
class AgentKill(Event):
    """SIGKILL agent `agent`'s process (a kill, or a restart's start)."""

    t: float
    index: int
    agent: int


@event("agent_stop")
@dataclass(frozen=True)
class AgentStop(Event):
    """SIGSTOP agent `agent`'s process."""

    t: float
    index: int
    agent: int


@event("agent_continue")
@dataclass(frozen=True)
class AgentContinue(Event):
    """SIGCONT agent `agent`'s process (a stop's end)."""

    t: float
    index: int
    agent: int


@event("agent_start")
@dataclass(frozen=True)
class AgentStart(Event):
    """Start a new process for agent `agent` (a restart's end, or an add)."""

    t: float
    index: int
    agent: int


@event("ros2_problem")
@dataclass(frozen=True)
class Ros2Problem(Event):
    """A `--ros2` run met a message it could not take (wrong type, bad CDR, another type
    hash): one line, and the run goes on (docs/ros2.md)."""

    text: str


@event("bad_message")
@dataclass(frozen=True)
class BadMessage(Event):
    """A pool member skipped a malformed message."""

    error: str


@event("done")
@dataclass(frozen=True)
class Done(Event):
    """A pool member finished run `run` (`error` None if it ran)."""

    run: str
    error: Optional[str]


# ---- what a reader meets besides events ------------------------------------------------------


@dataclass(frozen=True)
class Text(Event):
    """A line that is not an event (not JSON, or of a kind this version does not know)."""

    name: ClassVar[str] = "text"
    text: str


@dataclass(frozen=True)
class Unknown(Event):
    """An event of a kind this version does not know (a newer bridge's): readers ignore it."""

    name: ClassVar[str] = "unknown"
    record: dict


@dataclass(frozen=True)
class Ended(Event):
    """The end of the stream: the process closed its stdout (it exits)."""

    name: ClassVar[str] = "eof"


# ---- decoding ---------------------------------------------------------------------------------


def decode(line: Union[str, bytes]) -> Event:
    """One line as its event; `Text` if it is not one. Raises EventError for a line of a
    known kind whose fields are wrong (a reader shows it as text: see `read_line`)."""
    text = line.decode(errors="replace") if isinstance(line, bytes) else line
    text = text.strip()
    try:
        record = json.loads(text)
    except ValueError:
        return Text(text)
    if not isinstance(record, dict) or not isinstance(record.get("event"), str):
        return Text(text)
    if record["event"] not in KINDS:
        return Unknown(record)
    cls = KINDS[record["event"]]
    values = {key: value for key, value in record.items() if key != "event"}
    known = _names(cls)
    extra = sorted(set(values) - set(known))
    if extra:
        raise EventError(f"{cls.name}: unknown field {extra[0]!r}")
    for name, kind in _types(cls).items():
        if name in values and not _is(values[name], kind):
            raise EventError(f"{cls.name}: {name} = {values[name]!r} is not {_type_name(kind)}")
    try:
        return cls(**values)
    except TypeError:  # a required field is missing
        missing = [name for name in known if name not in values]
        raise EventError(f"{cls.name}: no {missing[0]!r}") from None


def read_line(line: Union[str, bytes]) -> Optional[Event]:
    """What a reader makes of one line: its event, `Text` for anything else (a line of a
    known kind with wrong fields too: a reader never dies of a line), None if blank."""
    text = line.decode(errors="replace") if isinstance(line, bytes) else line
    text = text.strip()
    if not text:
        return None
    try:
        return decode(text)
    except EventError:
        return Text(text)


class Handlers:
    """Event type -> handler, as ROS 2 launch registers an `OnProcessExit` for its events:
    `dispatch(event)` calls the handler registered for the event's type and returns what it
    returns; an event with no handler is ignored (None)."""

    def __init__(self, handlers: dict[type[Event], Callable[[Any], Any]]):
        unknown = [kind for kind in handlers if not issubclass(kind, Event)]
        if unknown:
            raise TypeError(f"not event types: {unknown}")
        self.handlers = dict(handlers)

    def dispatch(self, event: Event):
        handler = self.handlers.get(type(event))
        return None if handler is None else handler(event)


# ---- field types -----------------------------------------------------------------------------

_NAMES: dict[type, tuple[str, ...]] = {}
_TYPES: dict[type, dict[str, Any]] = {}


def _names(cls: type[Event]) -> tuple[str, ...]:
    names = _NAMES.get(cls)
    if names is None:
        names = _NAMES[cls] = tuple(f.name for f in fields(cls))
    return names


def _types(cls: type[Event]) -> dict[str, Any]:
    kinds = _TYPES.get(cls)
    if kinds is None:
        import typing

        hints = typing.get_type_hints(cls)
        kinds = _TYPES[cls] = {name: hints[name] for name in _names(cls)}
    return kinds


def _is(value, kind) -> bool:
    if get_origin(kind) is Union:
        return any(_is(value, option) for option in get_args(kind))
    if kind is type(None):
        return value is None
    if kind is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if kind is int:
        return isinstance(value, int) and not isinstance(value, bool)
    return isinstance(value, get_origin(kind) or kind)


def _type_name(kind) -> str:
    if get_origin(kind) is Union:
        return " or ".join(_type_name(option) for option in get_args(kind))
    return "null" if kind is type(None) else getattr(kind, "__name__", str(kind))
