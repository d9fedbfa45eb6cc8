# One agent's broadcast of itself in peer mode (exchange: peer), in the world frame.
# Published by the agent on /<ns>/agent_<id>/peer at every tick it has a fix; the
# bridge's channel hands it, unchanged, to each child of the sender on
# /<ns>/agent_<child>/heard (or, peer_carriage: direct, the children subscribe to it).
std_msgs/Header header        # stamp: plant time of the fix it carries; frame_id: map
uint32 id                     # the sender
uint64 seq                    # the sender's tick (lockstep: the bridge's tick)
geometry_msgs/Point position  # the sender's estimated position, world frame (z = 0)
