"""The kit's peer-mode messages on the ROS 2 face (`swarm conformance --ros2` with
`exchange: peer`, docs/ros2.md "Conformance on the ROS 2 face").

The kit writes every fix and broadcast it sends as JSON (peer_checks.py, peer_wall.py,
peer_robust.py), good and bad ones alike. On the face each goes out as CDR of its numbers
as they are, unchecked (`loc_cdr`, `peer_cdr`): a coordinate beyond 1e9, NaN or Infinity
in a position or a heading, a seq beyond 2^53, a negative time or an id 0 are CDR that the
agent must refuse itself, as the JSON agent refuses their JSON. What CDR cannot carry gives
None, and the bridge sends a payload that is not CDR of the type in its place, which the
agent must survive the same way: the JSON-only faults (garbage, a truncated text, a wrong
`v`, a field missing or unknown, not an object) and numbers the field's type cannot hold
(an infinite time, `1e400` or `true` as seq, an id that is a float, a string, `true`,
negative or beyond uint32).

The agent's own broadcasts come back as the JSON `peer` of the same numbers
(`peer_json`), so the kit judges them as on the JSON face.
"""

from __future__ import annotations

import json
import math
from typing import Optional

from swarm.runtime import cdr
from swarm.runtime.messages import DecodeError, EncodeError
from swarm.runtime.peer_messages import encode_peer

LOC_FIELDS = {"v", "seq", "t", "p", "heading"}
PEER_FIELDS = {"v", "id", "seq", "t", "p"}
UINT32, UINT64, INT32 = 1 << 32, 1 << 64, 1 << 31


def _number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _count(value, limit: int) -> bool:
    """An integer a CDR unsigned field of `limit` values holds."""
    return isinstance(value, int) and not isinstance(value, bool) and 0 <= value < limit


def _fields(payload: bytes, names: set) -> Optional[dict]:
    """The JSON message's fields if CDR of its type can carry every one, else None."""
    try:
        fields = json.loads(payload)  # NaN and Infinity as Python's json reads them
    except (ValueError, UnicodeDecodeError):
        return None
    if not isinstance(fields, dict) or set(fields) != names or fields["v"] != 1:
        return None
    if isinstance(fields["v"], bool) or not _count(fields["seq"], UINT64):
        return None
    t, p = fields["t"], fields["p"]
    # builtin_interfaces/Time: int32 seconds, so a finite time within +-2^31 s
    if not _number(t) or not math.isfinite(t) or abs(t) >= INT32 - 1:
        return None
    if not isinstance(p, list) or len(p) != 2 or not all(map(_number, p)):
        return None
    return fields


def loc_cdr(payload: bytes) -> Optional[bytes]:
    """A JSON `loc` (good or bad) as CDR of a Localisation of its numbers, or None."""
    fields = _fields(payload, LOC_FIELDS)
    if fields is None or not _number(fields["heading"]):
        return None
    (x, y), heading = fields["p"], fields["heading"]
    return cdr.encode_localisation(fields["seq"], fields["t"], x, y, heading)


def peer_cdr(payload: bytes) -> Optional[bytes]:
    """A JSON `peer` (good or bad) as CDR of a PeerState of its numbers, or None."""
    fields = _fields(payload, PEER_FIELDS)
    if fields is None or not _count(fields["id"], UINT32):
        return None
    x, y = fields["p"]
    return cdr.encode_peer_state(fields["id"], fields["seq"], fields["t"], x, y)


def peer_json(payload: bytes) -> bytes:
    """The agent's PeerState as the JSON `peer` of its numbers; what is no PeerState (or
    holds what no JSON `peer` may) is handed on as it came, which the kit cannot decode
    and names."""
    try:
        return encode_peer(*cdr.decode_peer_state(payload))
    except (DecodeError, EncodeError):
        return payload
