"""The NFQUEUE delay line: holds every packet queued to it for delay + jitter, then lets it go.

    ip netns exec NS iptables-legacy -A OUTPUT -o eth0 -j NFQUEUE --queue-num 1   # after "ready"
    ip netns exec NS python -m swarm.tools.launch.delay_line --queue 1 --delay-ms 30 --jitter-ms 5

This kernel has no netem, so delay, jitter and reordering are done in user space: the
kernel hands each packet's id to this process (netfilterqueue, metadata only: the payload
is never copied) and sends the packet on when it gives the verdict. It never drops a
packet: every packet received is accepted, late rather than never, and on SIGTERM or
SIGINT every held packet is accepted at once before it exits. Loss is nftables' job
(tools/launch/impair_kernel.py).

Jitter means what the fault seam means (sim_bridge/faults.py, `jitter: normal`,
`reorder: false`): a normal draw of standard deviation `jitter` around `delay`, clipped at
zero, and a packet is never let go before one queued ahead of it. `--reorder P`: that
fraction of packets is let go at once, overtaking the held ones (netem's `reorder`).

It prints `delay line ready` once bound, and at exit one JSON line of statistics (also to
--stats FILE): packets received and accepted, verdict errors, how late each release came
against its target (p50/p99/max, µs), the hold times applied, the most packets held at
once, its CPU seconds, and the kernel's own counters for the queue (packets the kernel
dropped because the queue or the socket was full: `queue_dropped`, `user_dropped`).
"""

from __future__ import annotations

import argparse
import json
import os
import random
import select
import signal
import sys
import time
from collections import deque

MAX_QUEUE = 65536  # packets the kernel may hold for us before it drops (its default: 1024)
SOCKET_BYTES = 16 * 1024 * 1024  # netlink receive buffer; a full one makes the kernel drop
IDLE_WAKE = 0.5  # s between wake-ups with nothing held (a stop request wakes it at once)


def stop_delay_lines(lines: dict, stats_files: dict) -> dict:
    """Stop the delay-line processes `lines` (name -> Popen, each its own group): SIGTERM
    (each lets its held packets go at once), SIGKILL after 5 s; then read the statistics
    each wrote to `stats_files[name]` (None where it wrote none). Safe on exited ones."""
    from swarm.tools.processes import stop_all

    stop_all(lines.values(), grace=5.0)
    stats = {}
    for name, process in lines.items():
        for stream in (process.stdout, process.stderr):
            if stream is not None:
                stream.close()
        try:
            stats[name] = json.loads(stats_files[name].read_text())
        except (OSError, ValueError):
            stats[name] = None
    return stats


def kernel_counters(queue: int) -> dict:
    """This namespace's /proc/net/netfilter/nfnetlink_queue row for `queue` (kernel drops)."""
    try:
        with open("/proc/net/netfilter/nfnetlink_queue") as handle:
            for line in handle:
                fields = line.split()
                if fields and int(fields[0]) == queue:
                    return {
                        "queue_total": int(fields[2]),
                        "queue_dropped": int(fields[5]),
                        "user_dropped": int(fields[6]),
                        "id_sequence": int(fields[7]),
                    }
    except (OSError, ValueError, IndexError):
        pass
    return {}


def _percentiles(values: list[float]) -> dict:
    if not values:
        return {"n": 0}
    ordered = sorted(values)
    pick = lambda q: ordered[min(len(ordered) - 1, int(q * len(ordered)))]  # noqa: E731
    return {
        "n": len(ordered),
        "p50": pick(0.5),
        "p99": pick(0.99),
        "max": ordered[-1],
        "mean": sum(ordered) / len(ordered),
    }


class DelayLine:
    """The schedule, apart from the kernel: `arrive(packet, now)` and `due(now)`."""

    def __init__(self, delay_s: float, jitter_s: float, reorder: float, seed: int | None):
        self.delay_s, self.jitter_s, self.reorder = delay_s, jitter_s, reorder
        self.random = random.Random(seed)
        self.held: deque = deque()  # (release time, arrival time, packet), release times in order
        self.last_release = 0.0
        self.received = 0
        self.max_held = 0

    def hold_for(self) -> float:
        if self.jitter_s <= 0:
            return self.delay_s
        return max(0.0, self.random.gauss(self.delay_s, self.jitter_s))

    def arrive(self, packet, now: float) -> bool:
        """Take a packet; True when it is to go at once (reordered past the held ones)."""
        self.received += 1
        if self.reorder and self.random.random() < self.reorder:
            return True
        release = max(now + self.hold_for(), self.last_release)  # never before one ahead of it
        self.last_release = release
        self.held.append((release, now, packet))
        self.max_held = max(self.max_held, len(self.held))
        return False

    def due(self, now: float) -> list[tuple[float, float, object]]:
        out = []
        while self.held and self.held[0][0] <= now:
            out.append(self.held.popleft())
        return out

    def next_release(self) -> float | None:
        return self.held[0][0] if self.held else None


def run(args) -> int:
    from netfilterqueue import COPY_META, NetfilterQueue

    line = DelayLine(args.delay_ms / 1000, args.jitter_ms / 1000, args.reorder, args.seed)
    stats = {"accepted": 0, "at_once": 0, "verdict_errors": 0}
    lateness_us: list[float] = []
    held_ms: list[float] = []
    pending_at_once: list = []

    def on_packet(packet) -> None:
        now = time.monotonic()
        if line.arrive(packet, now):
            pending_at_once.append(packet)

    queue = NetfilterQueue()
    queue.bind(
        args.queue, on_packet, max_len=MAX_QUEUE, mode=COPY_META, range=0, sock_len=SOCKET_BYTES
    )
    fd = queue.get_fd()
    stop_read, stop_write = os.pipe()
    os.set_blocking(stop_write, False)
    signal.set_wakeup_fd(stop_write)  # a signal wakes select at once
    stopping = []
    for signum in (signal.SIGTERM, signal.SIGINT):
        signal.signal(signum, lambda *_: stopping.append(True))
    print("delay line ready", flush=True)

    def accept(packet) -> None:
        try:
            packet.accept()
            stats["accepted"] += 1
        except OSError:
            stats["verdict_errors"] += 1

    started = os.times()
    while not stopping:
        now = time.monotonic()
        for release, arrived, packet in line.due(now):
            accept(packet)
            done = time.monotonic()
            lateness_us.append((done - release) * 1e6)
            held_ms.append((done - arrived) * 1e3)
        upcoming = line.next_release()
        timeout = IDLE_WAKE if upcoming is None else max(0.0, upcoming - time.monotonic())
        readable, _, _ = select.select([fd, stop_read], [], [], timeout)
        if fd in readable:
            queue.run(block=False)
            for packet in pending_at_once:
                accept(packet)
                stats["at_once"] += 1
            pending_at_once.clear()
    # Stopping: nothing held is lost; it goes now, undelayed.
    queue.run(block=False)
    for packet in pending_at_once:
        accept(packet)
    for _, _, packet in line.due(float("inf")):
        accept(packet)
    kernel = kernel_counters(args.queue)
    queue.unbind()
    ended = os.times()
    report = {
        "queue": args.queue,
        "asked": {"delay_ms": args.delay_ms, "jitter_ms": args.jitter_ms, "reorder": args.reorder},
        "received": line.received,
        **stats,
        "max_held": line.max_held,
        "lateness_us": _percentiles(lateness_us),
        "held_ms": _percentiles(held_ms),
        "held_ms_std": _std(held_ms),
        "cpu_s": (ended.user - started.user) + (ended.system - started.system),
        "kernel": kernel,
    }
    text = json.dumps(report)
    print(text, flush=True)
    if args.stats:
        with open(args.stats, "w") as handle:
            handle.write(text + "\n")
    return 0


def _std(values: list[float]) -> float | None:
    if len(values) < 2:
        return None
    mean = sum(values) / len(values)
    return (sum((v - mean) ** 2 for v in values) / (len(values) - 1)) ** 0.5


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="delay_line", description=__doc__.splitlines()[0])
    parser.add_argument("--queue", type=int, required=True, help="NFQUEUE number to bind")
    parser.add_argument("--delay-ms", type=float, default=0.0)
    parser.add_argument("--jitter-ms", type=float, default=0.0)
    parser.add_argument("--reorder", type=float, default=0.0, help="fraction let go at once")
    parser.add_argument("--seed", type=int, default=None)
    parser.add_argument("--stats", default=None, help="also write the statistics here")
    parser.add_argument("--label", default=None, help="a name to find this process by (unused)")
    args = parser.parse_args(argv)
    if args.delay_ms < 0 or args.jitter_ms < 0 or not 0 <= args.reorder < 1:
        print("error: delay_line: delay, jitter >= 0 and reorder in [0, 1)", file=sys.stderr)
        return 1
    try:
        return run(args)
    except (OSError, ImportError) as error:
        print(f"error: delay_line: {error}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
