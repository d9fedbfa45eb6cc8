"""Property tests for the wire codec (runtime/messages.py).

Whatever bytes arrive, a decoder returns a valid message or raises DecodeError
with a one-line reason; a decoded message only holds finite, in-range numbers;
and what the encoders write decodes back to exactly the same numbers.
"""

from __future__ import annotations

import json
import math

import msgspec
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from swarm.runtime import messages as m
from tiers import examples

DECODERS = [m.decode_sense, m.decode_cmd, m.decode_status, m.decode_tick, m.decode_state]
# 150 examples in CI, not the profile's 300: four decoders x three generators; the suite's budget
FAST = settings(
    max_examples=examples(150), deadline=None, suppress_health_check=[HealthCheck.too_slow]
)

json_value = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(2**80), 2**80)
    | st.floats(allow_nan=False, allow_infinity=False)
    | st.text(max_size=6),
    lambda inner: (
        st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=4), inner, max_size=3)
    ),
    max_leaves=10,
)
finite = st.floats(-m.MAX_ABS, m.MAX_ABS, allow_nan=False)
times = st.floats(0, m.MAX_TIME)
counts = st.integers(0, m.MAX_COUNT)


def fields_of(decoded) -> list[float]:
    numbers = []

    def walk(value):
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            numbers.append(float(value))
        elif isinstance(value, dict):
            for k, v in value.items():
                walk(k)
                walk(v)
        elif isinstance(value, (list, tuple)):
            for v in value:
                walk(v)

    # the hot messages decode to msgspec Structs, status and state to their models
    if isinstance(decoded, msgspec.Struct):
        walk(msgspec.structs.asdict(decoded))
    else:
        walk(decoded.model_dump())
    return numbers


def decode_or_refuse(decoder, payload):
    try:
        decoded = decoder(payload)
    except m.DecodeError as error:
        assert "\n" not in str(error) and str(error)
        return None
    assert all(math.isfinite(x) for x in fields_of(decoded))
    return decoded


@FAST
@given(payload=st.binary(max_size=200))
@pytest.mark.parametrize("decoder", DECODERS, ids=lambda d: d.__name__)
def test_random_bytes_decode_or_raise_a_one_line_decode_error(decoder, payload):
    decode_or_refuse(decoder, payload)


# Documents shaped like real messages, with any field replaced by anything.
def near(template: dict):
    return st.builds(
        lambda changes, drop: {k: v for k, v in {**template, **changes}.items() if k not in drop},
        st.dictionaries(st.sampled_from(list(template) + ["extra"]), json_value, max_size=3),
        st.sets(st.sampled_from(list(template)), max_size=2),
    )


TEMPLATES = {
    m.decode_sense: {"v": 1, "seq": 3, "t": 0.5, "rel": {"1": [0.1, 0.2]}},
    m.decode_cmd: {"v": 1, "seq": 3, "t": 0.5, "u": [0.1, -0.2], "sense_seq": 2},
    m.decode_tick: {"v": 1, "tick": 3, "t": 0.5},
}


@pytest.mark.slow
@FAST
@given(data=st.data())
@pytest.mark.parametrize("decoder", list(TEMPLATES), ids=lambda d: d.__name__)
def test_documents_with_any_field_changed_decode_or_raise(decoder, data):
    document = data.draw(near(TEMPLATES[decoder]))
    decoded = decode_or_refuse(decoder, json.dumps(document).encode())
    if decoded is not None:
        assert decoded.v == 1


@pytest.mark.parametrize(
    "payload",
    [
        b'{"v":1,"seq":1,"t":0.1,"rel":{"2":[NaN,0.0]}}',
        b'{"v":1,"seq":1,"t":0.1,"rel":{"2":[Infinity,0.0]}}',
        b'{"v":1,"seq":1,"t":0.1,"rel":{"2":[1e300,0.0]}}',
        b'{"v":1,"seq":1,"t":0.1,"rel":{"0":[0.0,0.0]}}',
        b'{"v":2,"seq":1,"t":0.1,"rel":{"2":[0.0,0.0]}}',
        b'{"v":1,"seq":-1,"t":0.1,"rel":{}}',
        b'{"v":1,"seq":1,"t":0.1,"rel":{"2":[0.0]}}',
        b'{"v":1,"seq":1,"t":0.1,"rel":{"2":[0.0,0.0]},"x":1}',
        b"[" * 100_000,
        b"\xff\xfe\x00",
    ],
)
def test_known_bad_senses_are_refused(payload):
    with pytest.raises(m.DecodeError):
        m.decode_sense(payload)


@FAST
@given(
    seq=counts,
    t=times,
    rel=st.dictionaries(st.integers(1, 1000), st.tuples(finite, finite), max_size=4),
)
def test_an_encoded_sense_decodes_to_exactly_the_same_numbers(seq, t, rel):
    decoded = m.decode_sense(m.encode_sense(seq, t, rel))
    assert (decoded.seq, decoded.t) == (seq, t)
    assert {k: tuple(v) for k, v in decoded.rel.items()} == rel


@FAST
@given(seq=counts, t=times, ux=finite, uy=finite, sense_seq=st.none() | counts)
def test_an_encoded_cmd_decodes_to_exactly_the_same_numbers(seq, t, ux, uy, sense_seq):
    decoded = m.decode_cmd(m.encode_cmd(seq, t, ux, uy, sense_seq))
    assert (decoded.seq, decoded.t, tuple(decoded.u), decoded.sense_seq) == (
        seq,
        t,
        (ux, uy),
        sense_seq,
    )


@FAST
@given(bad=st.sampled_from([math.nan, math.inf, -math.inf, 2 * m.MAX_ABS]), which=st.integers(0, 1))
def test_the_encoders_refuse_non_finite_or_huge_numbers(bad, which):
    u = [0.0, 0.0]
    u[which] = bad
    with pytest.raises(m.EncodeError):
        m.encode_cmd(1, 0.1, u[0], u[1], None)
    with pytest.raises(m.EncodeError):
        m.encode_sense(1, 0.1, {2: tuple(u)})
