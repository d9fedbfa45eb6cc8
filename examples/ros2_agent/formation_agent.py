"""A formation agent as a plain rclpy node: the code a team would fly, on the ROS 2 face.

NOT RUN HERE: no ROS 2 distribution installs on the machines this project is tested on.
The same wire was checked only through independent implementations (docs/ros2.md,
"What was and was not verified"). Needs ROS 2 (Jazzy or Kilted), rmw_zenoh_cpp, and the
swarm_interfaces package of examples/ros2_interfaces built with colcon:

    cd examples/ros2_interfaces && colcon build && source install/setup.bash
    swarm up configs/paper-fig1.yaml --ros2 --lockstep --until-converged --record run.mcap \
      --agent-cmd-for 4,5,6='python3 examples/ros2_agent/formation_agent.py --connect {connect} \
      --ros-args -r __ns:={ros_namespace} -p use_sim_time:=true -p id:={id} \
      -p config:={config} -p lockstep:={lockstep}'

Topics (relative, so the namespace /<ns>/agent_<id> places them): `neighbors`
(swarm_interfaces/msg/Neighbors, body frame, REP 103) in, `cmd_vel`
(geometry_msgs/msg/Twist, body frame) out, and `/clock` in lockstep: each /clock is
answered with exactly one Twist, computed from the measurement stamped with that time.
On the wall clock (`-p lockstep:=false`) it ticks on a new measurement at most once per
quarter period, and commands zero once its measurement is older than stale_after.
"""

import json
import math
import os
import sys
import time


def _point_rmw_at(argv):
    """`--connect ENDPOINT` (before --ros-args): rmw_zenoh's session connects there. It reads
    ZENOH_CONFIG_OVERRIDE when rcl initialises, so this runs before rclpy is imported."""
    if "--connect" in argv:
        at = argv.index("--connect")
        endpoint = argv[at + 1]
        del argv[at : at + 2]
        os.environ.setdefault("RMW_IMPLEMENTATION", "rmw_zenoh_cpp")
        os.environ.setdefault(
            "ZENOH_CONFIG_OVERRIDE",
            f'connect/endpoints=["{endpoint}"];scouting/multicast/enabled=false',
        )
        os.environ.setdefault("ZENOH_ROUTER_CHECK_ATTEMPTS", "-1")  # the bridge is a peer


_point_rmw_at(sys.argv)

import rclpy  # noqa: E402
from geometry_msgs.msg import Twist  # noqa: E402
from rclpy.clock import Clock, ClockType  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rosgraph_msgs.msg import Clock as ClockMsg  # noqa: E402
from swarm_interfaces.msg import Neighbors  # noqa: E402


def stamp(t):
    return t.sec + t.nanosec / 1e9


class FormationAgent(Node):
    def __init__(self):
        super().__init__("formation_agent")
        me = self.declare_parameter("id", 0).value
        cfg = json.load(open(self.declare_parameter("config", "").value))
        self.lockstep = str(self.declare_parameter("lockstep", "true").value).lower() == "true"
        self.K, self.kappa, self.v_max = cfg["K"], cfg["kappa"], cfg["v_max"]
        self.stale_after = cfg["stale_after"]
        tris, d = cfg["triangles"], cfg["d"]
        self.parents, self.lengths, self.area = (), (), 0.0  # the leader's: no law
        if me == tris[0][1]:
            self.parents, self.lengths = (tris[0][0],), (d,)
        for i, j, k in tris:
            if k == me:
                self.parents, self.lengths = (i, j), (d, d)
                self.area = math.sqrt(3) / 4 * d**2
        self.held = None  # (t, seq, rel)
        self.last_tick = None  # lockstep: the newest /clock time
        self.pending = None  # lockstep: the /clock time still to answer
        self.pub = self.create_publisher(Twist, "cmd_vel", 10)
        self.period = 1.0 / cfg["rate_hz"]
        self.news, self.held_at, self.last_act = False, 0.0, -math.inf  # wall clock
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        if not self.lockstep:  # ticks: at most one per quarter period (checked in on_wall_tick)
            self.create_timer(self.period / 8, self.on_wall_tick, clock=steady)
        if self.lockstep:
            self.create_subscription(ClockMsg, "/clock", self.on_clock, 10)
            # a measurement lost to a fault must not hold the tick: answer after 50 ms anyway
            self.create_timer(0.05, self.on_wall_timer, clock=steady)
        self.create_subscription(Neighbors, "neighbors", self.on_neighbors, 10)  # last: ready

    def law(self, rel):
        if not self.parents or any(p not in rel for p in self.parents):
            return 0.0, 0.0
        ix, iy = rel[self.parents[0]]
        if len(self.parents) == 1:
            e = ix * ix + iy * iy - self.lengths[0] ** 2
            ux, uy = self.kappa * e * ix, self.kappa * e * iy
        else:
            jx, jy = rel[self.parents[1]]
            e_i = ix * ix + iy * iy - self.lengths[0] ** 2
            e_j = jx * jx + jy * jy - self.lengths[1] ** 2
            z = 0.5 * self.K * (0.5 * (ix * jy - iy * jx) - self.area)
            wx, wy = jx - ix, jy - iy
            ux = self.kappa * (e_i * ix + e_j * jx + z * wy)
            uy = self.kappa * (e_i * iy + e_j * jy - z * wx)
        if self.v_max is not None and math.hypot(ux, uy) > self.v_max:
            scale = self.v_max / math.hypot(ux, uy)
            ux, uy = ux * scale, uy * scale
        return ux, uy

    def answer(self, now_t):
        fresh = self.held is not None and abs(now_t - self.held[0]) <= self.stale_after + 1e-9
        ux, uy = self.law(self.held[2]) if fresh else (0.0, 0.0)
        msg = Twist()
        msg.linear.x, msg.linear.y = ux, uy  # body frame: x forward, y left
        self.pub.publish(msg)

    def on_neighbors(self, msg):
        m = (stamp(msg.header.stamp), msg.seq, {int(a): (p.x, p.y) for a, p in zip(msg.ids, msg.rel)})
        if any(p not in m[2] and p not in msg.unseen for p in self.parents):
            return  # lacks a neighbour the law needs: dropped, the held one stays
        held, last = self.held, self.last_tick
        # the newest; a lower seq only once the held one is stale
        if self.lockstep:
            stale = held is not None and last is not None and last - held[0] > self.stale_after
        else:  # by its age on our clock
            stale = held is not None and time.monotonic() - self.held_at > self.stale_after
        if held is None or m[1] > held[1] or stale:
            self.held, self.held_at = m, time.monotonic()
        if not self.lockstep:
            self.news = True  # the next tick uses the newest
        elif self.pending is not None and m[0] >= self.pending - 1e-9:
            t, self.pending = self.pending, None
            self.answer(t)

    def on_clock(self, msg):
        t = stamp(msg.clock)
        self.last_tick = t
        if self.held is not None and t < self.held[0] - 1e-9:
            self.held = None  # a clock before the held measurement: a new bridge's
        if self.held is not None and self.held[0] >= t - 1e-9:
            self.answer(t)
        else:
            self.pending = t  # its measurement comes next (callbacks need not keep the order)

    def on_wall_timer(self):
        if self.pending is not None:
            t, self.pending = self.pending, None
            self.answer(t)

    def on_wall_tick(self):
        """Wall clock: a tick on news, a quarter period after the last at the soonest;
        zero once the held measurement is older than stale_after."""
        now = time.monotonic()
        stale = self.held is not None and now - self.held_at > self.stale_after
        if self.news and now >= self.last_act + self.period / 4:
            self.news, self.last_act = False, now
        elif not (stale and now >= self.last_act + 0.1):  # stale: zero every 0.1 s
            return
        else:
            self.last_act = now
        ux, uy = (0.0, 0.0) if stale else self.law(self.held[2])
        msg = Twist()
        msg.linear.x, msg.linear.y = ux, uy
        self.pub.publish(msg)


def main():
    rclpy.init(args=sys.argv)
    node = FormationAgent()
    try:
        rclpy.spin(node)
    except KeyboardInterrupt:
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
