"""A formation agent written from docs/protocol.md alone: zenoh, json and the standard library.

    python agent.py --id 4 --run RUN --connect tcp/127.0.0.1:PORT --config run.config.json [--lockstep true]
"""
import argparse, json, math, signal, threading, time
import zenoh

p = argparse.ArgumentParser()
for flag in ("--id", "--run", "--connect", "--config"):
    p.add_argument(flag, required=True)
p.add_argument("--lockstep", default="false")
args = p.parse_args()
me, lockstep, cfg = int(args.id), args.lockstep == "true", json.load(open(args.config))
K, kappa, v_max, stale_after = cfg["K"], cfg.get("kappa", 1.0), cfg.get("v_max"), cfg.get("stale_after", 0.2)
period = 1.0 / cfg.get("rate_hz", 50.0)

# ---- role and law (docs/protocol.md, "The law") ----
tris, target = cfg["triangles"], cfg.get("target")
def length(a, b):
    if not target: return cfg["d"]
    (ax, ay), (bx, by) = target[str(a)], target[str(b)]
    return math.hypot(ax - bx, ay - by)
parents, lengths, area = (), (), 0.0
if me == tris[0][1]: parents, lengths = (tris[0][0],), (length(me, tris[0][0]),)
for i, j, k in tris:
    if k == me:
        parents, lengths = (i, j), (length(k, i), length(k, j))
        if target:
            (ix, iy), (jx, jy), (kx, ky) = (target[str(a)] for a in (i, j, k))
            area = 0.5 * ((jx - ix) * (ky - iy) - (jy - iy) * (kx - ix))
        else: area = math.sqrt(3) / 4 * cfg["d"] ** 2

def law(rel):
    if not parents: return 0.0, 0.0
    (ix, iy) = rel[str(parents[0])]
    ux, uy = (ix * ix + iy * iy - lengths[0] ** 2) * ix, (ix * ix + iy * iy - lengths[0] ** 2) * iy
    if len(parents) == 2:
        jx, jy = rel[str(parents[1])]
        e_j, z = jx * jx + jy * jy - lengths[1] ** 2, K / 2 * (0.5 * (ix * jy - iy * jx) - area)
        ux, uy = ux + e_j * jx + z * (jy - iy), uy + e_j * jy - z * (jx - ix)  # - z J (r_j - r_i)
    ux, uy = kappa * ux, kappa * uy
    speed = math.hypot(ux, uy)
    if v_max is not None and speed > v_max: ux, uy = ux * v_max / speed, uy * v_max / speed
    return ux, uy

# ---- state ----
stats = dict(ticks=0, overruns=0, late_ticks=0, max_lateness_us=0.0, stale_ticks=0, waiting_ticks=0,
             malformed=0, received=0, sent=0)
held, held_at, pending, last_t, stop = None, 0.0, [], 0.0, False
lock, wake = threading.Lock(), threading.Event()

def parse_sense(payload):  # None if unusable (docs/protocol.md, "The version rule")
    try:
        m = json.loads(payload)
        ok = (set(m) == {"v", "seq", "t", "rel"} and m["v"] == 1 and type(m["seq"]) is int and m["seq"] >= 0
              and isinstance(m["rel"], dict) and all(str(a) in m["rel"] for a in parents)
              and all(len(v) == 2 and all(math.isfinite(x) for x in v) for v in m["rel"].values())
              and math.isfinite(m["t"]) and m["t"] >= 0)
        return m if ok else None
    except (ValueError, TypeError, AttributeError, KeyError):
        return None

def offer(m, now, plant_now=None):  # keep the newest; a lower seq only once the held one is stale
    global held, held_at
    if m is None: stats["malformed"] += 1; return
    if held is not None and m["seq"] <= held["seq"] and age(now, plant_now) <= stale_after: return
    held, held_at = m, now
    stats["received"] += 1

def age(now, plant_now=None):
    if held is None: return math.inf
    if plant_now is None: return now - held_at
    a = plant_now - held["t"]
    return math.inf if a < -1e-9 else a  # time went backwards: a new bridge

def act(seq, t, a):
    global last_t
    stats["ticks"] += 1; last_t = t
    if held is None: stats["waiting_ticks"] += 1; u = (0.0, 0.0)
    elif a > stale_after + 1e-9: stats["stale_ticks"] += 1; u = (0.0, 0.0)
    else: u = law(held["rel"])
    cmd_pub.put(json.dumps({"v": 1, "seq": seq, "t": t, "u": list(u), "sense_seq": held and held["seq"]}))
    stats["sent"] += 1
    if stats["ticks"] % max(1, round(1 / period)) == 0: status(False)

def status(final):
    status_pub.put(json.dumps({"v": 1, "id": me, "t": last_t, "mode": "lockstep" if lockstep else "wall",
                               "final": final, **stats}))

def on_sense(sample):  # on zenoh's receive thread: before the tick that follows it
    with lock: pending.append((sample.payload.to_bytes(), time.monotonic()))
    wake.set()

def on_tick(sample):
    try:
        tick = json.loads(sample.payload.to_bytes())
        assert set(tick) == {"v", "tick", "t"} and tick["v"] == 1 and type(tick["tick"]) is int
        tick_t = float(tick["t"])
    except (ValueError, TypeError, AssertionError):
        stats["malformed"] += 1; return
    with lock: got = pending[:]; pending.clear()
    for payload, _ in got: offer(parse_sense(payload), tick_t, tick_t)
    act(tick["tick"], tick_t, age(tick_t, tick_t))

def on_signal(*_):
    global stop
    stop = True
signal.signal(signal.SIGTERM, on_signal); signal.signal(signal.SIGINT, on_signal)

conf = zenoh.Config()
conf.insert_json5("mode", '"client"')
conf.insert_json5("connect/endpoints", json.dumps([args.connect]))
conf.insert_json5("scouting/multicast/enabled", "false")
conf.insert_json5("connect/retry", '{"period_init_ms": 100, "period_max_ms": 1000}')
session = zenoh.open(conf)
base = f"swarm/{args.run}"
subs = [session.declare_subscriber(f"{base}/agent/{me}/sense", zenoh.handlers.Callback(on_sense, indirect=False))]
cmd_pub = session.declare_publisher(f"{base}/agent/{me}/cmd", express=True)
status_pub = session.declare_publisher(f"{base}/agent/{me}/status")
if lockstep: subs.append(session.declare_subscriber(f"{base}/clock", on_tick))
token = session.liveliness().declare_token(f"{base}/alive/{me}")  # last: subscribers are in place
start, next_zero = None, math.inf
while not stop:
    wake.wait(period if not lockstep else 0.1); wake.clear()
    if lockstep: continue
    with lock: got = pending[:]; pending.clear()
    seq_before = held and held["seq"]
    for payload, arrived in got: offer(parse_sense(payload), arrived)
    now = time.monotonic()
    if held is not None and start is None: start = now
    if held is not None and held["seq"] != seq_before and got:  # a new measurement: tick now
        act(stats["ticks"], now - start, age(now)); next_zero = held_at + stale_after + period / 2
    elif now >= next_zero:  # stale: command zero at rate_hz until measurements return
        act(stats["ticks"], now - start, age(now)); next_zero = now + period
status(True)
token.undeclare()
for entity in subs + [cmd_pub, status_pub]: entity.undeclare()
session.close()
