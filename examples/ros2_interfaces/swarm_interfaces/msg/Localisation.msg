# An agent's own localisation in peer mode (exchange: peer): its estimated position and
# the heading of its own frame, errors included, in the world frame. Published by the
# bridge on /<ns>/agent_<id>/loc at every control tick, in place of neighbors.
std_msgs/Header header        # stamp: plant time of the fix; frame_id: map
uint64 seq                    # the bridge's control tick of the fix
geometry_msgs/Point position  # the agent's estimated position, world frame (z = 0)
float64 heading               # the estimated orientation of its own frame (rad; world -> own frame: a rotation by -heading)
