"""A node that gets the ROS 2 face wrong, then becomes agent `--id` (tests/test_ros2_network.py).

    python tests/ros2_rogue.py CONNECT RUN ID -- swarm agent ...

Before it runs the command after `--`, it connects to the bridge and, on agent ID's
cmd_vel: declares a publisher token of another type hash, puts a sample of another type
(geometry_msgs/msg/Vector3) and a payload that is not CDR of a Twist.
"""

import json
import os
import sys
import time

import zenoh

from swarm.runtime import ros2_wire
from swarm.runtime.ros2_face import Ros2Names
from swarm.runtime.ros2_types import TWIST

connect, run, agent = sys.argv[1], sys.argv[2], int(sys.argv[3])
command = sys.argv[sys.argv.index("--") + 1 :]
names = Ros2Names(run)
conf = zenoh.Config()
conf.insert_json5("mode", '"client"')
conf.insert_json5("connect/endpoints", json.dumps([connect]))
session = zenoh.open(conf)
time.sleep(0.5)  # the bridge's subscriptions reach this session first
zid = str(session.info.zid())
topic = names.cmd_vel(agent)
other_hash = "RIHS01_" + "ab" * 32
token = ros2_wire.Entity(
    0,
    zid,
    0,
    1,
    "MP",
    names.agent_namespace(agent),
    "rogue",
    topic=topic,
    dds_type=TWIST.dds_name,
    type_hash=other_hash,
    qos=ros2_wire.Qos().chunk(),
).token()
live = session.liveliness().declare_token(token)
vector3 = ros2_wire.topic_key(0, topic, "geometry_msgs::msg::dds_::Vector3_", "RIHS01_" + "cd" * 32)
session.put(vector3, b"\x00\x01\x00\x00" + bytes(24))
session.put(names.cmd_key(agent), b"\x00\x01\x00\x00garbage")
time.sleep(1.0)
live.undeclare()
session.close()
os.execvp(command[0], command)
