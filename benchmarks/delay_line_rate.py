"""How fast the NFQUEUE delay line keeps up (docs/network.md): root, namespaces.

    python benchmarks/delay_line_rate.py [--delay-ms 10] [--seconds 3] [--rates 1000,5000,...]

For each packet rate: two namespace hosts, the sender's way out through our delay line
(tools/launch/delay_line.py), a UDP sender stamping each packet with CLOCK_MONOTONIC (one
clock for every namespace) and a sink on the other host measuring each packet's one-way
latency. Prints one JSON line per rate: packets sent and received, latency p50/p99/max
against the asked delay, the delay line's CPU seconds per second, and what the kernel
dropped for want of room in the queue.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import textwrap

SINK = textwrap.dedent(
    """
    import json, socket, struct, sys, time
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
    s.bind(("0.0.0.0", 9998)); s.settimeout(1.0)
    print("ready", flush=True)
    lat = []
    while True:
        try:
            data = s.recv(2048)
        except socket.timeout:
            if lat:
                break
            continue
        lat.append(time.monotonic() - struct.unpack("!d", data[:8])[0])
    print(json.dumps(lat))
    """
)

SENDER = textwrap.dedent(
    """
    import socket, struct, sys, time
    host, rate, seconds = sys.argv[1], float(sys.argv[2]), float(sys.argv[3])
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    # packets held in the queue count against the sender's buffer: room for the delay's worth
    s.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 32 << 20)
    pad = bytes(100)
    start = time.monotonic(); sent = 0; total = int(rate * seconds)
    while sent < total:
        due = int((time.monotonic() - start) * rate) + 1
        while sent < min(due, total):
            try:
                s.sendto(struct.pack("!d", time.monotonic()) + pad, (host, 9998)); sent += 1
            except (BlockingIOError, OSError):
                time.sleep(0.0005)
        time.sleep(0.0005)
    print(sent, time.monotonic() - start)
    """
)


def one_rate(rate: float, delay_ms: float, seconds: float) -> dict:
    import numpy as np

    from swarm.tools.launch.impair_spec import parse
    from swarm.tools.launch.netns_hosts import NetnsHosts

    hosts = NetnsHosts(groups=1, impairment=parse(f"delay={delay_ms:g}ms"))
    hosts.check()
    hosts.build()
    try:
        sink = subprocess.Popen(
            hosts.wrap(hosts.agent_hosts[0], [sys.executable, "-c", SINK]),
            stdout=subprocess.PIPE,
            text=True,
        )
        assert sink.stdout.readline().strip() == "ready"
        sender = subprocess.run(
            hosts.wrap(
                hosts.bridge,
                [
                    sys.executable,
                    "-c",
                    SENDER,
                    hosts.agent_hosts[0].address,
                    str(rate),
                    str(seconds),
                ],
            ),
            capture_output=True,
            text=True,
            timeout=seconds * 10 + 30,
        )
        latencies = np.array(json.loads(sink.stdout.readline()))
        sink.wait(10)
    finally:
        hosts.close()
    line = hosts.stats["delay_lines"]["b"]
    return {
        "rate_pps": rate,
        "sent": int(sender.stdout.split()[0]),
        "achieved_pps": int(sender.stdout.split()[0]) / float(sender.stdout.split()[1]),
        "received": int(len(latencies)),
        "latency_ms": {
            "p50": float(np.percentile(latencies, 50) * 1e3),
            "p99": float(np.percentile(latencies, 99) * 1e3),
            "max": float(latencies.max() * 1e3),
        },
        "asked_ms": delay_ms,
        "delay_line": {
            "received": line["received"],
            "accepted": line["accepted"],
            "max_held": line["max_held"],
            "cpu_per_s": line["cpu_s"] / float(sender.stdout.split()[1]),
            "cpu_us_per_packet": 1e6 * line["cpu_s"] / max(1, line["received"]),
            "late_p50_us": line["lateness_us"].get("p50"),
            "late_p99_us": line["lateness_us"].get("p99"),
            "kernel_dropped": line["kernel"].get("queue_dropped", 0)
            + line["kernel"].get("user_dropped", 0),
        },
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--delay-ms", type=float, default=10.0)
    parser.add_argument("--seconds", type=float, default=3.0)
    parser.add_argument("--rates", default="1000,5000,10000,20000,40000")
    args = parser.parse_args()
    for rate in (float(r) for r in args.rates.split(",")):
        print(json.dumps(one_rate(rate, args.delay_ms, args.seconds)), flush=True)


if __name__ == "__main__":
    main()
