"""CDR, by hand, for the message types of the ROS 2 face (docs/ros2.md).

ROS 2 payloads are OMG CDR (XCDR1, what Fast-CDR writes for rmw_zenoh): a 4-byte
encapsulation header (`00 01 00 00`: little endian), then each field at an offset
aligned to its own size, counted from the end of the header. Strings are a uint32
length counting a trailing NUL, then the bytes and the NUL; a sequence is a uint32
count, then its elements. A generic serializer walks the type at every message; these
functions are `struct` formats made once per shape, so the bridge's hot path (one
`Neighbors` per agent per tick) stays as fast as its JSON (`swarm bench`, key
`ros2_codec_us`). tests/test_ros2_cdr.py checks every byte against `rosbags`, both ways.

Decoders raise `DecodeError` for anything they cannot read (too short, another
encapsulation, counts beyond the payload, non-finite numbers where the protocol wants
finite ones); a process never dies of someone else's message. Big-endian payloads
(`00 00`) are read too; we only write little endian, as rmw_zenoh does on x86 and ARM.
"""

from __future__ import annotations

import math
import struct
from typing import Optional, Sequence

from swarm.runtime.messages import MAX_ABS, DecodeError

HEADER_LE = b"\x00\x01\x00\x00"
HEADER_BE = b"\x00\x00\x00\x00"
NS = 1_000_000_000


def _pad(offset: int, align: int) -> int:
    return (-offset) % align


def time_of(t: float) -> tuple[int, int]:
    """Seconds -> builtin_interfaces/Time (sec, nanosec), rounded to the nanosecond."""
    return divmod(round(t * NS), NS)


def seconds_of(sec: int, nanosec: int) -> float:
    return sec + nanosec / NS


def _endian(payload) -> str:
    if len(payload) < 4:
        raise DecodeError("cdr: shorter than its 4-byte header")
    head = bytes(payload[:2])
    if head == b"\x00\x01":
        return "<"
    if head == b"\x00\x00":
        return ">"
    raise DecodeError(f"cdr: encapsulation {head.hex()} is not plain CDR (0000 or 0001)")


# ---- geometry_msgs/msg/Twist ----------------------------------------------------------------

_TWIST = struct.Struct("<6d")
_TWIST_BE = struct.Struct(">6d")


def encode_twist(ux: float, uy: float, wz: float = 0.0) -> bytes:
    """A body-frame command: linear (ux, uy, 0), angular (0, 0, wz)."""
    return HEADER_LE + _TWIST.pack(ux, uy, 0.0, 0.0, 0.0, wz)


def decode_twist(payload) -> tuple[float, float, float, float, float, float]:
    """(linear x, y, z, angular x, y, z), or DecodeError."""
    if payload[:2] == b"\x00\x01" and len(payload) >= 52:  # everyone's: little endian
        return _TWIST.unpack_from(payload, 4)
    fmt = _TWIST if _endian(payload) == "<" else _TWIST_BE
    if len(payload) < 4 + fmt.size:
        raise DecodeError(f"twist: {len(payload)} bytes, needs {4 + fmt.size}")
    return fmt.unpack_from(payload, 4)


# ---- rosgraph_msgs/msg/Clock ----------------------------------------------------------------

_CLOCK = struct.Struct("<iI")


def encode_clock(t: float) -> bytes:
    return HEADER_LE + _CLOCK.pack(*time_of(t))


def decode_clock(payload) -> tuple[int, int]:
    """(sec, nanosec), or DecodeError."""
    fmt = struct.Struct(_endian(payload) + "iI")
    if len(payload) < 12:
        raise DecodeError(f"clock: {len(payload)} bytes, needs 12")
    sec, nanosec = fmt.unpack_from(payload, 4)
    if sec < 0 or nanosec >= NS:
        raise DecodeError(f"clock: time {sec} s {nanosec} ns is not a plant time")
    return sec, nanosec


# ---- std_msgs/Header (inside the others) ------------------------------------------------------


def _header_format(frame_id: bytes) -> tuple[str, int]:
    """The struct format of a Header (from the start of the body) and its length."""
    n = len(frame_id) + 1
    return f"iII{n}s", 12 + n


# ---- swarm_interfaces/msg/Neighbors -----------------------------------------------------------


class NeighborsEncoder:
    """One agent's measurements: `encode(seq, t, rel, unseen=())` with `rel` a mapping
    neighbour id -> (dx, dy) in the agent's frame. The struct format of each shape (how
    many neighbours seen, how many unseen) is made once."""

    def __init__(self, agent: int):
        self.agent = agent
        self.frame_id = f"agent_{agent}".encode()
        self._formats: dict[tuple[int, int], struct.Struct] = {}

    def _format(self, n: int, k: int) -> struct.Struct:
        fmt = self._formats.get((n, k))
        if fmt is None:
            head, offset = _header_format(self.frame_id)
            pad = _pad(offset, 8)
            offset += pad + 8 + 4 + 4 * n + 4
            parts = ["<", head, f"{pad}x" if pad else "", "Q", f"I{n}I", "I"]
            if n:
                pad = _pad(offset, 8)
                parts += [f"{pad}x" if pad else "", f"{3 * n}d"]
            parts.append(f"I{k}I")  # after uint32s or doubles: always 4-aligned
            fmt = self._formats[(n, k)] = struct.Struct("".join(parts))
        return fmt

    def encode(self, seq: int, t: float, rel, unseen: Sequence[int] = ()) -> bytes:
        sec, nanosec = time_of(t)
        points = []
        for dx, dy in rel.values():
            points += (dx, dy, 0.0)
        n = len(rel)
        return HEADER_LE + self._format(n, len(unseen)).pack(
            sec,
            nanosec,
            len(self.frame_id) + 1,
            self.frame_id,
            seq,
            n,
            *rel,
            n,
            *points,
            len(unseen),
            *unseen,
        )

    def encode_flat(self, seq: int, t: float, ids: Sequence[int], flat: Sequence[float]) -> bytes:
        """The same bytes as `encode(seq, t, dict(zip(ids, pairs of flat)))`, all seen,
        from the bridge's numbers as they are (`flat = [dx_1, dy_1, dx_2, ...]`): the
        bridge's hot path, without a mapping made for each message."""
        sec, nanosec = time_of(t)
        n = len(ids)
        points = [0.0] * (3 * n)
        points[0::3] = flat[0::2]
        points[1::3] = flat[1::2]
        return HEADER_LE + self._format(n, 0).pack(
            sec, nanosec, len(self.frame_id) + 1, self.frame_id, seq, n, *ids, n, *points, 0
        )


def encode_neighbors(agent: int, seq: int, t: float, rel, unseen: Sequence[int] = ()) -> bytes:
    """One measurement (the general path; the bridge keeps one encoder per agent)."""
    return NeighborsEncoder(agent).encode(seq, t, rel, tuple(unseen))


class Neighbors(tuple):
    """A decoded measurement: (sec, nanosec, frame_id, seq, rel {id: (dx, dy)}, unseen)."""

    __slots__ = ()

    @property
    def t(self) -> float:
        return seconds_of(self[0], self[1])

    @property
    def frame_id(self) -> str:
        return self[2]

    @property
    def seq(self) -> int:
        return self[3]

    @property
    def rel(self) -> dict[int, tuple[float, float]]:
        return self[4]

    @property
    def unseen(self) -> tuple[int, ...]:
        return self[5]


class _Reader:
    __slots__ = ("data", "pos", "e", "what")

    def __init__(self, payload, what: str):
        self.e = _endian(payload)
        self.data = memoryview(payload)[4:]
        self.pos = 0
        self.what = what

    def take(self, fmt: str, align: int):
        self.pos += _pad(self.pos, align)
        size = struct.calcsize(self.e + fmt)
        if self.pos + size > len(self.data):
            raise DecodeError(f"{self.what}: truncated at byte {self.pos + 4}")
        values = struct.unpack_from(self.e + fmt, self.data, self.pos)
        self.pos += size
        return values

    def count(self, per_item: int) -> int:
        (n,) = self.take("I", 4)
        if n * per_item > len(self.data) - self.pos:
            raise DecodeError(f"{self.what}: a count of {n} runs past the payload's end")
        return n

    def string(self) -> str:
        n = self.count(1)
        if n == 0:
            raise DecodeError(f"{self.what}: a string without its terminating NUL")
        (raw,) = self.take(f"{n}s", 1)
        if raw[-1:] != b"\x00":
            raise DecodeError(f"{self.what}: a string without its terminating NUL")
        try:
            return raw[:-1].decode()
        except UnicodeDecodeError:
            raise DecodeError(f"{self.what}: a string that is not UTF-8") from None


_HEAD3 = struct.Struct("<iII")  # stamp sec, nanosec, then frame_id's length
_SEQ_N = struct.Struct("<QI")
_U32 = struct.Struct("<I")
_COUNTED: dict[str, struct.Struct] = {}


def _counted(code: str, n: int) -> struct.Struct:
    fmt = _COUNTED.get(code + str(n))
    if fmt is None:
        fmt = struct.Struct(f"<{n}{code}")
        if n <= 64:  # the shapes a formation has; a stranger's count is not kept
            _COUNTED[code + str(n)] = fmt
    return fmt


# Little-endian Neighbors of a shape seen before, by (payload size, frame_id's length
# bytes): one struct for the whole payload, and the counts it must hold (n, k). Every
# measurement an agent gets has its one shape; a stranger's shapes are not kept past
# `_SHAPES_MAX`.
_SHAPES: dict[tuple[int, bytes], tuple[struct.Struct, int, int]] = {}
_SHAPES_MAX = 256


def _whole_format(slen: int, n: int, k: int) -> str:
    """The struct format of a little-endian Neighbors from byte 4, as `decode_neighbors`
    reads it (alignment counts from byte 4)."""
    parts, at = ["<iII", f"{slen}s"], 16 + slen
    pad = (4 - at) % 8
    parts += [f"{pad}x", "QI", f"{n}I", "I"]
    at += pad + 12 + 4 * n + 4
    if n:
        pad = (4 - at) % 8
        parts += [f"{pad}x", f"{3 * n}d"]
        at += pad + 24 * n
    parts += ["I", f"{k}I"]
    return "".join(parts)


def _known_shape(payload, size: int):
    """The Neighbors of `payload` through its shape's one struct, or None (not a shape
    seen before, or counts that are not the shape's: the step-by-step path decides)."""
    shape = _SHAPES.get((size, bytes(payload[12:16])))
    if shape is None:
        return None
    whole, n, k = shape
    values = whole.unpack_from(payload, 4)
    if values[5] != n or values[6 + n] != n or values[7 + 4 * n] != k or values[3][-1:] != b"\0":
        return None
    try:
        frame_id = values[3][:-1].decode()
    except UnicodeDecodeError:
        return None
    sec, nanosec = values[0], values[1]
    if sec < 0 or nanosec >= NS:
        return None
    rel = {}
    at = 7 + n
    for agent in values[6 : 6 + n]:
        dx, dy = values[at], values[at + 1]
        if not (-MAX_ABS <= dx <= MAX_ABS and -MAX_ABS <= dy <= MAX_ABS):
            return None
        rel[agent] = (dx, dy)
        at += 3
    return Neighbors((sec, nanosec, frame_id, values[4], rel, values[8 + 4 * n :]))


def decode_neighbors(payload) -> Neighbors:
    """bytes -> Neighbors, or DecodeError (also for a non-finite or out-of-range rel).

    Little-endian payloads (everyone's) take a path of precompiled structs: the general
    reader below costs three times as much, on the bridge's and every agent's hot path;
    and a shape seen before takes one struct for the whole payload (`_known_shape`)."""
    if payload[:2] != HEADER_LE[:2] or len(payload) < 16:
        return _decode_neighbors(payload)
    size = len(payload)
    known = _known_shape(payload, size)
    if known is not None:
        return known
    try:
        sec, nanosec, slen = _HEAD3.unpack_from(payload, 4)
        at = 16 + slen  # offsets from the payload's start; alignment counts from byte 4
        if slen == 0 or at > size or payload[at - 1] != 0:
            raise DecodeError("neighbors: a string without its terminating NUL")
        frame_id = payload[16 : at - 1].decode()
        at += (4 - at) % 8
        seq, n = _SEQ_N.unpack_from(payload, at)
        at += 12
        if 4 * n > size - at:
            raise DecodeError(f"neighbors: a count of {n} runs past the payload's end")
        ids = _counted("I", n).unpack_from(payload, at)
        at += 4 * n
        (m,) = _U32.unpack_from(payload, at)
        at += 4
        if m != n:
            raise DecodeError(f"neighbors: {n} ids but {m} positions")
        coords = ()
        if m:
            at += (4 - at) % 8
            if 24 * m > size - at:
                raise DecodeError(f"neighbors: a count of {m} runs past the payload's end")
            coords = _counted("d", 3 * m).unpack_from(payload, at)
            at += 24 * m
        (k,) = _U32.unpack_from(payload, at)
        at += 4
        if 4 * k > size - at:
            raise DecodeError(f"neighbors: a count of {k} runs past the payload's end")
        unseen = _counted("I", k).unpack_from(payload, at) if k else ()
    except struct.error:
        raise DecodeError(f"neighbors: truncated ({size} bytes)") from None
    except UnicodeDecodeError:
        raise DecodeError("neighbors: a string that is not UTF-8") from None
    if sec < 0 or nanosec >= NS:
        raise DecodeError(f"neighbors: stamp {sec} s {nanosec} ns is not a plant time")
    rel = {}
    for i, agent in enumerate(ids):
        dx, dy = coords[3 * i], coords[3 * i + 1]
        if not (-MAX_ABS <= dx <= MAX_ABS and -MAX_ABS <= dy <= MAX_ABS):
            raise DecodeError(f"neighbors: rel of {agent} is not finite within +-{MAX_ABS:g}")
        rel[agent] = (dx, dy)
    if at + 4 * k == size and len(_SHAPES) < _SHAPES_MAX:  # all of it read: a shape to keep
        whole = struct.Struct(_whole_format(slen, n, k))
        if whole.size == size - 4:
            _SHAPES[(size, bytes(payload[12:16]))] = (whole, n, k)
    return Neighbors((sec, nanosec, frame_id, seq, rel, unseen))


def _decode_neighbors(payload) -> Neighbors:
    """The general reader: either byte order, one field at a time."""
    r = _Reader(payload, "neighbors")
    sec, nanosec = r.take("iI", 4)
    if sec < 0 or nanosec >= NS:
        raise DecodeError(f"neighbors: stamp {sec} s {nanosec} ns is not a plant time")
    frame_id = r.string()
    (seq,) = r.take("Q", 8)
    n = r.count(4)
    ids = r.take(f"{n}I", 4)
    m = r.count(24)
    if m != n:
        raise DecodeError(f"neighbors: {n} ids but {m} positions")
    coords = r.take(f"{3 * m}d", 8) if m else ()
    k = r.count(4)
    unseen = r.take(f"{k}I", 4)
    rel = {}
    for i, agent in enumerate(ids):
        dx, dy = coords[3 * i], coords[3 * i + 1]
        if not (-MAX_ABS <= dx <= MAX_ABS and -MAX_ABS <= dy <= MAX_ABS):
            raise DecodeError(f"neighbors: rel of {agent} is not finite within +-{MAX_ABS:g}")
        rel[agent] = (dx, dy)
    return Neighbors((sec, nanosec, frame_id, seq, rel, tuple(unseen)))


# ---- geometry_msgs/msg/PoseArray --------------------------------------------------------------

_FRAME_MAP = b"map"


class PoseArrayEncoder:
    """`/state` as a PoseArray in the `map` frame: one pose per agent, in the order of
    `ids` (the `/state` record's order, sorted ids), orientation the identity; a
    coordinate that is not finite stays NaN (CDR carries it; rviz2 skips such a pose)."""

    def __init__(self, ids: Sequence[int]):
        self.ids = tuple(ids)
        head, offset = _header_format(_FRAME_MAP)
        offset += 4  # the count of poses
        pad = _pad(offset, 8)
        self._fmt = struct.Struct(
            "<" + head + "I" + (f"{pad}x" if pad else "") + "7d" * len(self.ids)
        )

    def encode(self, t: float, flat: Sequence[Optional[float]]) -> bytes:
        sec, nanosec = time_of(t)
        values = []
        for i in range(len(self.ids)):
            x, y = flat[2 * i], flat[2 * i + 1]
            values += (
                math.nan if x is None else x,
                math.nan if y is None else y,
                0.0,
                0.0,
                0.0,
                0.0,
                1.0,
            )
        return HEADER_LE + self._fmt.pack(
            sec, nanosec, len(_FRAME_MAP) + 1, _FRAME_MAP, len(self.ids), *values
        )


def decode_pose_array(payload) -> tuple[float, str, list[tuple[float, float]]]:
    """(t, frame_id, [(x, y), ...]), or DecodeError."""
    r = _Reader(payload, "pose_array")
    sec, nanosec = r.take("iI", 4)
    frame_id = r.string()
    n = r.count(56)
    values = r.take(f"{7 * n}d", 8) if n else ()
    return (
        seconds_of(sec, nanosec),
        frame_id,
        [(values[7 * i], values[7 * i + 1]) for i in range(n)],
    )


# ---- peer mode: swarm_interfaces/msg/PeerState and Localisation --------------------------------
# Both are a Header in the `map` frame, then fixed fields: one struct each (offsets from the
# body's start: the frame_id "map" ends at 16, so the uint64 after it needs no padding, and
# PeerState's uint32 id is padded to 24).

_PEER_STATE = struct.Struct("<iII4sI4xQ3d")
_LOCALISATION = struct.Struct("<iII4sQ3dd")
_MAP = _FRAME_MAP + b"\x00"


def encode_peer_state(agent: int, seq: int, t: float, x: float, y: float) -> bytes:
    sec, nanosec = time_of(t)
    return HEADER_LE + _PEER_STATE.pack(sec, nanosec, 4, _MAP, agent, seq, x, y, 0.0)


def encode_localisation(seq: int, t: float, x: float, y: float, heading: float) -> bytes:
    sec, nanosec = time_of(t)
    return HEADER_LE + _LOCALISATION.pack(sec, nanosec, 4, _MAP, seq, x, y, 0.0, heading)


def _stamp_and_frame(r: _Reader, what: str) -> tuple[float, str]:
    sec, nanosec = r.take("iI", 4)
    if sec < 0 or nanosec >= NS:
        raise DecodeError(f"{what}: stamp {sec} s {nanosec} ns is not a plant time")
    return seconds_of(sec, nanosec), r.string()


def _finite_in_range(what: str, *values: float) -> None:
    if not all(-MAX_ABS <= v <= MAX_ABS for v in values):  # also false for NaN
        raise DecodeError(f"{what}: a number that is not finite within +-{MAX_ABS:g}")


def decode_peer_state(payload) -> tuple[int, int, float, float, float]:
    """(id, seq, t, x, y) of a PeerState (either byte order, any frame_id), or DecodeError."""
    r = _Reader(payload, "peer_state")
    t, _frame = _stamp_and_frame(r, "peer_state")
    (agent,) = r.take("I", 4)
    (seq,) = r.take("Q", 8)
    x, y, _z = r.take("3d", 8)
    _finite_in_range("peer_state", x, y)
    return agent, seq, t, x, y


def decode_localisation(payload) -> tuple[int, float, float, float, float]:
    """(seq, t, x, y, heading) of a Localisation, or DecodeError."""
    r = _Reader(payload, "localisation")
    t, _frame = _stamp_and_frame(r, "localisation")
    (seq,) = r.take("Q", 8)
    x, y, _z, heading = r.take("4d", 8)
    _finite_in_range("localisation", x, y, heading)
    return seq, t, x, y, heading
