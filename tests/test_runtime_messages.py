"""Wire messages: exact round trips, and every kind of bad input refused with DecodeError."""

from __future__ import annotations

import json
import math

import msgspec
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from swarm.runtime.messages import (
    MAX_ABS,
    DecodeError,
    EncodeError,
    SenseBatchEncoder,
    SenseEncoder,
    State,
    StateEncoder,
    Status,
    decode_cmd,
    decode_sense,
    decode_state,
    decode_status,
    decode_tick,
    encode_cmd,
    encode_sense,
    encode_status,
    encode_tick,
)
from tiers import examples

finite = st.floats(min_value=-MAX_ABS, max_value=MAX_ABS, allow_nan=False, allow_infinity=False)
times = st.floats(min_value=0.0, max_value=1e6, allow_nan=False)
counts = st.integers(min_value=0, max_value=2**53)


@settings(max_examples=examples(200), deadline=None)
@given(seq=counts, t=times, ux=finite, uy=finite, sense_seq=st.one_of(st.none(), counts))
def test_a_cmd_decodes_to_exactly_the_numbers_encoded(seq, t, ux, uy, sense_seq):
    cmd = decode_cmd(encode_cmd(seq, t, ux, uy, sense_seq))
    assert (cmd.seq, cmd.t, cmd.u, cmd.sense_seq) == (seq, t, (ux, uy), sense_seq)


@settings(max_examples=examples(200), deadline=None)
@given(
    seq=counts,
    t=st.one_of(times, st.integers(0, 10**6)),
    ux=st.one_of(finite, st.integers(-(10**9), 10**9), st.booleans()),
    uy=finite,
    sense_seq=st.one_of(st.none(), counts, st.booleans()),
    numpy=st.booleans(),
)
def test_the_plain_cmd_path_writes_the_bytes_of_the_checked_one(seq, t, ux, uy, sense_seq, numpy):
    # encode_cmd's one-test path for plain floats and ints, against each value checked alone
    from swarm.runtime.messages import _encode_cmd_checked

    if numpy:
        ux = np.float64(ux)
    assert encode_cmd(seq, t, ux, uy, sense_seq) == _encode_cmd_checked(seq, t, ux, uy, sense_seq)


def test_a_cmd_is_encoded_in_the_bytes_of_the_protocol_with_each_float_as_its_repr():
    assert encode_cmd(7, 0.07, 0.1, -2.5e-05, None) == (
        b'{"v":1,"seq":7,"t":0.07,"u":[0.1,-2.5e-05],"sense_seq":null}'
    )
    assert encode_cmd(2**53, 1e9, -1e9, 1 / 3, 0) == (
        b'{"v":1,"seq":9007199254740992,"t":1000000000.0,'
        b'"u":[-1000000000.0,0.3333333333333333],"sense_seq":0}'
    )


@settings(max_examples=examples(200), deadline=None)
@given(
    seq=counts,
    t=times,
    rel=st.dictionaries(st.integers(1, 10_000), st.tuples(finite, finite), max_size=4),
)
def test_a_sense_decodes_to_exactly_the_numbers_encoded_by_both_encoders(seq, t, rel):
    assert decode_sense(encode_sense(seq, t, rel)).rel == rel
    encoder = SenseEncoder(tuple(rel))
    flat = [value for pair in rel.values() for value in pair]
    sense = decode_sense(encoder.encode(seq, t, flat))
    assert (sense.seq, sense.t, sense.rel) == (seq, t, rel)


@settings(max_examples=examples(200), deadline=None)
@given(
    seq=counts,
    t=times,
    rels=st.lists(
        st.dictionaries(st.integers(1, 10_000), st.tuples(finite, finite), max_size=4),
        min_size=1,
        max_size=5,
    ),
)
def test_a_batch_of_senses_has_the_bytes_of_each_agents_own_encoder(seq, t, rels):
    neighbours = {agent: tuple(rel) for agent, rel in enumerate(rels, start=1)}
    flats = [[value for pair in rel.values() for value in pair] for rel in rels]
    batch = SenseBatchEncoder(neighbours).encode(seq, t, [v for flat in flats for v in flat])
    singles = [SenseEncoder(neighbours[a]).encode(seq, t, flats[a - 1]) for a in neighbours]
    assert batch == singles


def test_the_batch_writes_numbers_of_every_decade_as_repr_does_fast_or_not():
    """The batch's fast writer (pydantic-core's, `messages._repr_writer`) is in use here,
    and gives `repr`'s bytes for numbers of every decade a measurement may hold, the
    small ones (below 1e-4, written another way by it) through `%r`."""
    import numpy as np

    from swarm.runtime import messages

    assert messages._REPR_WRITER is not None  # else the hot path formats with %r
    rng = np.random.default_rng(30)
    neighbours = {1: (2, 3), 2: (1,), 3: ()}
    for decade in range(-9, 10):
        for _ in range(200):
            flat = (rng.normal(size=6) * 10.0**decade).tolist()
            flat[rng.integers(6)] = float(rng.choice([0.0, -0.0, 1e-4, 1e9, -1e9, 5e-324]))
            batch = SenseBatchEncoder(neighbours).encode(12, 0.24, flat)
            singles = [
                SenseEncoder(neighbours[1]).encode(12, 0.24, flat[:4]),
                SenseEncoder(neighbours[2]).encode(12, 0.24, flat[4:6]),
                SenseEncoder(()).encode(12, 0.24, []),
            ]
            assert batch == singles, flat
    # and on random doubles of the range, the writer itself
    bits = rng.integers(0, 2**63, 200_000, dtype=np.int64).view(np.float64)
    bits = bits[np.isfinite(bits) & (np.abs(bits) >= 1e-4) & (np.abs(bits) <= 1e9)].tolist()
    assert messages._REPR_WRITER(bits) == ("[" + ",".join(map(repr, bits)) + "]").encode()


def test_a_tick_and_a_status_round_trip():
    assert msgspec.structs.asdict(decode_tick(encode_tick(7, 0.14))) == {
        "v": 1,
        "tick": 7,
        "t": 0.14,
    }
    status = Status(
        v=1,
        id=3,
        t=2.0,
        mode="wall",
        ticks=100,
        overruns=1,
        late_ticks=2,
        max_lateness_us=812.5,
        stale_ticks=4,
        waiting_ticks=5,
        malformed=6,
        received=90,
        sent=100,
        final=True,
    )
    assert decode_status(encode_status(status)) == status
    # an agent id is one JSON integer, written one way, in a status and in /state too
    good = encode_status(status)
    for spelt in (b'"id":"3"', b'"id":3.0', b'"id":"03"'):
        with pytest.raises(DecodeError):
            decode_status(good.replace(b'"id":3', spelt))
    assert decode_state(b'{"t":0.5,"positions":{"3":[1.0,2.0]}}').positions == {3: (1.0, 2.0)}
    for key in (b"03", b"+3", b"3.0", "\u0663".encode()):
        with pytest.raises(DecodeError):
            decode_state(b'{"t":0.5,"positions":{"' + key + b'":[1.0,2.0]}}')


GOOD_SENSE = b'{"v":1,"seq":3,"t":0.5,"rel":{"2":[0.1,-0.2]}}'


@pytest.mark.parametrize(
    "payload, problem",
    [
        (b"", "json"),
        (b"\xff\xfe\x00", "json"),
        (b"not json", "json"),
        (b"[1, 2]", "object"),
        (b'{"v":1,"seq":3,"t":0.5,"rel":{"2":[0.1,-0.2]}', "json"),  # truncated
        (b'{"v":2,"seq":3,"t":0.5,"rel":{}}', "v"),  # another version
        (b'{"seq":3,"t":0.5,"rel":{}}', "v"),  # no version
        (b'{"v":1,"seq":3,"t":NaN,"rel":{}}', "t"),
        (b'{"v":1,"seq":3,"t":0.5,"rel":{"2":[Infinity,0]}}', "rel"),
        (b'{"v":1,"seq":3,"t":0.5,"rel":{"2":[1e400,0]}}', "rel"),  # overflows to inf
        (b'{"v":1,"seq":3,"t":0.5,"rel":{"2":[2e9,0]}}', "rel"),  # out of range
        (b'{"v":1,"seq":-1,"t":0.5,"rel":{}}', "seq"),
        (b'{"v":1,"seq":true,"t":0.5,"rel":{}}', "seq"),
        (b'{"v":1,"seq":"3","t":0.5,"rel":{}}', "seq"),
        (b'{"v":1,"seq":3.5,"t":0.5,"rel":{}}', "seq"),
        (b'{"v":1,"seq":3,"t":-1,"rel":{}}', "t"),
        (b'{"v":1,"seq":3,"t":0.5,"rel":{"0":[1,2]}}', "rel"),  # ids start at 1
        (b'{"v":1,"seq":3,"t":0.5,"rel":{"x":[1,2]}}', "rel"),
        # one spelling per neighbour id, as in a key (runtime/keys.parse_agent_id)
        (b'{"v":1,"seq":3,"t":0.5,"rel":{"02":[1,2]}}', "rel"),
        (b'{"v":1,"seq":3,"t":0.5,"rel":{"+2":[1,2]}}', "rel"),
        (b'{"v":1,"seq":3,"t":0.5,"rel":{"2 ":[1,2]}}', "rel"),
        (b'{"v":1,"seq":3,"t":0.5,"rel":{"2.0":[1,2]}}', "rel"),
        (b'{"v":1,"seq":3,"t":0.5,"rel":{"2_0":[1,2]}}', "rel"),
        ('{"v":1,"seq":3,"t":0.5,"rel":{"\uff12":[1,2]}}'.encode(), "rel"),  # FULLWIDTH 2
        (b'{"v":1,"seq":3,"t":0.5,"rel":{"1000001":[1,2]}}', "rel"),
        (b'{"v":1,"seq":3,"t":0.5,"rel":{"' + b"9" * 5001 + b'":[1,2]}}', "rel"),
        (b'{"v":1,"seq":3,"t":0.5,"rel":{},"unseen":["2"]}', "unseen"),
        (b'{"v":1,"seq":3,"t":0.5,"rel":{},"unseen":[2.0]}', "unseen"),
        (b'{"v":1,"seq":3,"t":0.5,"rel":{"2":[1,2,3]}}', "rel"),
        (b'{"v":1,"seq":3,"t":0.5,"rel":{"2":"near"}}', "rel"),
        (b'{"v":1,"seq":3,"t":0.5,"rel":{},"extra":1}', "extra"),
        (b'{"v":1,"seq":3,"t":0.5}', "rel"),
        (b"[" * 10_000 + b"]" * 10_000, "json"),  # deep nesting
    ],
)
def test_a_malformed_sense_raises_one_line_decode_error(payload, problem):
    with pytest.raises(DecodeError) as error:
        decode_sense(payload)
    text = str(error.value)
    assert "\n" not in text and text.startswith("sense")
    assert problem in text.lower()


def test_the_good_sense_of_the_malformed_table_is_accepted():
    assert decode_sense(GOOD_SENSE).rel == {2: (0.1, -0.2)}


@pytest.mark.parametrize(
    "payload",
    [
        b'{"v":1,"seq":1,"t":0.1,"u":[NaN,0],"sense_seq":0}',
        b'{"v":1,"seq":1,"t":0.1,"u":[0],"sense_seq":0}',
        b'{"v":1,"seq":1,"t":0.1,"u":[0,0]}',
        b'{"v":1,"seq":1,"t":0.1,"u":[0,-Infinity],"sense_seq":0}',
        b'{"v":1,"seq":1,"t":0.1,"u":[0,0],"sense_seq":-3}',
        b'{"v":0,"seq":1,"t":0.1,"u":[0,0],"sense_seq":0}',
    ],
)
def test_a_malformed_cmd_raises_decode_error(payload):
    with pytest.raises(DecodeError):
        decode_cmd(payload)


@pytest.mark.parametrize("ux", [math.nan, math.inf, -math.inf, 2 * MAX_ABS])
def test_encoding_a_non_finite_or_out_of_range_command_is_refused(ux):
    with pytest.raises(EncodeError):
        encode_cmd(1, 0.0, ux, 0.0, 0)


def test_encoding_a_negative_time_or_count_is_refused():
    with pytest.raises(EncodeError):
        encode_cmd(1, -0.5, 0.0, 0.0, 0)
    with pytest.raises(EncodeError):
        encode_tick(-1, 0.0)
    with pytest.raises(EncodeError):
        encode_sense(0, 0.0, {2: (math.nan, 0.0)})


def strict_json(payload: bytes):
    """json.loads that refuses NaN and Infinity, as JSON itself does."""

    def refuse(constant):
        raise ValueError(f"{constant} is not JSON")

    return json.loads(payload, parse_constant=refuse)


@settings(max_examples=examples(200), deadline=None)
@given(
    t=times, flat=st.lists(st.floats(allow_nan=False, allow_infinity=False), min_size=6, max_size=6)
)
def test_state_holds_exactly_the_positions_encoded(t, flat):
    payload = StateEncoder([1, 2, 3]).encode(t, flat)
    record = strict_json(payload)
    assert record["t"] == t
    assert [x for agent in ("1", "2", "3") for x in record["positions"][agent]] == flat
    assert State.model_validate_json(payload).positions[2] == (flat[2], flat[3])


def _not_minus_zero(value: float) -> bool:
    return not (value == 0.0 and math.copysign(1.0, value) < 0)


@settings(max_examples=examples(200), deadline=None)
@given(t=times, flat=st.lists(st.floats().filter(_not_minus_zero), min_size=6, max_size=6))
def test_state_round_trips_through_its_decoder_to_the_same_bytes(t, flat):
    """`decode_state` reads back what `StateEncoder` wrote, null as None, and the decoded
    record encodes to the very same bytes (the recording's reader and the bridge agree)."""
    encoder = StateEncoder([1, 2, 5])
    payload = encoder.encode(t, flat)
    state = decode_state(payload)
    assert state.t == t
    expected = [v if math.isfinite(v) else None for v in flat]
    assert [v for agent in (1, 2, 5) for v in state.positions[agent]] == expected
    assert encoder.encode_state(state) == payload


def test_state_reads_minus_zero_back_as_zero_the_one_value_whose_bytes_do_not_round_trip():
    encoder = StateEncoder([1])
    payload = encoder.encode(0.5, [-0.0, 1.0])
    assert payload == b'{"t":0.5,"positions":{"1":[-0,1]}}'  # %.17g writes -0 as an integer
    state = decode_state(payload)
    assert state.positions[1] == (0.0, 1.0)
    assert encoder.encode_state(state) == b'{"t":0.5,"positions":{"1":[0,1]}}'


@pytest.mark.parametrize(
    "payload",
    [
        b'{"t":0.5,"positions":{"1":[0.0]}}',
        b'{"t":0.5,"positions":{"0":[0.0,0.0]}}',
        b'{"t":-1.0,"positions":{}}',
        b'{"positions":{"1":[0.0,0.0]}}',
        b'{"t":0.5,"positions":{"1":["x",0.0]}}',
        b'{"t":0.5,"positions":{"1":[0.0,0.0]},"extra":1}',
        b"not json",
    ],
)
def test_a_malformed_state_is_a_decode_error(payload):
    with pytest.raises(DecodeError):
        decode_state(payload)


def test_state_writes_null_for_a_coordinate_that_is_not_finite_as_its_schema_says():
    encoder = StateEncoder([1, 2, 5])
    payload = encoder.encode(0.25, [0.0, math.nan, 1.5, 0.0, math.inf, -math.inf])
    assert strict_json(payload) == {
        "t": 0.25,
        "positions": {"1": [0.0, None], "2": [1.5, 0.0], "5": [None, None]},
    }
    assert State.model_validate_json(payload).positions[1] == (0.0, None)
    assert encoder.with_null == 1
    with pytest.raises(EncodeError):
        encoder.encode(0.0, [0.0, 0.0])


def test_a_message_longer_than_the_limit_is_refused_before_it_is_parsed():
    from swarm.runtime.messages import MAX_MESSAGE_BYTES, OVERSIZED, decode_cmd, encode_cmd

    valid = encode_cmd(3, 0.5, 0.1, 0.2, 2)
    assert decode_cmd(valid + b" " * (MAX_MESSAGE_BYTES - len(valid))).seq == 3  # at the limit
    for payload in (valid + b" " * (MAX_MESSAGE_BYTES - len(valid) + 1), OVERSIZED):
        with pytest.raises(DecodeError, match="longer than 65536 bytes"):
            decode_cmd(payload)


def test_seq_hint_reads_the_seq_where_encode_cmd_writes_it_and_nothing_else():
    from swarm.runtime.messages import encode_cmd, seq_hint

    assert seq_hint(encode_cmd(2**53, 0.5, 0.1, 0.2, None)) == 2**53
    for other in (b'{"seq":3,"v":1}', b'{"v":1,"seq":-3,', b'{"v":1,"seq":' + b"9" * 5000, b""):
        assert seq_hint(other) is None
