"""The ROS 2 face's wire, without a network: CDR bytes against rosbags both ways, type
hashes against rosbags (and zenoh-ros2-sdk's own implementation), key expressions,
liveliness tokens and attachments against examples from rmw_zenoh (docs/ros2.md)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from swarm.runtime import cdr, ros2_types, ros2_wire
from swarm.runtime.messages import DecodeError

rosbags_typesys = pytest.importorskip("rosbags.typesys")
try:  # at collection: importing the SDK runs `git --version` (GitPython), which the spawn
    # guard refuses inside a test not marked network (tests/spawn_guard.py)
    import zenoh_ros2_sdk.attachment as sdk_attachment
    import zenoh_ros2_sdk.utils as sdk_utils
except ImportError:
    sdk_attachment = sdk_utils = None

ROOT = Path(__file__).resolve().parents[1]
STRING_HASH = "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
# rmw_zenoh docs/design.md's examples (jazzy), quoted verbatim by the projects that follow it
NN_EXAMPLE = "@ros2_lv/0/aac3178e146ba6f1fc6e6a4085e77f21/0/0/NN/%/%/listener"
MP_EXAMPLE = (
    "@ros2_lv/0/8b20917502ee955ac4476e0266340d5c/0/10/MP/%/%/talker/%chatter/"
    f"std_msgs::msg::dds_::String_/{STRING_HASH}/::,7:,:,:,,"
)
MS_EXAMPLE = (
    "@ros2_lv/0/aac3178e146ba6f1fc6e6a4085e77f21/0/10/MS/%/%/listener/%chatter/"
    f"std_msgs::msg::dds_::String_/{STRING_HASH}/::,10:,:,:,,"
)


@pytest.fixture(scope="module", params=["ROS2_JAZZY", "ROS2_KILTED"])
def store(request):
    s = rosbags_typesys.get_typestore(getattr(rosbags_typesys.Stores, request.param))
    for n in ros2_types.OWN_TYPES:
        s.register(rosbags_typesys.get_types_from_msg(n.msg, n.name))
    return s


# ---- type hashes -------------------------------------------------------------------------


@pytest.mark.parametrize("rtype", list(ros2_types.TYPES.values()), ids=lambda t: t.name)
def test_type_hashes_are_what_rosbags_computes(store, rtype):
    assert store.hash_rihs01(rtype.name) == rtype.hash


@pytest.mark.parametrize("n", ros2_types.OWN_TYPES, ids=lambda t: t.name)
def test_our_packages_hashes_agree_with_an_independent_implementation(n):
    if sdk_utils is None:
        pytest.skip("zenoh-ros2-sdk is not installed")
    deps = {
        "std_msgs/msg/Header": ros2_types._HEADER,
        "builtin_interfaces/msg/Time": ros2_types._TIME,
        "geometry_msgs/msg/Point": ros2_types._POINT,
    }
    assert sdk_utils.get_type_hash(n.name, msg_definition=n.msg, dependencies=deps) == n.hash


def test_the_shipped_interface_package_holds_the_same_definitions():
    package = ROOT / "examples/ros2_interfaces/swarm_interfaces"
    cmake = (package / "CMakeLists.txt").read_text()
    for rtype in ros2_types.OWN_TYPES:
        base = rtype.name.split("/")[-1]
        assert (package / f"msg/{base}.msg").read_text() == rtype.msg
        assert f'"msg/{base}.msg"' in cmake


def test_dds_names():
    assert ros2_types.TWIST.dds_name == "geometry_msgs::msg::dds_::Twist_"
    assert ros2_types.type_of_dds_name("std_msgs::msg::dds_::String_") == "std_msgs/msg/String"
    assert ros2_types.type_of_dds_name("odd") == "odd"


def test_schema_texts_parse_back_to_the_same_hash(store):
    """The `ros2msg` schema a recording carries is enough to rebuild the type."""
    for rtype in ros2_types.TYPES.values():
        fresh = rosbags_typesys.get_typestore(rosbags_typesys.Stores.EMPTY)
        text = rtype.schema_text()
        chunks = text.split("=" * 80 + "\n")
        fresh.register(rosbags_typesys.get_types_from_msg(chunks[0], rtype.name))
        for chunk in chunks[1:]:
            head, body = chunk.split("\n", 1)
            name = head.removeprefix("MSG: ")
            package, base = name.split("/")
            fresh.register(rosbags_typesys.get_types_from_msg(body, f"{package}/msg/{base}"))
        assert fresh.hash_rihs01(rtype.name) == rtype.hash


# ---- CDR both ways -------------------------------------------------------------------------

MEASUREMENTS = [
    (3, 42, 1.02, {1: (0.5, -1.25), 2: (1e-3, 7.0)}, ()),
    (12, 0, 0.0, {}, ()),
    (1234567, 9, 3.5, {5: (1.0, 2.0)}, (9, 10)),
    (7, 1, 0.02, {}, (1,)),
]


@pytest.mark.parametrize("agent,seq,t,rel,unseen", MEASUREMENTS)
def test_neighbors_bytes_are_rosbags_bytes(store, agent, seq, t, rel, unseen):
    ours = cdr.encode_neighbors(agent, seq, t, rel, unseen)
    msg = store.deserialize_cdr(ours, ros2_types.NEIGHBORS.name)
    assert msg.header.frame_id == f"agent_{agent}"
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == cdr.time_of(t)
    assert msg.seq == seq
    assert [int(i) for i in msg.ids] == list(rel)
    assert [(p.x, p.y, p.z) for p in msg.rel] == [(x, y, 0.0) for x, y in rel.values()]
    assert [int(i) for i in msg.unseen] == list(unseen)
    theirs = bytes(store.serialize_cdr(msg, ros2_types.NEIGHBORS.name))
    assert theirs == ours
    back = cdr.decode_neighbors(theirs)
    assert (back.seq, back.rel, back.unseen, back.frame_id) == (
        seq,
        rel,
        tuple(unseen),
        f"agent_{agent}",
    )


@pytest.mark.parametrize(
    "agent,seq,t,x,y",
    [(3, 51, 1.02, 0.5, -2.0), (1_000_000, 2**53, 0.0, -1e9, 1e9), (7, 0, 3.5, 0.0, 0.0)],
)
def test_peer_state_bytes_are_rosbags_bytes(store, agent, seq, t, x, y):
    name = ros2_types.PEER_STATE.name
    ours = cdr.encode_peer_state(agent, seq, t, x, y)
    msg = store.deserialize_cdr(ours, name)
    assert (msg.id, msg.seq, msg.header.frame_id) == (agent, seq, "map")
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == cdr.time_of(t)
    assert (msg.position.x, msg.position.y, msg.position.z) == (x, y, 0.0)
    theirs = bytes(store.serialize_cdr(msg, name))
    assert theirs == ours
    assert cdr.decode_peer_state(theirs) == (agent, seq, cdr.seconds_of(*cdr.time_of(t)), x, y)
    # big endian, and another frame_id, read too (a stranger's node may write either)
    msg.header.frame_id = "world"
    assert cdr.decode_peer_state(bytes(store.serialize_cdr(msg, name, little_endian=False)))[
        :2
    ] == (
        agent,
        seq,
    )


@pytest.mark.parametrize(
    "seq,t,x,y,heading", [(51, 1.02, 0.5, -2.0, 0.3), (0, 0.0, 0.0, 0.0, -3.1)]
)
def test_localisation_bytes_are_rosbags_bytes(store, seq, t, x, y, heading):
    name = ros2_types.LOCALISATION.name
    ours = cdr.encode_localisation(seq, t, x, y, heading)
    msg = store.deserialize_cdr(ours, name)
    assert (msg.seq, msg.heading, msg.header.frame_id) == (seq, heading, "map")
    assert (msg.position.x, msg.position.y, msg.position.z) == (x, y, 0.0)
    theirs = bytes(store.serialize_cdr(msg, name))
    assert theirs == ours
    assert cdr.decode_localisation(theirs) == (seq, cdr.seconds_of(*cdr.time_of(t)), x, y, heading)


@pytest.mark.parametrize(
    "payload",
    [
        b"",
        b"\x00\x01\x00\x00" + bytes(20),  # truncated
        cdr.encode_peer_state(3, 1, 0.5, math.nan, 0.0),
        cdr.encode_peer_state(3, 1, 0.5, 2e9, 0.0),
        cdr.encode_twist(1.0, 2.0),  # another type's bytes
    ],
)
def test_undecodable_peer_states_are_decode_errors(payload):
    with pytest.raises(DecodeError):
        cdr.decode_peer_state(payload)
    with pytest.raises(DecodeError):
        cdr.decode_localisation(payload.replace(b"map", b"ma\xff"))


def test_twist_clock_pose_array_both_ways(store):
    twist = cdr.encode_twist(0.25, -3.5)
    msg = store.deserialize_cdr(twist, ros2_types.TWIST.name)
    assert (msg.linear.x, msg.linear.y, msg.linear.z) == (0.25, -3.5, 0.0)
    assert bytes(store.serialize_cdr(msg, ros2_types.TWIST.name)) == twist
    assert cdr.decode_twist(twist)[:2] == (0.25, -3.5)

    clock = cdr.encode_clock(12.34)
    msg = store.deserialize_cdr(clock, ros2_types.CLOCK.name)
    assert (msg.clock.sec, msg.clock.nanosec) == (12, 340_000_000)
    assert bytes(store.serialize_cdr(msg, ros2_types.CLOCK.name)) == clock
    assert cdr.decode_clock(clock) == (12, 340_000_000)

    poses = cdr.PoseArrayEncoder([1, 2, 3]).encode(0.5, [1.0, 2.0, 3.0, 4.0, None, 6.0])
    msg = store.deserialize_cdr(poses, ros2_types.POSE_ARRAY.name)
    assert msg.header.frame_id == "map"
    assert [(p.position.x, p.position.y) for p in msg.poses][:2] == [(1.0, 2.0), (3.0, 4.0)]
    assert math.isnan(msg.poses[2].position.x) and msg.poses[2].orientation.w == 1.0
    assert bytes(store.serialize_cdr(msg, ros2_types.POSE_ARRAY.name)) == poses
    t, frame, xy = cdr.decode_pose_array(poses)
    assert (t, frame, xy[1]) == (0.5, "map", (3.0, 4.0))


def test_what_rosbags_writes_we_read(store):
    types = store.types
    vec = types["geometry_msgs/msg/Vector3"]
    twist = types["geometry_msgs/msg/Twist"](linear=vec(1.5, -2.0, 0.0), angular=vec(0, 0, 0.1))
    payload = bytes(store.serialize_cdr(twist, ros2_types.TWIST.name))
    assert cdr.decode_twist(payload) == (1.5, -2.0, 0.0, 0.0, 0.0, 0.1)
    big = bytes(store.serialize_cdr(twist, ros2_types.TWIST.name, little_endian=False))
    assert cdr.decode_twist(big) == (1.5, -2.0, 0.0, 0.0, 0.0, 0.1)


def test_time_conversion_is_the_nanosecond():
    assert cdr.time_of(0.02) == (0, 20_000_000)
    assert cdr.time_of(7.0) == (7, 0)
    assert cdr.seconds_of(*cdr.time_of(1.5)) == 1.5


BAD = [
    b"",
    b"\x00\x01",
    b"\x00\x07\x00\x00" + bytes(48),  # another encapsulation (XCDR2 parameter list)
    cdr.encode_twist(1.0, 2.0)[:20],
]


@pytest.mark.parametrize("payload", BAD)
def test_undecodable_twist_is_a_decode_error(payload):
    with pytest.raises(DecodeError):
        cdr.decode_twist(payload)


def test_undecodable_neighbors_are_decode_errors():
    good = cdr.encode_neighbors(3, 1, 0.5, {1: (0.5, 0.5), 2: (1.0, 0.0)})
    for cut in range(len(good) - 1):
        with pytest.raises(DecodeError):
            cdr.decode_neighbors(good[:cut])
    huge = bytearray(good)
    huge[4 + 20 + 4 + 8 : 4 + 20 + 4 + 8 + 4] = (10**9).to_bytes(4, "little")  # ids count
    with pytest.raises(DecodeError, match="count"):
        cdr.decode_neighbors(bytes(huge))
    nan = cdr.encode_neighbors(3, 1, 0.5, {1: (math.nan, 0.5)})
    with pytest.raises(DecodeError, match="finite"):
        cdr.decode_neighbors(nan)
    with pytest.raises(DecodeError):
        cdr.decode_clock(b"\x00\x01\x00\x00" + (-1).to_bytes(4, "little", signed=True) + bytes(4))


def test_a_neighbors_shape_seen_before_decodes_as_the_general_reader_does():
    """The one-struct path of a known shape (`cdr._known_shape`) gives what the general
    reader gives, and leaves every payload it cannot take (counts, NUL, range, stamp) to
    the step-by-step path's errors."""
    import random

    rng = random.Random(5)
    payloads = []
    for agent in (1, 7, 123):
        for n in (0, 1, 2, 3):
            for k in (0, 1, 2):
                rel = {i + 1: (rng.uniform(-5, 5), rng.uniform(-5, 5)) for i in range(n)}
                payloads.append(cdr.encode_neighbors(agent, 9, 0.25, rel, tuple(range(20, 20 + k))))
    bad = []
    for good in payloads[:12]:
        for at in range(16, len(good)):  # every byte flipped: same size and shape key
            broken = bytearray(good)
            broken[at] ^= 0xFF
            bad.append(bytes(broken))
    for payload in payloads + bad:
        try:
            general = cdr._decode_neighbors(payload)
        except DecodeError:
            general = DecodeError
        for _ in range(2):  # the second time (of a good one) through its shape's struct
            try:
                got = cdr.decode_neighbors(payload)
            except DecodeError:
                got = DecodeError
            if general is DecodeError:
                assert got is DecodeError
            else:
                assert got == general and type(got) is cdr.Neighbors
    assert len(cdr._SHAPES) >= len({(len(p), p[12:16]) for p in payloads})


# ---- rmw_zenoh's key expressions, tokens, attachments --------------------------------------


def test_topic_key_is_rmw_zenohs():
    key = ros2_wire.topic_key(0, "/chatter", "std_msgs::msg::dds_::String_", STRING_HASH)
    assert key == f"0/chatter/std_msgs::msg::dds_::String_/{STRING_HASH}"
    key = ros2_wire.topic_key(
        0, "/swarm/agent_3/cmd_vel/", ros2_types.TWIST.dds_name, ros2_types.TWIST.hash
    )
    assert (
        key == f"0/swarm/agent_3/cmd_vel/geometry_msgs::msg::dds_::Twist_/{ros2_types.TWIST.hash}"
    )
    parsed = ros2_wire.parse_topic_key(key, 3)
    assert (parsed.domain, parsed.topic, parsed.dds_type, parsed.type_hash) == (
        0,
        "/swarm/agent_3/cmd_vel",
        ros2_types.TWIST.dds_name,
        ros2_types.TWIST.hash,
    )
    assert ros2_wire.parse_topic_key(key, 2) is None


def test_node_token_field_by_field():
    entity = ros2_wire.parse_token(NN_EXAMPLE)
    assert entity == ros2_wire.Entity(
        domain=0,
        zid="aac3178e146ba6f1fc6e6a4085e77f21",
        nid=0,
        eid=0,
        kind="NN",
        namespace="/",
        node="listener",
        enclave="/",
    )
    assert entity.token() == NN_EXAMPLE


@pytest.mark.parametrize("example,kind,depth", [(MP_EXAMPLE, "MP", 7), (MS_EXAMPLE, "MS", 10)])
def test_endpoint_tokens_field_by_field(example, kind, depth):
    entity = ros2_wire.parse_token(example)
    assert (entity.domain, entity.nid, entity.eid, entity.kind) == (0, 0, 10, kind)
    assert (entity.enclave, entity.namespace) == ("/", "/")
    assert entity.topic == "/chatter"
    assert entity.dds_type == "std_msgs::msg::dds_::String_"
    assert entity.type_hash == STRING_HASH
    assert entity.qos == ros2_wire.Qos(depth=depth).chunk()
    assert ros2_wire.parse_qos(entity.qos) == ros2_wire.Qos(depth=depth)
    assert entity.token() == example


def test_namespaced_tokens_mangle_every_slash():
    entity = ros2_wire.Entity(
        domain=0,
        zid="8b20917502ee955ac4476e0266340d5c",
        nid=0,
        eid=10,
        kind="MP",
        namespace="/robot1",
        node="talker",
        topic="/robot1/chatter",
        dds_type="std_msgs::msg::dds_::String_",
        type_hash=STRING_HASH,
        qos=ros2_wire.Qos(depth=7).chunk(),
    )
    assert entity.token() == (
        "@ros2_lv/0/8b20917502ee955ac4476e0266340d5c/0/10/MP/%/%robot1/talker/%robot1%chatter/"
        f"std_msgs::msg::dds_::String_/{STRING_HASH}/::,7:,:,:,,"
    )
    assert ros2_wire.parse_token(entity.token()) == entity


def test_qos_chunk_leaves_rmw_zenohs_defaults_empty():
    assert ros2_wire.Qos(depth=42).chunk() == "::,:,:,:,,"
    best_effort = ros2_wire.Qos(reliability=ros2_wire.BEST_EFFORT, depth=1).chunk()
    assert best_effort == "2::,1:,:,:,,"
    assert ros2_wire.parse_qos("2:1:2,:,:,:,,") == ros2_wire.Qos(2, 1, 2, 42)
    assert ros2_wire.parse_qos("::") is None


@pytest.mark.parametrize(
    "bad",
    [
        "@ros2_lv/0/z/0/0/NN/%/%",  # too few parts
        "@ros2_lv/0/z/0/0/XX/%/%/n",  # unknown entity kind
        "@other/0/z/0/0/NN/%/%/n",
        "@ros2_lv/0/z/0/0/MP/%/%/n",  # a publisher without its topic
        "@ros2_lv/0/z/0//NN/%/%/n",  # an empty part
    ],
)
def test_tokens_that_are_not_rmw_zenohs(bad):
    assert ros2_wire.parse_token(bad) is None


def test_gid_is_xxh3_128_of_the_token_low_half_first():
    xxhash = pytest.importorskip("xxhash")
    digest = xxhash.xxh3_128(MP_EXAMPLE.encode()).digest()  # canonical: high 64 bits first
    gid = ros2_wire.gid_of(MP_EXAMPLE)
    assert gid == digest[8:][::-1] + digest[:8][::-1]
    assert len(gid) == ros2_wire.GID_SIZE


def test_attachment_is_zenoh_exts_serialization():
    """rmw_zenoh serializes (int64, int64, std::array<uint8_t, 16>) with zenoh-ext: the
    same bytes zenoh-python's own serializer gives for those types."""
    ext = pytest.importorskip("zenoh.ext")
    gid = bytes(range(16))
    ours = ros2_wire.encode_attachment(7, 1_700_000_000_123_456_789, gid)
    theirs = ext.z_serialize((ext.Int64(7), ext.Int64(1_700_000_000_123_456_789), gid))
    assert ours == theirs.to_bytes()
    assert len(ours) == 33
    back = ros2_wire.decode_attachment(ours)
    assert (back.sequence_number, back.source_timestamp_ns, back.gid) == (
        7,
        1_700_000_000_123_456_789,
        gid,
    )
    assert ros2_wire.decode_attachment(ours[:-1]) is None
    assert ros2_wire.decode_attachment(None) is None


def test_attachment_reads_zenoh_ros2_sdk_s():
    if sdk_attachment is None:
        pytest.skip("zenoh-ros2-sdk is not installed")
    attachment = sdk_attachment
    theirs = attachment.Attachment(sequence_id=3, timestamp_ns=99, gid=bytes(16)).to_bytes()
    back = ros2_wire.decode_attachment(theirs)
    assert (back.sequence_number, back.source_timestamp_ns) == (3, 99)


def test_ros_name_tokens():
    assert ros2_wire.check_ros_token("paper_fig1", "run") == "paper_fig1"
    for bad in ("paper-fig1", "1abc", "a__b", "a_", ""):
        with pytest.raises(ValueError, match="ROS 2 name"):
            ros2_wire.check_ros_token(bad, "run")


def test_the_bus_seams_numbers_give_the_same_messages_as_the_json_path():
    """The bridge's numbers make the bytes the JSON would have made; the agent's bus hands
    the Sense and Tick the JSON decoders would have given, and refuses what they refuse."""
    from swarm.agent.ros2_bus import sense_of, tick_of
    from swarm.runtime import cdr
    from swarm.runtime.messages import decode_sense, decode_tick, encode_sense, encode_tick

    encoder = cdr.NeighborsEncoder(3)
    rel = {1: (0.7071067811865476, -0.123456789), 2: (-1.25, 1e-300)}
    flat = [v for pair in rel.values() for v in pair]
    assert encoder.encode_flat(7, 0.14, (1, 2), flat) == encoder.encode(7, 0.14, rel)
    assert encoder.encode_flat(0, 0.0, (), []) == encoder.encode(0, 0.0, {})
    payload = encoder.encode(7, 0.14, rel, (5,))
    m = cdr.decode_neighbors(payload)
    assert sense_of(payload) == decode_sense(encode_sense(m.seq, m.t, m.rel, m.unseen))
    assert sense_of(cdr.NeighborsEncoder(3).encode(1, 0.1, {0: (1.0, 1.0)})) == b""  # id 0
    assert sense_of(cdr.NeighborsEncoder(3).encode(1, 0.1, {10**6 + 1: (1.0, 1.0)})) == b""
    assert sense_of(cdr.NeighborsEncoder(3).encode(1, 0.1, {}, (0,))) == b""  # unseen 0
    assert sense_of(cdr.NeighborsEncoder(3).encode(1, 0.1, {}, (10**6 + 1,))) == b""
    assert sense_of(b"\x00\x01\x00\x00\xff") == b""
    clock = cdr.encode_clock(0.26)
    assert tick_of(clock, 50.0) == decode_tick(encode_tick(13, 0.26))
    assert tick_of(b"\x00\x01", 50.0) == b""


def test_the_kits_peer_messages_go_on_the_face_as_cdr_of_their_numbers_where_cdr_can_carry_them():
    """`swarm conformance --ros2` in peer mode (tools/conformance/ros2_peer.py): each bad
    fix and broadcast of the kit goes as CDR of its bad number where the type can hold it,
    else as a payload that is not CDR; our agent's bus refuses every one, takes the good."""
    from swarm.agent.ros2_peer_bus import loc_of, peer_of
    from swarm.runtime.peer_messages import decode_loc, decode_peer, encode_loc, encode_peer
    from swarm.tools.conformance import peer_robust
    from swarm.tools.conformance.ros2_peer import loc_cdr, peer_cdr, peer_json

    good_loc, good_peer = encode_loc(7, 0.14, 1.5, -2.0, 0.3), encode_peer(2, 6, 0.12, 3.0, 4.0)
    assert cdr.decode_localisation(loc_cdr(good_loc)) == (7, 0.14, 1.5, -2.0, 0.3)
    assert decode_loc(loc_of(loc_cdr(good_loc))) == decode_loc(good_loc)
    assert decode_peer(peer_of(peer_cdr(good_peer))) == decode_peer(good_peer)
    assert peer_json(peer_cdr(good_peer)) == good_peer
    assert peer_json(b"\x00\x01\x00\x00\xff") == b"\x00\x01\x00\x00\xff"  # named by the kit
    loc_fields = {"v": 1, "seq": 9, "t": 0.18, "p": [1.0, 2.0], "heading": 0.5}
    peer_fields = {"v": 1, "id": 2, "seq": 8, "t": 0.16, "p": [1.0, 2.0]}
    carried = {"loc": set(), "peer": set()}
    for name in peer_robust.MALFORMED:
        assert loc_cdr(peer_robust.malformed(name, good_loc, loc_fields)) is None, name
        assert peer_cdr(peer_robust.malformed(name, good_peer, peer_fields)) is None, name
    for which, kinds, fields, to_cdr, of in (
        ("loc", peer_robust.LOC_OUT_OF_RANGE, loc_fields, loc_cdr, loc_of),
        ("peer", peer_robust.PEER_OUT_OF_RANGE, peer_fields, peer_cdr, peer_of),
    ):
        for name, _field in kinds:
            payload = to_cdr(peer_robust.out_of_range(name, fields))
            if payload is not None:
                carried[which].add(name)
                assert of(payload) == b"", (which, name)  # the agent's bus refuses it
    reachable = {"a coordinate beyond 1e9", "NaN in p", "a negative t", "seq beyond 2^53"}
    assert carried["loc"] == reachable | {"Infinity as heading", "a heading beyond 1e9"}
    assert carried["peer"] == reachable | {"Infinity in p"}
    # ids no agent has: 0 is a uint32 (the agent ignores a sender it does not know); the
    # rest (-1, beyond uint32, 1e400, null) no PeerState can hold
    foreign = [
        f'{{"v":1,"id":{i},"seq":3,"t":0.0,"p":[1.0,NaN]}}'.encode()
        for i in peer_robust.FOREIGN_IDS
    ]
    assert [peer_cdr(p) is not None for p in foreign] == [True, False, False, False, False]
    assert peer_of(peer_cdr(foreign[0])) == b""  # (and its NaN makes it no broadcast at all)
