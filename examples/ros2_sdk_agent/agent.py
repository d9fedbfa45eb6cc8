"""A formation agent written with zenoh-ros2-sdk only: a ROS 2 node without ROS 2.

It imports nothing of `swarm`: it speaks the ROS 2 face of docs/ros2.md through
zenoh-ros2-sdk (PyPI), a pure-Python ROS 2 client over zenoh meant to interoperate with
rmw_zenoh nodes. Its message definitions come from ./messages (the SDK would otherwise
try to download them).

    swarm up configs/paper-fig1.yaml --ros2 --lockstep --until-converged --record run.mcap \
        --agent-cmd-for 4,5,6='python examples/ros2_sdk_agent/agent.py --id {id} \
        --namespace {ros_namespace} --connect {connect} --config {config} --lockstep {lockstep}'

The node: namespace /<ns>/agent_<id>; subscribes to `neighbors` (swarm_interfaces/msg/
Neighbors, its body frame) and, in lockstep, `/clock`; publishes `cmd_vel`
(geometry_msgs/msg/Twist, body frame: linear.x forward, linear.y left). In lockstep it
answers each /clock with one Twist, computed from the measurement stamped with that
time (the SDK runs each subscription's callback on a thread of its own, so the tick may
come first: it waits a little for its measurement). On the wall clock it ticks on each
new measurement, at most once per quarter period (a burst's newest is used by the next
tick), and commands zero once its measurement is older than stale_after.
"""

import argparse
import json
import math
import signal
import threading
import time
from pathlib import Path

from zenoh_ros2_sdk import ROS2Publisher, ROS2Subscriber, get_message_class, get_registry

HERE = Path(__file__).resolve().parent
MEASUREMENT_WAIT_S = 1.0  # lockstep: how long a /clock waits for its tick's measurement
p = argparse.ArgumentParser()
for flag in ("--id", "--namespace", "--connect", "--config"):
    p.add_argument(flag, required=True)
p.add_argument("--lockstep", default="false")
args = p.parse_args()
me, lockstep, cfg = int(args.id), args.lockstep == "true", json.load(open(args.config))
host, port = args.connect.removeprefix("tcp/").rsplit(":", 1)
host = host.strip("[]")
get_registry(str(HERE / "messages"))  # before anything asks the registry for a type

# ---- role and law (docs/protocol.md, "The law"), in the order of swarm's own agent ----
K, kappa, v_max, stale_after = cfg["K"], cfg["kappa"], cfg["v_max"], cfg["stale_after"]
period = 1.0 / cfg["rate_hz"]
tris, target = cfg["triangles"], cfg.get("target")


def length(a, b):
    return math.dist(target[str(a)], target[str(b)]) if target else cfg["d"]


parents, lengths, area = (), (), 0.0
if me == tris[0][1]:
    parents, lengths = (tris[0][0],), (length(me, tris[0][0]),)
for i, j, k in tris:
    if k == me:
        parents, lengths = (i, j), (length(k, i), length(k, j))
        area = math.sqrt(3) / 4 * cfg["d"] ** 2
        if target:
            (ix, iy), (jx, jy), (kx, ky) = (target[str(a)] for a in (i, j, k))
            area = 0.5 * ((jx - ix) * (ky - iy) - (jy - iy) * (kx - ix))


def law(rel):
    if not parents:
        return 0.0, 0.0
    ix, iy = rel[parents[0]]
    if len(parents) == 1:
        e = ix * ix + iy * iy - lengths[0] ** 2
        ux, uy = kappa * e * ix, kappa * e * iy
    else:
        jx, jy = rel[parents[1]]
        e_i = ix * ix + iy * iy - lengths[0] ** 2
        e_j = jx * jx + jy * jy - lengths[1] ** 2
        z = 0.5 * K * (0.5 * (ix * jy - iy * jx) - area)
        wx, wy = jx - ix, jy - iy
        ux = kappa * (e_i * ix + e_j * jx + z * wy)
        uy = kappa * (e_i * iy + e_j * jy - z * wx)
    if v_max is not None:
        speed = math.hypot(ux, uy)
        if speed > v_max:
            ux, uy = ux * (v_max / speed), uy * (v_max / speed)
    return ux, uy


# ---- the node ----
held, held_at = None, 0.0  # the newest measurement: (t, seq, rel), and when it came (wall)
last_tick = None  # lockstep: the newest /clock time
lock = threading.Condition()
stop = threading.Event()
news = threading.Event()  # wall clock: a measurement came since the last tick


def held_stale():
    """The held measurement is too old: by the bridge's clock in lockstep, ours on the wall."""
    if held is None:
        return False
    if lockstep:
        return last_tick is not None and last_tick - held[0] > stale_after
    return time.monotonic() - held_at > stale_after


def stamp(time_msg):
    return time_msg.sec + time_msg.nanosec / 1e9


def on_neighbors(msg):
    global held, held_at
    try:
        rel = {int(a): (float(p.x), float(p.y)) for a, p in zip(msg.ids, msg.rel)}
        m = (stamp(msg.header.stamp), int(msg.seq), rel)
    except (TypeError, ValueError):
        return
    if not all(a in rel or a in msg.unseen for a in parents):
        return  # lacks a neighbour the law needs: dropped, the held one stays
    with lock:
        # the newest one; a lower seq only once the held one is stale
        if held is None or m[1] > held[1] or held_stale():
            held, held_at = m, time.monotonic()
        lock.notify_all()
    news.set()


def answer(now_t=None):
    """One Twist from the held measurement: fresh by plant time `now_t` (lockstep), or by
    its age on our clock (wall clock)."""
    with lock:
        m = held
        fresh = m is not None and (
            abs(now_t - m[0]) <= stale_after + 1e-9 if lockstep else not held_stale()
        )
    ux, uy = law(m[2]) if fresh and all(a in m[2] for a in parents) else (0.0, 0.0)
    cmd.publish(linear=Vector3(x=ux, y=uy, z=0.0), angular=Vector3(x=0.0, y=0.0, z=0.0))


def on_clock(msg):
    global held, last_tick
    t = stamp(msg.clock)
    with lock:
        last_tick = t
        if held is not None and t < held[0] - 1e-9:
            held = None  # a clock before the held measurement: a new bridge's
        # The tick's measurement came before its /clock on the link, but the SDK hands each
        # subscription its own callback thread, so it may not have been read yet. Waiting
        # only 0.2 s of wall time made a busy moment a different run: the first neighbors
        # callback ran late, tick 0 was answered with no measurement (zero), and the
        # recording differed from ours (CI, twice). Wait up to MEASUREMENT_WAIT_S, under
        # the bridge's 2 s lockstep timeout: only a tick whose measurement was never sent
        # (a dropped one, with faults) waits it out.
        lock.wait_for(
            lambda: held is not None and held[0] >= t - 1e-9, timeout=MEASUREMENT_WAIT_S
        )
    answer(t)


ns = args.namespace.rstrip("/")  # the SDK takes fully qualified topic names
common = dict(router_ip=host, router_port=int(port), namespace=ns, node_name="sdk_agent")
subs = []
if lockstep:
    subs.append(ROS2Subscriber("/clock", "rosgraph_msgs/msg/Clock", on_clock, **common))
cmd = ROS2Publisher(f"{ns}/cmd_vel", "geometry_msgs/msg/Twist", **common)
Vector3 = get_message_class("geometry_msgs/msg/Vector3")
# last: the bridge takes the agent as ready once this subscription is in the graph
subs.append(ROS2Subscriber(f"{ns}/neighbors", "swarm_interfaces/msg/Neighbors", on_neighbors, **common))

signal.signal(signal.SIGTERM, lambda *_: stop.set())
signal.signal(signal.SIGINT, lambda *_: stop.set())
last_act = -math.inf
while not stop.is_set():
    if lockstep:
        stop.wait(0.1)
    elif news.wait(0.05):
        # at most one tick per quarter period: a burst's newest is used by the next one
        time.sleep(max(0.0, last_act + period / 4 - time.monotonic()))
        news.clear()
        last_act = time.monotonic()
        answer()
    elif held_stale():
        answer()  # stale: command zero until measurements return
for sub in subs:
    sub.close()
cmd.close()
