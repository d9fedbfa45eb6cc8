"""The ROS 2 message types of the ROS 2 face (docs/ros2.md): names, definitions, hashes.

Every type is named three ways: its ROS name (`geometry_msgs/msg/Twist`), the DDS name
rmw_zenoh puts in key expressions (`geometry_msgs::msg::dds_::Twist_`), and its RIHS01
type hash, the sha256 of its type description as rosidl computes it
(REP 2011). The hashes are constants here, so no process needs a ROS installation or a
message library; tests/test_ros2_types.py recomputes each of them from the definitions
below with `rosbags` (and `swarm_interfaces/msg/Neighbors` also with zenoh-ros2-sdk's
independent implementation).

The definitions are what a recording's `ros2msg` schemas hold: the type's own .msg text,
then each type it uses after a line of 80 `=` and `MSG: <type>`, as rosbag2 writes them.
"""

from __future__ import annotations

from dataclasses import dataclass

# The one message no standard package has: an agent's measurement of its neighbours, with
# their ids (docs/ros2.md, "Why a package of our own"). examples/ros2_interfaces/ holds it
# as a colcon package; its text here must stay the same as that file's (a test checks).
NEIGHBORS_MSG = """\
# One agent's measurement of its neighbours, in the agent's own body frame
# (REP 103: x forward, y left, metres). Published by the bridge on
# /<ns>/agent_<id>/neighbors at every control tick.
std_msgs/Header header     # stamp: plant time of the measurement; frame_id: agent_<id>
uint64 seq                 # the bridge's control tick that measured it
uint32[] ids               # the neighbours measured, in the order of rel
geometry_msgs/Point[] rel  # p_neighbour - p_self in the body frame (z = 0)
uint32[] unseen            # neighbours out of sensor range at this measurement
"""

# Peer mode's two (docs/ros2.md, "Peer mode"): no standard message carries a sender's id
# with its estimate, nor a fix with its tick and an exact heading (a PoseStamped's
# quaternion would not give the heading back bit for bit).
PEER_STATE_MSG = """\
# One agent's broadcast of itself in peer mode (exchange: peer), in the world frame.
# Published by the agent on /<ns>/agent_<id>/peer at every tick it has a fix; the
# bridge's channel hands it, unchanged, to each child of the sender on
# /<ns>/agent_<child>/heard (or, peer_carriage: direct, the children subscribe to it).
std_msgs/Header header        # stamp: plant time of the fix it carries; frame_id: map
uint32 id                     # the sender
uint64 seq                    # the sender's tick (lockstep: the bridge's tick)
geometry_msgs/Point position  # the sender's estimated position, world frame (z = 0)
"""
LOCALISATION_MSG = """\
# An agent's own localisation in peer mode (exchange: peer): its estimated position and
# the heading of its own frame, errors included, in the world frame. Published by the
# bridge on /<ns>/agent_<id>/loc at every control tick, in place of neighbors.
std_msgs/Header header        # stamp: plant time of the fix; frame_id: map
uint64 seq                    # the bridge's control tick of the fix
geometry_msgs/Point position  # the agent's estimated position, world frame (z = 0)
float64 heading               # the estimated orientation of its own frame (rad; world -> own frame: a rotation by -heading)
"""

_TIME = "int32 sec\nuint32 nanosec\n"
_HEADER = "builtin_interfaces/Time stamp\nstring frame_id\n"
_POINT = "float64 x\nfloat64 y\nfloat64 z\n"
_VECTOR3 = "float64 x\nfloat64 y\nfloat64 z\n"
_QUATERNION = "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n"
_POSE = "Point position\nQuaternion orientation\n"
_SEPARATOR = "=" * 80 + "\n"


@dataclass(frozen=True)
class RosType:
    name: str  # e.g. geometry_msgs/msg/Twist
    hash: str  # RIHS01_<sha256 hex>
    msg: str  # the type's own .msg text
    uses: tuple[tuple[str, str], ...] = ()  # (pkg/Type, .msg text) of every type it uses

    @property
    def dds_name(self) -> str:
        """`pkg::msg::dds_::Type_`, the type chunk of rmw_zenoh's key expressions."""
        package, kind, base = self.name.split("/")
        return f"{package}::{kind}::dds_::{base}_"

    @property
    def schema_name(self) -> str:
        return self.name

    def schema_text(self) -> str:
        """The `ros2msg` schema of an MCAP channel of this type (rosbag2's layout)."""
        parts = [self.msg]
        for used, text in self.uses:
            parts.append(f"{_SEPARATOR}MSG: {used}\n{text}")
        return "".join(parts)


TWIST = RosType(
    "geometry_msgs/msg/Twist",
    "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a",
    "Vector3  linear\nVector3  angular\n",
    (("geometry_msgs/Vector3", _VECTOR3),),
)
CLOCK = RosType(
    "rosgraph_msgs/msg/Clock",
    "RIHS01_692f7a66e93a3c83e71765d033b60349ba68023a8c689a79e48078bcb5c58564",
    "builtin_interfaces/Time clock\n",
    (("builtin_interfaces/Time", _TIME),),
)
POSE_ARRAY = RosType(
    "geometry_msgs/msg/PoseArray",
    "RIHS01_af0cc36d190e104d546d168d6b39df04fa4b4ccecf59cb4c9ed328d3d5004aa0",
    "std_msgs/Header header\nPose[] poses\n",
    (
        ("std_msgs/Header", _HEADER),
        ("builtin_interfaces/Time", _TIME),
        ("geometry_msgs/Pose", _POSE),
        ("geometry_msgs/Point", _POINT),
        ("geometry_msgs/Quaternion", _QUATERNION),
    ),
)
NEIGHBORS = RosType(
    "swarm_interfaces/msg/Neighbors",
    "RIHS01_3959b6d6658821856bb468b7d0bd11cd4303d6d66efe2d9a54c5fea5837c99a2",
    NEIGHBORS_MSG,
    (
        ("std_msgs/Header", _HEADER),
        ("builtin_interfaces/Time", _TIME),
        ("geometry_msgs/Point", _POINT),
    ),
)

_STAMPED_POINT = (
    ("std_msgs/Header", _HEADER),
    ("builtin_interfaces/Time", _TIME),
    ("geometry_msgs/Point", _POINT),
)
PEER_STATE = RosType(
    "swarm_interfaces/msg/PeerState",
    "RIHS01_213579db0e497b5ea29ab627791663ac82f404a0deaf02602928ae0b5bdd6ca2",
    PEER_STATE_MSG,
    _STAMPED_POINT,
)
LOCALISATION = RosType(
    "swarm_interfaces/msg/Localisation",
    "RIHS01_84e0a3490e0e93ed21cde0a7f048c4a688057458adb5b87d281afdc9ec7d9b32",
    LOCALISATION_MSG,
    _STAMPED_POINT,
)

TYPES = {t.name: t for t in (TWIST, CLOCK, POSE_ARRAY, NEIGHBORS, PEER_STATE, LOCALISATION)}
# the package's own, with their .msg files in examples/ros2_interfaces/swarm_interfaces/msg/
OWN_TYPES = (NEIGHBORS, PEER_STATE, LOCALISATION)


def type_of_dds_name(dds_name: str) -> str:
    """`pkg::msg::dds_::Type_` -> `pkg/msg/Type` (the name a user reads), as given if
    it is not of that form."""
    parts = dds_name.split("::")
    if len(parts) == 4 and parts[2] == "dds_" and parts[3].endswith("_"):
        return f"{parts[0]}/{parts[1]}/{parts[3][:-1]}"
    return dds_name
