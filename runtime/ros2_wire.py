"""What rmw_zenoh_cpp puts on zenoh besides the CDR payload (docs/ros2.md, "The wire").

Pure functions, no zenoh: topic key expressions, liveliness tokens (the ROS graph),
their QoS chunk, entity GIDs and the attachment of every published sample. Followed
from ros2/rmw_zenoh's source (docs/ros2.md names the commits):

- topic key expression, `TopicInfo` in `liveliness_utils.cpp`:
  `<domain>/<topic without its leading and trailing slash>/<dds type>/<type hash>`,
  e.g. `0/swarm/agent_3/cmd_vel/geometry_msgs::msg::dds_::Twist_/RIHS01_9c45...`;
- liveliness token, `Entity::Entity` there:
  `@ros2_lv/<domain>/<zid>/<nid>/<id>/<NN|MP|MS|SS|SC>/<enclave>/<namespace>/<node>`
  and, for a publisher or a subscription, `/<topic>/<dds type>/<type hash>/<qos>`, every
  name with `/` replaced by `%` (`mangle_name`), so the root namespace `/` is `%`;
- the QoS chunk, `qos_to_keyexpr`: fields equal to rmw_zenoh's defaults (`qos.cpp`:
  reliable, volatile, keep-last 42, infinite durations, automatic liveliness) are empty;
- an entity's GID, the 16 bytes of XXH3-128 of its liveliness key expression, low 64
  bits first (`Entity::Entity`, `simplified_xxhash3.cpp`);
- the attachment, `AttachmentData::serialize_to_zbytes` (`attachment_helpers.cpp`,
  zenoh-ext serializer): int64 sequence number, int64 source timestamp (ns since the
  UNIX epoch), the 16-byte GID as a sequence (LEB128 length 16, then the bytes): 33 bytes.
"""

from __future__ import annotations

import re
import struct
from dataclasses import dataclass
from typing import Optional

ADMIN_SPACE = "@ros2_lv"
NODE, PUBLISHER, SUBSCRIPTION, SERVICE, CLIENT = "NN", "MP", "MS", "SS", "SC"
ENTITY_KINDS = (NODE, PUBLISHER, SUBSCRIPTION, SERVICE, CLIENT)
GID_SIZE = 16  # RMW_GID_STORAGE_SIZE since Iron
ROS_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]*")  # one token of a ROS name (no `__`, see below)

# rmw_zenoh's defaults (qos.cpp); a QoS field equal to one of them is left empty
RELIABLE, BEST_EFFORT = 1, 2
TRANSIENT_LOCAL, VOLATILE = 1, 2
KEEP_LAST, KEEP_ALL = 1, 2
DEFAULT_DEPTH = 42
INFINITE = (9223372036, 854775807)  # RMW_DURATION_INFINITE as (sec, nsec)


def mangle(name: str) -> str:
    return name.replace("/", "%")


def demangle(name: str) -> str:
    return name.replace("%", "/")


def check_ros_token(token: str, what: str) -> str:
    """One token of a ROS name (rcl's rules, less the rare forms we never need), or
    ValueError naming `what`."""
    if not ROS_NAME.fullmatch(token) or "__" in token or token.endswith("_"):
        raise ValueError(
            f"{what} {token!r} is not a ROS 2 name token: a letter, then letters, digits "
            "or single underscores, not ending with one"
        )
    return token


def topic_key(domain: int, topic: str, dds_type: str, type_hash: str) -> str:
    """The key expression a topic's samples are put on."""
    return f"{domain}/{topic.strip('/')}/{dds_type}/{type_hash}"


def topic_key_any_type(domain: int, topic: str) -> str:
    """Every type and hash of one topic: what the bridge listens on, so that a sample of
    another type (or hash) is seen and reported rather than silently missed."""
    return f"{domain}/{topic.strip('/')}/*/*"


@dataclass(frozen=True)
class TopicKey:
    domain: int
    topic: str  # with its leading slash
    dds_type: str
    type_hash: str


def parse_topic_key(key: str, topic_depth: int) -> Optional[TopicKey]:
    """The parts of a topic key expression whose topic has `topic_depth` chunks; None
    if it is not of that form."""
    parts = str(key).split("/")
    if len(parts) != topic_depth + 3 or not parts[0].isdigit():
        return None
    return TopicKey(int(parts[0]), "/" + "/".join(parts[1:-2]), parts[-2], parts[-1])


@dataclass(frozen=True)
class Qos:
    reliability: int = RELIABLE
    durability: int = VOLATILE
    history: int = KEEP_LAST
    depth: int = 10  # rclcpp's and rclpy's usual `create_publisher(..., 10)`

    def chunk(self) -> str:
        """`qos_to_keyexpr`: `<rel>:<dur>:<hist>,<depth>:<deadline>:<lifespan>:<liveliness>`."""
        reliability = "" if self.reliability == RELIABLE else str(self.reliability)
        durability = "" if self.durability == VOLATILE else str(self.durability)
        history = "" if self.history == KEEP_LAST else str(self.history)
        depth = "" if self.depth == DEFAULT_DEPTH else str(self.depth)
        # deadline, lifespan (sec,nsec) and liveliness (kind,sec,nsec) at their defaults
        return f"{reliability}:{durability}:{history},{depth}:,:,:,,"


def parse_qos(chunk: str) -> Optional[Qos]:
    """The reliability, durability and history of a QoS chunk, None if malformed
    (`keyexpr_to_qos`: six `:` fields, history with two `,` parts)."""
    parts = chunk.split(":")
    if len(parts) < 6:
        return None
    history = parts[2].split(",")
    if len(history) < 2:
        return None
    try:
        return Qos(
            int(parts[0]) if parts[0] else RELIABLE,
            int(parts[1]) if parts[1] else VOLATILE,
            int(history[0]) if history[0] else KEEP_LAST,
            int(history[1]) if history[1] else DEFAULT_DEPTH,
        )
    except ValueError:
        return None


@dataclass(frozen=True)
class Entity:
    """One entity of the ROS graph, as its liveliness token names it."""

    domain: int
    zid: str  # the zenoh session's id, as zenoh prints it
    nid: int  # the node's id within its context
    eid: int  # this entity's id within its context (a node's own is its nid)
    kind: str  # NN, MP, MS, SS, SC
    namespace: str  # "/" or "/a/b"
    node: str
    enclave: str = "/"
    topic: Optional[str] = None  # fully qualified, "/a/b/topic"
    dds_type: Optional[str] = None
    type_hash: Optional[str] = None
    qos: str = ""

    def token(self) -> str:
        parts = [
            ADMIN_SPACE,
            str(self.domain),
            self.zid,
            str(self.nid),
            str(self.eid),
            self.kind,
            mangle(self.enclave),
            mangle(self.namespace),
            mangle(self.node),
        ]
        if self.kind != NODE:
            parts += [mangle(self.topic), self.dds_type, self.type_hash, self.qos]
        return "/".join(parts)

    def gid(self) -> bytes:
        return gid_of(self.token())


def parse_token(key: str) -> Optional[Entity]:
    """`Entity::make(keyexpr)`: the entity a liveliness token names, None if it is not
    one (too few parts, an empty part, another admin space or entity kind)."""
    parts = str(key).split("/")
    if len(parts) < 9 or any(not p for p in parts) or parts[0] != ADMIN_SPACE:
        return None
    kind = parts[5]
    if kind not in ENTITY_KINDS or not parts[1].isdigit():
        return None
    if not (parts[3].isdigit() and parts[4].isdigit()):
        return None
    common = dict(
        domain=int(parts[1]),
        zid=parts[2],
        nid=int(parts[3]),
        eid=int(parts[4]),
        kind=kind,
        enclave=demangle(parts[6]),
        namespace=demangle(parts[7]),
        node=demangle(parts[8]),
    )
    if kind == NODE:
        return Entity(**common)
    if len(parts) < 13:
        return None
    return Entity(
        **common,
        topic=demangle(parts[9]),
        dds_type=parts[10],
        type_hash=parts[11],
        qos="/".join(parts[12:]),
    )


def gid_of(token: str) -> bytes:
    """The entity's GID: XXH3-128 of its token, low 64 bits then high 64, each little endian
    (rmw_zenoh's memcpy of the hash's `low64`, then `high64`, on a little-endian host)."""
    import xxhash  # only the ROS 2 face needs it (the `ros2` extra)

    return xxhash.xxh3_128_intdigest(token.encode()).to_bytes(16, "little")


def liveliness_all(domain: int) -> str:
    """What a graph cache subscribes to: every token of the domain."""
    return f"{ADMIN_SPACE}/{domain}/**"


# ---- attachment --------------------------------------------------------------------------

_ATTACHMENT = struct.Struct("<qqB16s")
ATTACHMENT_SIZE = _ATTACHMENT.size  # 33


def encode_attachment(sequence_number: int, source_timestamp_ns: int, gid: bytes) -> bytes:
    if len(gid) != GID_SIZE:
        raise ValueError(f"a GID is {GID_SIZE} bytes, not {len(gid)}")
    return _ATTACHMENT.pack(sequence_number, source_timestamp_ns, GID_SIZE, gid)


@dataclass(frozen=True)
class Attachment:
    sequence_number: int
    source_timestamp_ns: int
    gid: bytes


def decode_attachment(data) -> Optional[Attachment]:
    """The attachment's fields, None if it is not rmw_zenoh's layout."""
    if data is None or len(data) != ATTACHMENT_SIZE:
        return None
    seq, stamp, length, gid = _ATTACHMENT.unpack(bytes(data))
    if length != GID_SIZE:
        return None
    return Attachment(seq, stamp, gid)
