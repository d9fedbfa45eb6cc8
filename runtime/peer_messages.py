"""Wire messages of peer mode (`exchange: peer`, docs/protocol.md#peer-mode).

    loc    bridge -> agent   {v, seq, t, p: [x, y], heading}   on agent/<id>/loc; world frame
    peer   agent -> peers    {v, id, seq, t, p: [x, y]}        on agent/<id>/peer (its own)
                                                                 delivered on agent/<rx>/heard

`loc` is an agent's own localisation: its position and the heading of its own frame (rad,
world -> agent frame is a rotation by -heading), as its localisation reports them, errors
included. `peer` is what an agent broadcasts of itself at its rate: its id, a sequence
number (its tick), the time of the localisation it carries and its estimate. The simulated
channel hands a broadcast to each child of the sender on the child's `heard` key,
unchanged. Encoding and decoding follow `runtime.messages`: floats by `repr` (exact), msgspec
first and the model's validator for what it refuses, and anything malformed raises
`DecodeError`.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from swarm.runtime.messages import (
    _HEAD_TEXT,
    MAX_ABS,
    VERSION,
    AgentId,
    Count,
    DecodedMessage,
    Seconds,
    Vector,
    Wire,
    _AgentId,
    _Coordinate,
    _Count,
    _count,
    _finite,
    _hot_decoder,
    _Seconds,
    _time,
    _Vector,
)


class Loc(Wire):
    """An agent's own localisation, bridge -> agent on swarm/<run>/agent/<id>/loc."""

    v: Literal[VERSION]
    seq: Count
    t: Seconds = Field(description="plant time of the fix (s)")
    p: Vector = Field(description="the agent's estimated position, world frame")
    heading: float = Field(
        ge=-MAX_ABS,
        le=MAX_ABS,
        description="the estimated orientation of the agent's own frame (rad, world frame)",
    )


class Peer(Wire):
    """An agent's broadcast of itself on swarm/<run>/agent/<id>/peer; the simulated channel
    delivers it to each of the sender's children on swarm/<run>/agent/<child>/heard."""

    v: Literal[VERSION]
    id: AgentId = Field(description="the sender")
    seq: Count = Field(description="the sender's tick (lockstep: the bridge's tick)")
    t: Seconds = Field(description="plant time of the localisation the estimate comes from")
    p: Vector = Field(description="the sender's estimated position, world frame")


class DecodedLoc(DecodedMessage):
    """A `Loc` as `decode_loc` gives it (runtime/messages.py, "the hot messages")."""

    v: Literal[VERSION]
    seq: _Count
    t: _Seconds
    p: _Vector
    heading: _Coordinate  # the bound of `Loc.heading`


class DecodedPeer(DecodedMessage):
    """A `Peer` as `decode_peer` gives it."""

    v: Literal[VERSION]
    id: _AgentId
    seq: _Count
    t: _Seconds
    p: _Vector


decode_loc = _hot_decoder(DecodedLoc, Loc)
decode_peer = _hot_decoder(DecodedPeer, Peer)

LOC_FORMAT = _LOC = _HEAD_TEXT + '"seq":%d,"t":%r,"p":[%r,%r],"heading":%r}'
_PEER = _HEAD_TEXT + '"id":%d,"seq":%d,"t":%r,"p":[%r,%r]}'


def encode_loc(seq: int, t: float, x: float, y: float, heading: float) -> bytes:
    return (
        _LOC
        % (
            _count(seq, "seq"),
            _time(t),
            _finite(x, MAX_ABS, "p[0]"),
            _finite(y, MAX_ABS, "p[1]"),
            _finite(heading, MAX_ABS, "heading"),
        )
    ).encode()


def encode_peer(agent: int, seq: int, t: float, x: float, y: float) -> bytes:
    return (
        _PEER
        % (
            _count(agent, "id"),
            _count(seq, "seq"),
            _time(t),
            _finite(x, MAX_ABS, "p[0]"),
            _finite(y, MAX_ABS, "p[1]"),
        )
    ).encode()
