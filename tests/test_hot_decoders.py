"""The hot decoders (runtime/messages.py) against the models they stand for.

`decode_sense`, `decode_tick`, `decode_cmd` and peer mode's `decode_loc` and `decode_peer`
(runtime/peer_messages.py) decode with msgspec first and fall back on
the pydantic model's validator for what msgspec refuses. So the models stay the judge only
if msgspec never takes what a model refuses, and takes every number as the model reads it,
bit for bit (a lockstep run is compared bit for bit). These tests hold msgspec's decoder on
its own side by side with the model's validator, on hand-picked spellings and on mutations
of valid messages, and check what the decoders return in either case.
"""

from __future__ import annotations

import json
import random
import struct

import msgspec
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from swarm.runtime import messages as m
from swarm.runtime import peer_messages as pm
from tiers import examples

KINDS = {
    "sense": (m.DecodedSense, m.Sense, m.decode_sense),
    "tick": (m.DecodedTick, m.Tick, m.decode_tick),
    "cmd": (m.DecodedCmd, m.Cmd, m.decode_cmd),
    "loc": (pm.DecodedLoc, pm.Loc, pm.decode_loc),  # peer mode's two
    "peer": (pm.DecodedPeer, pm.Peer, pm.decode_peer),
}
FAST = {kind: msgspec.json.Decoder(entry[0]).decode for kind, entry in KINDS.items()}
MODEL = {kind: entry[1].__pydantic_validator__.validate_json for kind, entry in KINDS.items()}

SENSE = b'{"v":1,"seq":1,"t":0.5,"rel":{"2":[1.5,-2.25]}}'
EXACTLY = [
    # duplicates (the last one counts, for both), spacing, exponents, escapes, bounds
    b'{"v":1,"seq":1,"seq":2,"t":0.5,"rel":{}}',
    b'{"v":1,"seq":1,"t":0.5,"rel":{"2":[1,2],"2":[3,4]}}',
    b' {"v" : 1 , "seq" :1,"t":0.5,"rel":{ }}\n',
    b'{"v":1,"seq":1,"t":3,"rel":{"2":[1,-0.0]}}',
    b'{"v":1,"seq":-0,"t":-0.0,"rel":{}}',
    b'{"v":1,"seq":1,"t":1e9,"rel":{"1000000":[-1e9,1e9]}}',
    b'{"v":1,"seq":9007199254740992,"t":0.5,"rel":{"2":[1e-400,2E2]}}',
    b'{"\\u0076":1,"seq":1,"t":0.5,"rel":{"\\u0033":[1,2]}}',
    b'{"v":1,"seq":1,"t":0.5,"rel":{},"unseen":[2,2]}',
    b'{"v":1,"seq":1,"t":0.5,"rel":{},"unseen":[' + b",".join([b"5"] * 1024) + b"]}",
    # refused by both
    b'{"v":1,"seq":1,"t":0.5,"rel":{},"unseen":[' + b",".join([b"5"] * 1025) + b"]}",
    b'{"v":1,"seq":9007199254740993,"t":0.5,"rel":{}}',
    b'{"v":1,"seq":99999999999999999999999,"t":0.5,"rel":{}}',
    b'{"v":1,"seq":1E2,"t":0.5,"rel":{}}',
    b'{"v":1,"seq":1.0,"t":0.5,"rel":{}}',
    b'{"v":2,"seq":1,"t":0.5,"rel":{}}',
    b'{"v":1,"seq":1,"t":1e400,"rel":{}}',
    b'{"v":1,"seq":1,"t":1000000000.0000001,"rel":{}}',
    b'{"v":1,"seq":1,"t":0.5,"rel":{"2":[-1.0000000000000002e9,1]}}',
    b'{"v":1,"seq":1,"t":0.5,"rel":{"2":[NaN,2]}}',
    b'{"v":1,"seq":1,"t":0.5,"rel":{"2":[Infinity,2]}}',
    b'{"v":1,"seq":1,"t":0.5,"rel":{"2":[1,2,3]}}',
    b'{"v":1,"seq":1,"t":0.5,"rel":{"2":["1",2]}}',
    b'{"v":1,"seq":1,"t":0.5,"rel":{"2":[01,2]}}',
    b'{"v":1,"seq":1,"t":0.5,"rel":{"2":[+1,2]}}',
    b'{"v":1,"seq":1,"t":0.5,"rel":{"2":[1.,2]}}',
    b'{"v":1,"seq":1,"t":.5,"rel":{}}',
    b'{"v":1,"seq":1,"t":0.5,"rel":{"2":[1,2]},}',
    b'{"v":1,"seq":1,"t":0.5,"rel":{"2":[1,2]}}}',
    b'{"v":1,"seq":1,"t":0.5,"rel":{"2":[1,2]}',
    b'{"v":1,"seq":1,"t":0.5,"rel":{}}\x00',
    b'{"v":1,"seq":1,"t":0.5,"rel":{"2":[1,2]}}\xff',
    b'{"v":1,"seq":1,"t":0.5,"rel":{"\xff":[1,2]}}',
    b'\xef\xbb\xbf{"v":1,"seq":1,"t":0.5,"rel":{}}',
    '{"v":1,"seq":1,"t":0.5,"rel":{}}'.encode("utf-16"),
    b'{"v":1,"seq":1,"t":0.5,"rel":{},"x":1}',
    b'{"v":1,"seq":1,"t":0.5}',
    b'{"v":1,"seq":1,"t":0.5,"rel":[]}',
    b'{"v":1,"seq":1,"t":0.5,"rel":{},"unseen":null}',
    b'{"v":1,"seq":1,"t":0.5,"rel":{},"unseen":[true]}',
    b'{"v":1,"seq":1,"t":0.5,"rel":{},"unseen":[0]}',
    b'{"v":1,"seq":1,"t":0.5,"rel":{},"unseen":[1000001]}',
    b'{"v":1,"seq":1,"t":0.5,"rel":{},"unseen":[3.0]}',
    b"[1,1,0.5,{}]",
    b"",
    b"null",
] + [
    b'{"v":1,"seq":1,"t":0.5,"rel":{"%s":[1,2]}}' % key.encode()
    for key in ("3", "03", "+3", " 3", "3 ", "3.0", "3_0", "1e1", "0", "-1", "0x3", "1000001")
]


def outcome(decode, payload):
    """What a decoder makes of `payload`: its fields (repr: -0.0 is not 0.0, 1 not 1.0),
    or None for a refusal."""
    try:
        value = decode(payload)
    except (msgspec.DecodeError, m.DecodeError, ValueError, TypeError):
        return None
    fields = (
        value.__struct_fields__ if isinstance(value, msgspec.Struct) else type(value).model_fields
    )
    return repr({name: getattr(value, name) for name in fields})


def assert_alike(kind: str, payload) -> None:
    fast, model = outcome(FAST[kind], payload), outcome(MODEL[kind], payload)
    # msgspec may refuse more than the model (then the model decides), never less
    assert fast is None or fast == model, (kind, payload[:200], fast, model)
    assert outcome(KINDS[kind][2], payload) == model, (kind, payload[:200])


@pytest.mark.parametrize("payload", EXACTLY, ids=range(len(EXACTLY)))
def test_a_spelled_out_sense_decodes_as_the_model_reads_it(payload):
    assert_alike("sense", payload)


@pytest.mark.parametrize(
    "kind,payload",
    [
        ("tick", b'{"v":1,"tick":1,"t":0.5}'),
        ("tick", b'{"v":1,"tick":1,"t":0.5,"tick":3}'),
        ("tick", b'{"tick":1,"t":0.5}'),
        ("tick", b'{"v":1,"tick":1,"t":null}'),
        ("tick", b'{"v":1,"tick":-1,"t":0.5}'),
        ("cmd", b'{"v":1,"seq":1,"t":0.5,"u":[1,2],"sense_seq":null}'),
        ("cmd", b'{"v":1,"seq":1,"t":0.5,"u":[1e9,-1e9],"sense_seq":0}'),
        ("cmd", b'{"v":1,"seq":1,"t":0.5,"u":[1,2]}'),
        ("cmd", b'{"v":1,"seq":1,"t":0.5,"u":[1,2],"sense_seq":1.5}'),
        ("cmd", b'{"v":1,"seq":1,"t":0.5,"u":[1,2],"sense_seq":-1}'),
        ("cmd", b'{"v":1,"seq":1,"t":0.5,"u":[1],"sense_seq":2}'),
        ("cmd", b'{"v":1,"seq":1,"t":0.5,"u":[1,2e9],"sense_seq":2}'),
        ("loc", b'{"v":1,"seq":1,"t":0.5,"p":[1,2],"heading":-3}'),
        ("loc", b'{"v":1,"seq":1,"t":0.5,"p":[1,2],"heading":1e10}'),
        ("loc", b'{"v":1,"seq":1,"t":0.5,"p":[1,2]}'),
        ("peer", b'{"v":1,"id":4,"seq":1,"t":0.5,"p":[1,2]}'),
        ("peer", b'{"v":1,"id":0,"seq":1,"t":0.5,"p":[1,2]}'),
        ("peer", b'{"v":1,"id":4.0,"seq":1,"t":0.5,"p":[1,2]}'),
        ("peer", b'{"v":1,"id":"4","seq":1,"t":0.5,"p":[1,2]}'),
        ("peer", b'{"v":1,"id":1000001,"seq":1,"t":0.5,"p":[1,2]}'),
    ],
)
def test_a_spelled_out_tick_command_or_peer_message_decodes_as_the_model_reads_it(kind, payload):
    assert_alike(kind, payload)


def test_what_only_the_model_takes_decodes_as_the_model_reads_it():
    # pydantic's Literal[1] takes 1.0 and true (they equal 1); msgspec does not, so the
    # model decides, and the message decodes as before, with the Struct of its fields
    for spelling in (b"1.0", b"true"):
        payload = SENSE.replace(b'"v":1', b'"v":' + spelling)
        assert FAST["sense"](SENSE) and outcome(FAST["sense"], payload) is None
        decoded = m.decode_sense(payload)
        assert type(decoded) is m.DecodedSense and decoded == m.decode_sense(SENSE)


def test_a_refusal_gives_the_models_one_line_reason():
    for payload in (b'{"v":1,"seq":1,"t":0.5,"rel":{"03":[1,2]}}', b"{", b'{"v":1}'):
        with pytest.raises(m.DecodeError) as fast:
            m.decode_sense(payload)
        with pytest.raises(m.DecodeError) as reference:
            m._decoder(m.Sense)(payload)
        assert str(fast.value) == str(reference.value) and "\n" not in str(fast.value)
    with pytest.raises(m.DecodeError, match="longer than"):
        m.decode_tick(b" " * (m.MAX_MESSAGE_BYTES + 1))
    with pytest.raises(m.DecodeError):  # not bytes at all
        m.decode_cmd([SENSE])
    for spelled in (bytearray(SENSE), memoryview(SENSE), SENSE.decode()):
        assert m.decode_sense(spelled) == m.decode_sense(SENSE)


def test_every_double_of_the_range_decodes_to_its_own_bits():
    rng = random.Random(20261225)
    numbers = []
    while len(numbers) < examples(20_000) * 5:
        x = struct.unpack("<d", rng.getrandbits(64).to_bytes(8, "little"))[0]
        if abs(x) <= m.MAX_ABS:  # also false for NaN
            numbers.append(x)
        numbers.append(rng.uniform(-m.MAX_ABS, m.MAX_ABS) * rng.choice((1.0, 1e-6, 1e-12)))
    for x, y in zip(numbers[::2], numbers[1::2]):
        # repr as the encoders write them, %.17g as /state does
        payload = b'{"v":1,"seq":1,"t":0.5,"rel":{"2":[%b,%b]}}' % (
            repr(x).encode(),
            b"%.17g" % y,
        )
        got = m.decode_sense(payload).rel[2]
        assert struct.pack("<dd", *got) == struct.pack("<dd", x, y), payload


def _mutations(payload: bytes):
    """A strategy: `payload` with a byte replaced, inserted or cut, or a JSON value of it
    replaced."""
    byte = st.integers(0, 255).map(lambda b: bytes([b]))
    special = st.sampled_from(
        [b"-", b"0", b"1", b"9", b".", b"e", b"E", b"+", b",", b":", b'"', b"[", b"]", b"{", b"}"]
    )
    at = st.integers(0, len(payload) - 1)
    replace = st.tuples(at, byte | special).map(
        lambda c: payload[: c[0]] + c[1] + payload[c[0] + 1 :]
    )
    insert = st.tuples(at, byte | special).map(lambda c: payload[: c[0]] + c[1] + payload[c[0] :])
    cut = st.tuples(at, st.integers(1, 4)).map(lambda c: payload[: c[0]] + payload[c[0] + c[1] :])
    return replace | insert | cut


json_value = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(2**70), 2**70)
    | st.floats(allow_nan=False, allow_infinity=False)
    | st.sampled_from([0, 1, 2**53, 2**53 + 1, -1, 1e9, -1e9, 1e9 + 1, 0.0, -0.0, 1.0])
    | st.text(max_size=4),
    lambda inner: (
        st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=3), inner, max_size=2)
    ),
    max_leaves=6,
)
VALID = {
    "sense": {
        "v": 1,
        "seq": 3,
        "t": 0.06,
        "rel": {"2": [0.5, -1.25], "7": [3.0, 4.0]},
        "unseen": [9],
    },
    "tick": {"v": 1, "tick": 3, "t": 0.06},
    "cmd": {"v": 1, "seq": 3, "t": 0.06, "u": [0.5, -1.25], "sense_seq": 2},
    "loc": {"v": 1, "seq": 3, "t": 0.06, "p": [0.5, -1.25], "heading": 0.75},
    "peer": {"v": 1, "id": 4, "seq": 3, "t": 0.06, "p": [0.5, -1.25]},
}
SETTINGS = settings(
    max_examples=examples(600), deadline=None, suppress_health_check=[HealthCheck.too_slow]
)


def _with_value(kind):
    def replaced(change):
        path, value = change
        message = json.loads(json.dumps(VALID[kind]))
        where, key = message, path[-1]
        for step in path[:-1]:
            where = where[step]
        if value is _DROP:
            where.pop(key, None)
        else:
            where[key] = value
        return json.dumps(message).encode()

    paths = [(name,) for name in VALID[kind]] + [("extra",)]
    if kind == "sense":
        paths += [("rel", "2"), ("rel", "02"), ("rel", "1000001"), ("rel", "0")]
    return st.tuples(st.sampled_from(paths), json_value | st.just(_DROP)).map(replaced)


_DROP = object()


@pytest.mark.parametrize("kind", sorted(KINDS))
@SETTINGS
@given(data=st.data())
def test_a_mutated_message_decodes_as_the_model_reads_it(kind, data):
    valid = json.dumps(VALID[kind], separators=(",", ":")).encode()
    payload = data.draw(_mutations(valid) | _with_value(kind))
    assert_alike(kind, payload)


@pytest.mark.parametrize("kind", sorted(KINDS))
@SETTINGS
@given(raw=st.binary(max_size=80) | st.text(max_size=40))
def test_any_bytes_decode_as_the_model_reads_them(kind, raw):
    assert_alike(kind, raw)
