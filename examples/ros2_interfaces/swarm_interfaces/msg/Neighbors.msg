# One agent's measurement of its neighbours, in the agent's own body frame
# (REP 103: x forward, y left, metres). Published by the bridge on
# /<ns>/agent_<id>/neighbors at every control tick.
std_msgs/Header header     # stamp: plant time of the measurement; frame_id: agent_<id>
uint64 seq                 # the bridge's control tick that measured it
uint32[] ids               # the neighbours measured, in the order of rel
geometry_msgs/Point[] rel  # p_neighbour - p_self in the body frame (z = 0)
uint32[] unseen            # neighbours out of sensor range at this measurement
