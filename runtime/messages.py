"""Wire messages: versioned JSON, validated by pydantic (docs/design.md, "Contracts").

    sense   bridge -> agent  {v, seq, t, rel: {"<neighbour id>": [dx, dy]}}   agent's own frame
    cmd     agent -> bridge  {v, seq, t, u: [ux, uy], sense_seq}               agent's own frame
    status  agent -> any     {v, id, t, ticks, overruns, max_lateness_us, stale_ticks, malformed, ...}
    tick    bridge -> agents {v, tick, t}                                      lockstep clock
    state   bridge -> any    {t, positions: {"<id>": [x, y]}}                  world frame (viewers, MCAP)

`/state` has one encoder and one decoder, side by side (`StateEncoder`, `decode_state`):
the bridge, the recorder and the live viewer write it with the one, and whatever reads it
(the recording's reader, the conformance checks, the benchmarks, a misbehaving agent)
reads it with the other.

The pydantic models are the contract: their JSON Schemas (runtime/schemas.py) are what
docs/protocol.md publishes, and their validators (pydantic-core, straight from bytes) decide
what a message may be. The messages of every tick (sense, tick, cmd; peer mode's loc and
peer, runtime/peer_messages.py) are decoded first by msgspec into Structs of the same fields
(`DecodedSense`, `DecodedTick`, `DecodedCmd`), three times faster or more; what msgspec
refuses goes to the model's validator, which gives the reason, so what the decoders accept
and refuse is the models' (tests/test_hot_decoders.py holds the two side by side). Anything
malformed, non-finite, out of range or of another version raises `DecodeError`, which
callers count and drop: a process never dies of someone else's message.

Encoding formats the few fields by hand (a float's `repr` round-trips exactly, which
lockstep runs rely on for bit-identical trajectories) and refuses non-finite or
out-of-range values with `EncodeError`; only `/state`, ground truth that may hold a
blown-up plant, writes null for them.
"""

from __future__ import annotations

import json
import math
from typing import Annotated, Literal, Mapping, Optional

import msgspec
from pydantic import BaseModel, ConfigDict, Field, PlainValidator, ValidationError

from swarm.runtime.errors import SwarmRuntimeError
from swarm.runtime.keys import MAX_AGENT_ID, parse_agent_id

VERSION = 1
_HEAD_TEXT = '{"v":%d,' % VERSION  # every encoded message starts with its version
_HEAD = _HEAD_TEXT.encode()
MAX_ABS = 1e9  # metres or metres/second: anything larger is out of range
MAX_TIME = 1e9  # seconds
MAX_COUNT = 2**53  # sequence numbers and counters stay exact as JSON numbers
# The longest sense, cmd, status or tick message a receiver takes (docs/protocol.md); the
# longest one a run sends is a few kB (a status with its lateness histogram, a measurement
# with 1,024 unseen neighbours). A longer one is refused as malformed before it is parsed,
# so it costs a length check, not a parse, and its body is never recorded.
MAX_MESSAGE_BYTES = 65_536
# What a receiver hands on in place of a longer payload, rather than copy it out of zenoh.
OVERSIZED = bytes(MAX_MESSAGE_BYTES + 1)


class DecodeError(SwarmRuntimeError, ValueError):
    """A message that cannot be used. `str(error)` is one line naming the problem."""


class EncodeError(SwarmRuntimeError, ValueError):
    """A message that must not be sent (non-finite or out-of-range values)."""


Coordinate = Annotated[float, Field(ge=-MAX_ABS, le=MAX_ABS)]
Vector = tuple[Coordinate, Coordinate]
Count = Annotated[int, Field(ge=0, le=MAX_COUNT)]
Seconds = Annotated[float, Field(ge=0.0, le=MAX_TIME)]
# An agent id as a JSON number (`id`, `unseen`): an integer, never "3" or 3.0.
AgentId = Annotated[int, Field(strict=True, ge=1, le=MAX_AGENT_ID)]


# Keys already parsed: every measurement repeats the same few, and a dict lookup costs a
# fraction of `parse_agent_id` on the agent's path. Only valid keys are kept, at most
# `_KNOWN_KEYS_MAX` of them, so no sender can grow it without bound.
_KNOWN_KEYS: dict[str, int] = {}
_KNOWN_KEYS_MAX = 4096


def _agent_key(text: object) -> int:
    # An agent id as a JSON object key (`rel`, `positions`) is a string: one spelling per
    # id, as in a key expression (`runtime/keys.parse_agent_id`), so "03", "+3", " 3",
    # "3.0" and "3_0" are malformed rather than credited to an agent.
    if type(text) is str:
        agent = _KNOWN_KEYS.get(text)
        if agent is not None:
            return agent
    agent = parse_agent_id(text) if isinstance(text, str) else None
    if agent is None:
        raise ValueError("not an agent id (ASCII digits, no leading zero, at most 1000000)")
    if type(text) is str and len(_KNOWN_KEYS) < _KNOWN_KEYS_MAX:
        _KNOWN_KEYS[text] = agent
    return agent


AgentKey = Annotated[int, PlainValidator(_agent_key, json_schema_input_type=str)]


AGENT_ID_PATTERN = "^[1-9][0-9]{0,6}$"  # an agent id as a JSON object key


class Wire(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False, frozen=True)


class Sense(Wire):
    """A measurement, bridge -> agent on swarm/<run>/agent/<id>/sense (docs/protocol.md)."""

    v: Literal[VERSION]
    seq: Count
    t: Seconds = Field(description="plant time of the measurement (s)")
    rel: dict[AgentKey, Vector] = Field(
        description="neighbour id -> [dx, dy] in the agent's frame",
        json_schema_extra={"propertyNames": {"pattern": AGENT_ID_PATTERN}},
    )
    unseen: tuple[AgentId, ...] = Field(
        (), max_length=1024, description="neighbours out of sensor range at this measurement"
    )


class Cmd(Wire):
    """A velocity command, agent -> bridge on swarm/<run>/agent/<id>/cmd (docs/protocol.md)."""

    v: Literal[VERSION]
    seq: Count = Field(description="the agent's tick; in lockstep, the bridge's tick it answers")
    t: Seconds = Field(description="the tick's time on the agent's clock (lockstep: plant time)")
    u: Vector = Field(description="velocity command in the agent's frame")
    sense_seq: Optional[Count] = Field(description="seq of the measurement it was computed from")


class Status(Wire):
    """An agent's loop statistics on swarm/<run>/agent/<id>/status (docs/protocol.md)."""

    v: Literal[VERSION]
    id: AgentId
    t: Seconds = Field(description="the agent's clock (s since it started; lockstep: plant time)")
    mode: Literal["wall", "lockstep"]
    ticks: Count
    overruns: Count = Field(description="deadlines missed and skipped (never burst)")
    late_ticks: Count = Field(description="ticks that started later than the late threshold")
    max_lateness_us: Annotated[float, Field(ge=0.0, le=MAX_TIME * 1e6)]
    stale_ticks: Count = Field(description="ticks that commanded zero on a stale measurement")
    waiting_ticks: Count = Field(description="ticks before the first measurement (nothing sent)")
    malformed: Count = Field(description="messages dropped as malformed")
    received: Count = Field(description="measurements accepted")
    sent: Count = Field(description="commands published")
    final: bool = Field(description="the last status before the agent exits")
    measured_ticks: Count = Field(
        0, description="wall mode: ticks started by a new measurement's arrival"
    )
    lateness_hist: tuple[Count, ...] = Field(
        (),
        max_length=64,
        description="ticks per lateness bucket since the start (edges: runtime.clock.LATENESS_EDGES_US)",
    )
    blind_ticks: Count = Field(
        0, description="ticks that held still: a parent was out of sensor range"
    )
    overwritten: Count = Field(
        0,
        description="wall mode: measurements that arrived but were replaced by a newer one "
        "before the agent took them",
    )


class Tick(Wire):
    """A lockstep tick, bridge -> agents on swarm/<run>/clock (docs/protocol.md)."""

    v: Literal[VERSION]
    tick: Count = Field(description="the control tick; the commands that answer it carry it as seq")
    t: Seconds = Field(description="plant time of the tick (s)")


class State(Wire):
    """Ground truth in the world frame, for viewers and the recording (encoded by
    `StateEncoder`); null stands for a coordinate that is not a finite number."""

    t: Seconds = Field(description="plant time (s)")
    positions: dict[AgentKey, tuple[Optional[float], Optional[float]]] = Field(
        description="agent id -> [x, y] (m) in the world frame",
        json_schema_extra={"propertyNames": {"pattern": AGENT_ID_PATTERN}},
    )


def _decoder(model: type[Wire]):
    # What `model.model_validate_json` calls, without its Python wrapper around it: the
    # same validation, one Python call fewer on every message's path.
    validate = model.__pydantic_validator__.validate_json
    name = model.__name__.lower()

    def decode(payload: bytes | bytearray | memoryview | str):
        if len(payload) > MAX_MESSAGE_BYTES:
            raise DecodeError(f"{name}: longer than {MAX_MESSAGE_BYTES} bytes")
        try:
            return validate(payload)
        except ValidationError as error:
            raise DecodeError(f"{name}: {_first_problem(error)}") from None
        except (TypeError, ValueError, RecursionError) as error:  # not bytes at all, or too deep
            raise DecodeError(f"{name}: {type(error).__name__}") from None

    decode.__name__ = f"decode_{name}"
    decode.__doc__ = f"bytes -> {model.__name__}, or DecodeError."
    return decode


def received(payload) -> bytes:
    """A zenoh payload's bytes, or `OVERSIZED` for one longer than `MAX_MESSAGE_BYTES`
    (not copied: the decoders refuse it by its length)."""
    return payload.to_bytes() if len(payload) <= MAX_MESSAGE_BYTES else OVERSIZED


def _first_problem(error: ValidationError) -> str:
    item = error.errors(include_url=False)[0]
    where = ".".join(str(part) for part in item["loc"])
    more = f" (+{error.error_count() - 1} more)" if error.error_count() > 1 else ""
    return f"{where + ': ' if where else ''}{item['msg']}{more}"


decode_status = _decoder(Status)


# ---- the hot messages: msgspec first -------------------------------------------------------
# The same fields and bounds as `Sense`, `Tick` and `Cmd`, as msgspec spells them (µs a call
# of each decoder: benchmarks/README.md, "The hot messages decoded by msgspec"). msgspec
# reads an agent id as an object key only in its one spelling ("3", not "03", "+3" or "3.0"),
# as `_agent_key` does.
_Coordinate = Annotated[float, msgspec.Meta(ge=-MAX_ABS, le=MAX_ABS)]
_Vector = tuple[_Coordinate, _Coordinate]
_Count = Annotated[int, msgspec.Meta(ge=0, le=MAX_COUNT)]
_Seconds = Annotated[float, msgspec.Meta(ge=0.0, le=MAX_TIME)]
_AgentId = Annotated[int, msgspec.Meta(ge=1, le=MAX_AGENT_ID)]


class DecodedMessage(msgspec.Struct, frozen=True, forbid_unknown_fields=True, gc=False):
    """What the hot decoders give; each message's Struct inherits these options. gc=False:
    a decoded message holds numbers only, so it can be in no reference cycle, and the
    collector need not track one per message."""


class DecodedSense(DecodedMessage):
    """A `Sense` as `decode_sense` gives it (and the ROS 2 bus builds it)."""

    v: Literal[VERSION]
    seq: _Count
    t: _Seconds
    rel: dict[_AgentId, _Vector]
    unseen: Annotated[tuple[_AgentId, ...], msgspec.Meta(max_length=1024)] = ()


class DecodedTick(DecodedMessage):
    """A `Tick` as `decode_tick` gives it."""

    v: Literal[VERSION]
    tick: _Count
    t: _Seconds


class DecodedCmd(DecodedMessage):
    """A `Cmd` as `decode_cmd` gives it."""

    v: Literal[VERSION]
    seq: _Count
    t: _Seconds
    u: _Vector
    sense_seq: Optional[_Count]


def _hot_decoder(struct: type[DecodedMessage], model: type[Wire]):
    """bytes -> `struct`, or DecodeError: msgspec first; what it refuses, the model's
    validator decides. That validator also takes a few spellings msgspec refuses (`"v": 1.0`
    or `true`, which equal 1 for pydantic's Literal), so those decode as before too."""
    fast = msgspec.json.Decoder(struct).decode
    reference = _decoder(model)
    fields = struct.__struct_fields__
    refused = (msgspec.DecodeError, TypeError)  # msgspec.ValidationError is a DecodeError

    def decode(payload: bytes | bytearray | memoryview | str):
        if len(payload) <= MAX_MESSAGE_BYTES:
            try:
                return fast(payload)
            except refused:
                pass
        message = reference(payload)  # raises DecodeError with its reason
        return struct(**{name: getattr(message, name) for name in fields})

    decode.__name__ = f"decode_{model.__name__.lower()}"
    decode.__doc__ = f"bytes -> {struct.__name__} (the fields of {model.__name__}), or DecodeError."
    return decode


decode_sense = _hot_decoder(DecodedSense, Sense)
decode_tick = _hot_decoder(DecodedTick, Tick)
decode_cmd = _hot_decoder(DecodedCmd, Cmd)


# ---- encoding -------------------------------------------------------------------------------


def _finite(value: float, limit: float, what: str) -> float:
    value = float(value)
    if not (-limit <= value <= limit):  # also false for NaN
        raise EncodeError(f"{what} = {value!r} is not a finite number within +-{limit:g}")
    return value


def _count(value: int, what: str) -> int:
    if not (isinstance(value, int) and 0 <= value <= MAX_COUNT):
        raise EncodeError(f"{what} = {value!r} is not a count in [0, 2^53]")
    return value


def _time(value: float, what: str = "t") -> float:
    value = float(value)
    if not (0.0 <= value <= MAX_TIME):
        raise EncodeError(f"{what} = {value!r} is not a time in [0, {MAX_TIME:g}] s")
    return value


_CMD = _HEAD_TEXT + '"seq":%d,"t":%r,"u":[%r,%r],"sense_seq":%s}'


_SEQ_HEAD = (_HEAD_TEXT + '"seq":').encode()


def seq_hint(payload: bytes) -> Optional[int]:
    """The seq of a command written as `encode_cmd` writes it (first after the version),
    read without parsing the message; None if it is not written so. A hint only: the
    message may still be malformed."""
    if not payload.startswith(_SEQ_HEAD):
        return None
    start = len(_SEQ_HEAD)
    end = payload.find(b",", start, start + 17)  # 2^53 has 16 digits
    digits = payload[start:end]
    return int(digits) if end > start and digits.isdigit() else None


_CMD_PLAIN = _HEAD_TEXT + '"seq":%d,"t":%r,"u":[%r,%r],"sense_seq":%d}'
_FLOAT, _INT = float, int


def encode_cmd(seq: int, t: float, ux: float, uy: float, sense_seq: int | None) -> bytes:
    # Every agent's every tick: plain floats and ints in range take one test and one
    # format, the bytes `_encode_cmd_checked` gives for them (tests/test_runtime_messages.py).
    if (
        type(ux) is _FLOAT
        and type(uy) is _FLOAT
        and type(t) is _FLOAT
        and type(seq) is _INT
        and type(sense_seq) is _INT
        and -MAX_ABS <= ux <= MAX_ABS
        and -MAX_ABS <= uy <= MAX_ABS
        and 0.0 <= t <= MAX_TIME
        and 0 <= seq <= MAX_COUNT
        and 0 <= sense_seq <= MAX_COUNT
    ):
        return (_CMD_PLAIN % (seq, t, ux, uy, sense_seq)).encode()
    return _encode_cmd_checked(seq, t, ux, uy, sense_seq)


def _encode_cmd_checked(seq, t, ux, uy, sense_seq) -> bytes:
    """Any numbers (a numpy float, a bool, None for sense_seq), each checked on its own."""
    ux = _finite(ux, MAX_ABS, "u[0]")
    uy = _finite(uy, MAX_ABS, "u[1]")
    last = "null" if sense_seq is None else _count(sense_seq, "sense_seq")
    return (_CMD % (_count(seq, "seq"), _time(t), ux, uy, last)).encode()


def encode_sense(seq: int, t: float, rel: Mapping[int, tuple[float, float]], unseen=()) -> bytes:
    parts = []
    for agent, (dx, dy) in rel.items():
        parts.append(
            '"%d":[%r,%r]'
            % (
                agent,
                _finite(dx, MAX_ABS, f"rel[{agent}][0]"),
                _finite(dy, MAX_ABS, f"rel[{agent}][1]"),
            )
        )
    tail = ',"unseen":[%s]' % ",".join("%d" % a for a in unseen) if unseen else ""
    return (
        _HEAD_TEXT
        + '"seq":%d,"t":%r,"rel":{%s}%s}' % (_count(seq, "seq"), _time(t), ",".join(parts), tail)
    ).encode()


class SenseEncoder:
    """Fast sense encoding for one agent whose neighbours never change (the bridge's hot path).

    `encode(seq, t, flat)` takes `flat = [dx_1, dy_1, dx_2, dy_2, ...]` in the order of
    `neighbours`, already known to be finite and within range (the bridge checks whole
    arrays at once with numpy).
    """

    def __init__(self, neighbours: tuple[int, ...]):
        self.neighbours = tuple(neighbours)
        pairs = ",".join(f'"{a}":[%r,%r]' for a in self.neighbours)
        self._template = _HEAD_TEXT + '"seq":%d,"t":%r,"rel":{' + pairs + "}}"

    def encode(self, seq: int, t: float, flat) -> bytes:
        return (self._template % (seq, t, *flat)).encode()


def _repr_writer():
    """pydantic-core's JSON writer (`to_json`), used to format a list of floats as `repr`
    would, about ten times faster (1 µs for the 34 numbers of the paper formation's tick,
    against 11.6 µs of `%r`: benchmarks/README.md, "The lockstep bridge's tick"); or None
    where this pydantic-core does not write as `repr` does.

    It writes every float from 1e-4 up to 1e16 (a measurement is within 1e9) as `repr`
    does, the shortest digits that read back as that float, without an exponent; below
    1e-4 `repr` writes an exponent (`1e-05`), which it does not (`0.00001`), so those come
    out with "0.0000" or an "e" in them, and the caller formats them with `%r` instead.
    Checked here on numbers of each kind, once, at import; tests/test_runtime_messages.py
    checks millions more."""
    try:
        from pydantic_core import to_json
    except ImportError:  # pragma: no cover - pydantic-core is what pydantic runs on
        return None
    alike = [0.1, -2.5, 1 / 3, 1e-4, -0.00012, 2.0**-13, 0.00099, 123.456, -1e9]
    alike += [999999999.9999999, 0.0, -0.0, 1.0, 4.35e-1, 1e15, 9999999999999998.0]
    expected = ("[" + ",".join(map(repr, alike)) + "]").encode()
    unlike = to_json([1e-5, -3.3e-7, 9.99e-5, 5e-324])[1:-1].split(b",")
    if to_json(alike) != expected or any(not _repr_unlike(text) for text in unlike):
        return None
    return to_json


def _repr_unlike(text: bytes) -> bool:
    """Whether `_repr_writer` may have written a number in `text` otherwise than `repr`."""
    return b"0.0000" in text or b"e" in text


_REPR_WRITER = _repr_writer()


class SenseBatchEncoder:
    """The sense messages of several agents for one tick, the same bytes as each agent's
    `SenseEncoder` gives, formatted in one go (the lockstep bridge's hot path): the shared
    head (`seq`, `t`) once, every agent's numbers in one formatting call, pydantic-core's
    where it writes them as `repr` does (`_repr_writer`), else `%r`.

    `encode(seq, t, flat)` takes every agent's `[dx_1, dy_1, ...]` one after the other, in
    the order of `neighbours` (agent -> its neighbours), as Python floats already known to
    be finite and within range, and returns one message per agent in that order.
    """

    _SPLIT = b"\n"  # never in a formatted number, so it cuts the formatted body apart

    def __init__(self, neighbours: Mapping[int, tuple[int, ...]]):
        self.agents = tuple(neighbours)
        self._head = (_HEAD_TEXT + '"seq":%d,"t":%r,"rel":{').encode()
        bodies = [",".join(f'"{a}":[%r,%r]' for a in neighbours[agent]) for agent in self.agents]
        self._body = self._SPLIT.join((body + "}}").encode() for body in bodies)
        # the same with the numbers already written (bytes, from `_REPR_WRITER`)
        self._body_written = self._body.replace(b"%r", b"%s")

    def encode(self, seq: int, t: float, flat) -> list[bytes]:
        head = self._head % (seq, t)
        write = _REPR_WRITER
        if write is not None:
            written = write(flat)
            if not _repr_unlike(written):
                numbers = tuple(written[1:-1].split(b",")) if len(flat) else ()
                body = self._body_written % numbers
                return [head + part for part in body.split(self._SPLIT)]
        return [head + part for part in (self._body % tuple(flat)).split(self._SPLIT)]


class StateEncoder:
    """`/state` bytes of one formation: what the bridge publishes on `state` and records.

    `encode(t, flat)` takes `flat = [x_1, y_1, x_2, y_2, ...]` in the order of `ids`.
    Coordinates are formatted with `%.17g`, which round-trips every double exactly
    (a lockstep recording is compared bit for bit) and formats faster than `repr`. A
    coordinate that is not a finite number is written as null, as `State` says.
    """

    def __init__(self, ids):
        self.ids = tuple(ids)
        pairs = ",".join(f'"{a}":[%.17g,%.17g]' for a in self.ids)
        self._template = '{"t":%r,"positions":{' + pairs + "}}"
        self.with_null = 0  # records written with null for a coordinate that is not finite

    def encode(self, t: float, flat: list[float]) -> bytes:
        if len(flat) != 2 * len(self.ids):
            raise EncodeError(
                f"/state: expected {len(self.ids)} positions [x, y], got {len(flat)} numbers"
            )
        total = sum(flat)
        if total - total == 0.0:  # every value finite (inf or NaN would make this NaN)
            return (self._template % (float(t), *flat)).encode()
        return self._with_null(float(t), flat)

    def encode_state(self, state: State) -> bytes:
        """The bytes of a decoded `State` (`decode_state`): the same bytes it was decoded
        from, when those came from an encoder of the same ids. A None coordinate is NaN."""
        flat = [
            math.nan if value is None else value
            for agent in self.ids
            for value in state.positions[agent]
        ]
        return self.encode(state.t, flat)

    def _with_null(self, t: float, flat: list) -> bytes:
        self.with_null += 1
        values = [v if math.isfinite(v) else None for v in flat]
        positions = {str(a): values[2 * i : 2 * i + 2] for i, a in enumerate(self.ids)}
        return json.dumps({"t": t, "positions": positions}, separators=(",", ":")).encode()


# What reads `/state` back: a `State`, a null coordinate as None (`StateEncoder.encode_state`
# turns it back into the same bytes).
decode_state = _decoder(State)


def encode_tick(tick: int, t: float) -> bytes:
    return _HEAD + b'"tick":%d,"t":%b}' % (_count(tick, "tick"), repr(_time(t)).encode())


def encode_status(status: Status) -> bytes:
    return status.model_dump_json().encode()
