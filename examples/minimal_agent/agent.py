"""A formation agent written from docs/protocol.md alone: zenoh, json and the standard library.

    python agent.py --id 4 --run RUN --connect tcp/127.0.0.1:PORT --config run.config.json --lockstep true
    (--zenoh-config {zenoh_config}: the session config of the run, with this agent's identity
    in a --secure run)
"""
import argparse
import json
import math
import signal
import sys
import threading
import time

import zenoh

p = argparse.ArgumentParser()
for flag in ("--id", "--run", "--connect", "--config"):
    p.add_argument(flag, required=True)
p.add_argument("--lockstep", default="false")
p.add_argument("--zenoh-config", default=None)
args = p.parse_args()
me, lockstep, cfg = int(args.id), args.lockstep == "true", json.load(open(args.config))
K, kappa, v_max, stale_after = cfg["K"], cfg.get("kappa", 1.0), cfg.get("v_max"), cfg.get("stale_after", 0.2)
period = 1.0 / cfg.get("rate_hz", 50.0)
LAW = cfg.get("law", "hierarchical")
if LAW not in ("hierarchical", "distance_only"):  # never run a law it does not implement
    sys.exit(f"error: law {LAW!r}: this agent implements hierarchical and distance_only")
peer = cfg.get("exchange") == "peer"  # docs/protocol.md, "Peer mode": own fix in, broadcasts between agents
direct = peer and cfg.get("peer_carriage") == "direct"

# ---- role and law (docs/protocol.md, "The law") ----
tris, target = cfg["triangles"], cfg.get("target")
def length(a, b):
    return math.dist(target[str(a)], target[str(b)]) if target else cfg["d"]
parents, lengths, area = (), (), 0.0
if me == tris[0][1]: parents, lengths = (tris[0][0],), (length(me, tris[0][0]),)
for i, j, k in tris:
    if k == me:
        parents, lengths, area = (i, j), (length(k, i), length(k, j)), math.sqrt(3) / 4 * cfg["d"] ** 2
        if target:
            (ix, iy), (jx, jy), (kx, ky) = (target[str(a)] for a in (i, j, k))
            area = 0.5 * ((jx - ix) * (ky - iy) - (jy - iy) * (kx - ix))

def law(rel):
    if not parents: return 0.0, 0.0
    ix, iy = rel[str(parents[0])]
    e_i = ix * ix + iy * iy - lengths[0] ** 2
    ux, uy = e_i * ix, e_i * iy
    if len(parents) == 2:
        jx, jy = rel[str(parents[1])]
        z = K / 2 * (0.5 * (ix * jy - iy * jx) - area) if LAW == "hierarchical" else 0.0
        e_j = jx * jx + jy * jy - lengths[1] ** 2
        ux, uy = ux + e_j * jx + z * (jy - iy), uy + e_j * jy - z * (jx - ix)  # - z J (r_j - r_i)
    ux, uy, speed = kappa * ux, kappa * uy, kappa * math.hypot(ux, uy)
    scale = v_max / speed if v_max is not None and speed > v_max else 1.0
    return ux * scale, uy * scale

# ---- measurements, ticks, statuses ----
stats = dict(ticks=0, overruns=0, late_ticks=0, max_lateness_us=0.0, stale_ticks=0, waiting_ticks=0,
             malformed=0, received=0, sent=0)
held, held_at, pending, last_t, stop = None, 0.0, [], 0.0, False
lock, wake = threading.Lock(), threading.Event()
def no_constant(name):  # Python's json reads NaN and Infinity by default; the protocol has none
    raise ValueError(name)
def count(x): return type(x) is int and 0 <= x <= 2**53  # not True, not 1.0, not beyond 2^53
def number(x, low=-1e9): return type(x) in (int, float) and low <= x <= 1e9
def parse_sense(payload):  # the message, or None if it must be dropped ("The version rule")
    if peer: return parse_loc(payload)
    try:
        m = json.loads(payload, parse_constant=no_constant)
        ok = (set(m) == {"v", "seq", "t", "rel"} and m["v"] == 1 and count(m["seq"]) and number(m["t"], 0.0)
              and all(str(a) in m["rel"] for a in parents)
              and all(len(v) == 2 and all(number(x) for x in v) for v in m["rel"].values()))
        return m if ok else None
    except (ValueError, TypeError, AttributeError, KeyError):
        return None
def parse_loc(payload):  # peer mode's Loc: {v, seq, t, p, heading}, the numbers as Sense's
    try:
        m = json.loads(payload, parse_constant=no_constant)
        ok = (set(m) == {"v", "seq", "t", "p", "heading"} and m["v"] == 1 and count(m["seq"]) and number(m["t"], 0.0)
              and len(m["p"]) == 2 and all(number(x) for x in (*m["p"], m["heading"])))
        return m if ok else None
    except (ValueError, TypeError, AttributeError, KeyError):
        return None
def parse_peer(payload):  # a broadcast, or None; an id is a JSON integer: never true, 3.0 or "3"
    try:
        m = json.loads(payload, parse_constant=no_constant)
        ok = (set(m) == {"v", "id", "seq", "t", "p"} and m["v"] == 1 and type(m["id"]) is int and count(m["seq"])
              and number(m["t"], 0.0) and len(m["p"]) == 2 and all(number(x) for x in m["p"]))
        return m if ok else None
    except (ValueError, TypeError, AttributeError, KeyError):
        return None
heard, later, early = {}, [], []  # parent id -> newest broadcast; lockstep: broadcasts for later ticks
def hear(payloads, now, tick=None):  # newest seq per parent, each neighbour's staleness on its own
    global later
    todo, later = later, []
    for payload in payloads:
        m = parse_peer(payload)
        if m is None: stats["malformed"] += 1; continue
        todo.append(m)
    for m in todo:
        if tick is not None and m["seq"] >= tick: later.append(m); continue  # answers its own tick
        if m["id"] not in parents: continue
        old = heard.get(m["id"])
        if old is None or m["seq"] > old["seq"] or not fresh(old, now): heard[m["id"]] = m
def fresh(m, now): return m is not None and -1e-9 <= now - m["t"] <= stale_after + 1e-9
def peer_rel(now):  # parents relative to me, in my frame as my heading estimate gives it
    x, y = held["p"]; c, s = math.cos(held["heading"]), math.sin(held["heading"])
    rel = {}
    for a in parents:
        m = heard.get(a)
        if not fresh(m, now): return None
        dx, dy = m["p"][0] - x, m["p"][1] - y
        rel[str(a)] = (c * dx + s * dy, -s * dx + c * dy)
    return rel
def age(now, plant_now=None):
    if held is None: return math.inf
    if plant_now is None: return now - held_at
    return math.inf if plant_now < held["t"] - 1e-9 else plant_now - held["t"]  # earlier: a new bridge
def offer(m, now, plant_now=None):  # keep the newest; a lower seq only once the held one is stale
    global held, held_at
    if m is None: stats["malformed"] += 1; return
    if held is not None and m["seq"] <= held["seq"] and age(now, plant_now) <= stale_after: return
    held, held_at = m, now
    stats["received"] += 1
def act(seq, t, a):
    global last_t
    stats["ticks"] += 1; last_t = t
    rel = None
    if peer:
        with lock: got = early[:]; early.clear()
        hear(got, t if lockstep else (held["t"] + a if held else math.inf), seq if lockstep else None)
        if held is not None:  # broadcast myself before the command
            peer_pub.put(json.dumps({"v": 1, "id": me, "seq": seq, "t": held["t"], "p": held["p"]}))
            rel = peer_rel(t if lockstep else held["t"] + a)
    elif held is not None: rel = held["rel"]
    if held is None: stats["waiting_ticks"] += 1; u = (0.0, 0.0)
    elif a > stale_after + 1e-9 or rel is None: stats["stale_ticks"] += 1; u = (0.0, 0.0)
    else: u = law(rel)
    cmd = {"v": 1, "seq": seq, "t": t, "u": list(u), "sense_seq": held and held["seq"]}
    try: cmd_pub.put(json.dumps(cmd, allow_nan=False))  # never NaN on the wire
    except ValueError: cmd_pub.put(json.dumps({**cmd, "u": [0.0, 0.0]}))
    stats["sent"] += 1
    if stats["ticks"] % max(1, round(1 / period)) == 0: status(False)
def status(final):
    status_pub.put(json.dumps({"v": 1, "id": me, "t": last_t, "mode": "lockstep" if lockstep else "wall",
                               "final": final, **stats}))
def on_sense(sample):  # on zenoh's receive thread, so before the tick that follows it
    with lock: pending.append((sample.payload.to_bytes(), time.monotonic()))
    wake.set()
def take():
    with lock: got = pending[:]; pending.clear()
    return got
def on_tick(sample):
    try:
        tick = json.loads(sample.payload.to_bytes(), parse_constant=no_constant)
        assert set(tick) == {"v", "tick", "t"} and tick["v"] == 1 and count(tick["tick"]) and number(tick["t"], 0.0)
        tick_t = float(tick["t"])
    except (ValueError, TypeError, AssertionError):
        stats["malformed"] += 1; return
    for payload, _ in take(): offer(parse_sense(payload), tick_t, tick_t)
    act(tick["tick"], tick_t, age(tick_t, tick_t))
def on_signal(*_):
    global stop
    stop = True
signal.signal(signal.SIGTERM, on_signal); signal.signal(signal.SIGINT, on_signal)

conf = zenoh.Config.from_file(args.zenoh_config) if args.zenoh_config else zenoh.Config()
for key, value in (("mode", "client"), ("connect/endpoints", [args.connect]), ("scouting/multicast/enabled", False),
                   ("connect/retry", {"period_init_ms": 100, "period_max_ms": 1000})):
    conf.insert_json5(key, json.dumps(value))
session, base = zenoh.open(conf), f"swarm/{args.run}"
subs = [session.declare_subscriber(f"{base}/agent/{me}/{'loc' if peer else 'sense'}",
                                   zenoh.handlers.Callback(on_sense, indirect=False))]
def on_heard(sample):  # on zenoh's receive thread, so before the tick that follows it
    with lock: early.append(sample.payload.to_bytes())
for key in ([f"{base}/agent/{a}/peer" for a in parents] if direct else [f"{base}/agent/{me}/heard"]) if peer else []:
    subs.append(session.declare_subscriber(key, zenoh.handlers.Callback(on_heard, indirect=False)))
congestion = zenoh.CongestionControl.BLOCK if lockstep else zenoh.CongestionControl.DROP  # lockstep: never lose an answer
cmd_pub = session.declare_publisher(f"{base}/agent/{me}/cmd", express=True, congestion_control=congestion)
peer_pub = session.declare_publisher(  # the tick's priority: with nothing between, a child gets it first
    f"{base}/agent/{me}/peer", express=True, congestion_control=congestion, priority=zenoh.Priority.REAL_TIME) if peer else None
status_pub = session.declare_publisher(f"{base}/agent/{me}/status")
if lockstep: subs.append(session.declare_subscriber(f"{base}/clock", on_tick))
token = session.liveliness().declare_token(f"{base}/alive/{me}")  # last: the subscribers are in place
start, news, last_act, next_zero = None, False, -math.inf, math.inf
while not stop:  # wall clock: tick on each new measurement (a quarter period apart at least); zero at rate_hz once stale
    due = last_act + period / 4 if news else next_zero
    wake.wait(0.1 if lockstep else min(period, max(0.0, due - time.monotonic()))); wake.clear()
    if lockstep: continue
    before = held
    for payload, arrived in take(): offer(parse_sense(payload), arrived)
    now = time.monotonic()
    start = now if start is None and held is not None else start
    news = news or held is not before
    if news and now >= last_act + period / 4:
        act(stats["ticks"], now - start, age(now)); news, last_act = False, now
        next_zero = held_at + stale_after + period / 2
    elif not news and now >= next_zero:
        act(stats["ticks"], now - start, age(now)); last_act, next_zero = now, now + period
status(True)
token.undeclare()
for entity in subs + [cmd_pub, status_pub] + ([peer_pub] if peer else []): entity.undeclare()
session.close()
