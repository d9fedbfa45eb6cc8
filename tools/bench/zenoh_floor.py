"""Benchmark `zenoh_rtt_us`: raw zenoh-python ping-pong on loopback, the floor that
every runtime figure is compared with.

Two processes, set up exactly like the runtime's (both configs come from
`runtime.session.zenoh_config`, so transport options such as the low-latency
transport apply to both alike): this process is the "bridge", a peer listening on
a free loopback port; the echo peer is a subprocess in client mode connected to
it. The bridge side publishes a 64-byte ping with an express publisher and blocks
in the subscriber's channel (`recv`, which waits in Rust without the GIL) for the
pong; the echo side republishes each ping from zenoh's receive thread in a
callback, which is how a lockstep agent answers its tick. Nothing else runs in
Python per round trip, so no runtime can beat this on the same machine.

Reported: p50 / p99 / max round trip in microseconds, and the CPU both processes
spent per round trip (all their threads, zenoh's included).

    python -m swarm.tools.bench.zenoh_floor [--rounds N] [--lowlatency]
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from typing import Optional

PING = "bench/floor/ping"
PONG = "bench/floor/pong"
TIMEOUT_MARK = b"\x00timeout"
ROUNDS = 3000
WARMUP = 300  # round trips before measuring
PAYLOAD = b"x" * 64
ROUND_TIMEOUT = 2.0  # s without a pong before the run is abandoned


def percentiles_us(samples_ns: list[int]) -> dict:
    """p50 / p99 / max (and the sample count) of round trips given in nanoseconds."""
    import numpy as np

    values = np.asarray(samples_ns, dtype=float) / 1e3
    return {
        "p50": round(float(np.percentile(values, 50)), 1),
        "p99": round(float(np.percentile(values, 99)), 1),
        "max": round(float(values.max()), 1),
        "samples": int(values.size),
    }


def _echo(endpoint: str, transport_json: str) -> None:
    """The echo peer: republish every ping as a pong, until stdin closes or SIGTERM."""
    import zenoh

    from swarm.runtime.run_config import TransportConfig
    from swarm.runtime.session import open_with_retry, zenoh_config

    transport = TransportConfig.model_validate_json(transport_json)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    session = open_with_retry(zenoh_config(transport, "agent", connect=[endpoint]), timeout=10.0)
    try:
        pong = session.declare_publisher(
            PONG, express=True, congestion_control=zenoh.CongestionControl.DROP
        )
        ping = session.declare_subscriber(PING, lambda sample: pong.put(sample.payload))
        cpu_start = time.process_time()
        print("ready", flush=True)
        threading.Thread(target=lambda: (sys.stdin.readline(), stop.set()), daemon=True).start()
        stop.wait()
        ping.undeclare()
        print(json.dumps({"cpu_s": time.process_time() - cpu_start}), flush=True)
    finally:
        session.close()


class FloorPeer:
    """A listening session here and an echo subprocess connected to it, ready for round trips.

    with FloorPeer(transport) as floor:
        samples_ns = floor.round_trips(1000)
    """

    def __init__(self, transport=None, env: Optional[dict] = None):
        self.transport = transport
        self.env = env
        self.session = None
        self.echo: Optional[subprocess.Popen] = None
        self.rounds = 0
        self.cpu_here = 0.0

    def __enter__(self) -> FloorPeer:
        try:
            self._start()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _start(self) -> None:
        import zenoh

        from swarm.runtime.run_config import TransportConfig
        from swarm.runtime.session import (
            LOOPBACK_ANY_PORT,
            bound_endpoints,
            loopback_first,
            open_session,
            zenoh_config,
        )

        self.transport = self.transport or TransportConfig()
        self.session = open_session(
            zenoh_config(self.transport, "bridge", listen=[LOOPBACK_ANY_PORT])
        )
        endpoint = loopback_first(bound_endpoints(self.session))
        if endpoint is None:
            raise RuntimeError("zenoh_floor: the listening session reports no endpoint")
        self._ping = self.session.declare_publisher(
            PING, express=True, congestion_control=zenoh.CongestionControl.DROP
        )
        self._pong = self.session.declare_subscriber(PONG, zenoh.handlers.FifoChannel(16))
        self._wake = self.session.declare_publisher(
            PONG
        )  # the watchdog unblocks `recv` through our session
        self.echo = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "swarm.tools.bench.zenoh_floor",
                "--echo",
                endpoint,
                "--transport",
                self.transport.model_dump_json(),
            ],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
            start_new_session=True,
            env=self.env if self.env is not None else os.environ.copy(),
        )
        if self.echo.stdout.readline().strip() != "ready":
            raise RuntimeError("zenoh_floor: the echo peer did not start")
        self._busy_since: Optional[float] = None
        self._done = threading.Event()
        threading.Thread(target=self._watchdog, daemon=True).start()
        # Until the echo's subscriber is known here, pings go nowhere: wait for the first pong.
        deadline = time.monotonic() + 10.0
        while self._pong.try_recv() is None:
            if time.monotonic() > deadline:
                raise RuntimeError("zenoh_floor: the echo peer never answered")
            self._ping.put(PAYLOAD)
            time.sleep(0.01)
        time.sleep(0.05)
        while self._pong.try_recv() is not None:
            pass
        self.round_trips(WARMUP, count=False)

    def _watchdog(self) -> None:
        while not self._done.wait(0.1):
            busy = self._busy_since
            if busy is not None and (
                self.echo.poll() is not None or time.monotonic() - busy > ROUND_TIMEOUT
            ):
                self._wake.put(TIMEOUT_MARK)

    def round_trips(self, n: int, count: bool = True) -> list[int]:
        """`n` ping-pongs; each one's round trip in nanoseconds."""
        ping, pong = self._ping, self._pong
        clock = time.perf_counter_ns
        out = []
        cpu_start = time.process_time()
        self._busy_since = time.monotonic()
        try:
            for _ in range(n):
                start = clock()
                ping.put(PAYLOAD)
                sample = pong.recv()
                end = clock()
                if sample.payload.to_bytes() == TIMEOUT_MARK:
                    raise RuntimeError(
                        f"zenoh_floor: no pong within {ROUND_TIMEOUT:g} s "
                        f"(echo peer exit code {self.echo.poll()})"
                    )
                out.append(end - start)
                self._busy_since = time.monotonic()
        finally:
            self._busy_since = None
        if count:
            self.rounds += n
            self.cpu_here += time.process_time() - cpu_start
        return out

    def cpu_per_round_trip_us(self) -> dict:
        """CPU per counted round trip, here and in the echo (which stops the echo)."""
        self.echo.stdin.write("\n")
        self.echo.stdin.flush()
        echo_cpu = json.loads(self.echo.stdout.readline())["cpu_s"]
        self.echo.wait(timeout=10)
        rounds = max(1, self.rounds)
        return {
            "listener": round(self.cpu_here / rounds * 1e6, 1),
            # the echo's CPU covers the warm-up round trips too
            "echo": round(echo_cpu / (self.rounds + WARMUP) * 1e6, 1),
        }

    def close(self) -> None:
        self._done_set()
        if self.echo is not None and self.echo.poll() is None:
            try:
                os.killpg(self.echo.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            self.echo.wait(timeout=5)
        if self.session is not None:
            self.session.close()
            self.session = None

    def _done_set(self) -> None:
        done = getattr(self, "_done", None)
        if done is not None:
            done.set()


def summary(samples_ns: list[int], floor: FloorPeer, env: Optional[dict] = None) -> dict:
    result = percentiles_us(samples_ns)
    result["cpu_us_per_round_trip"] = floor.cpu_per_round_trip_us()
    result["lowlatency"] = floor.transport.lowlatency
    result["zenoh_runtime"] = (env if env is not None else os.environ).get("ZENOH_RUNTIME")
    return result


def measure(transport=None, rounds: int = ROUNDS, env: Optional[dict] = None) -> dict:
    """One ping-pong run against a fresh echo subprocess; the `zenoh_rtt_us` dict."""
    with FloorPeer(transport, env) as floor:
        samples = floor.round_trips(rounds)
        return summary(samples, floor, env)


def run() -> dict:
    from swarm.tools.bench.settings import bench_transport

    return {"zenoh_rtt_us": measure(bench_transport())}


def main(argv: list[str]) -> None:
    import argparse

    parser = argparse.ArgumentParser(prog="python -m swarm.tools.bench.zenoh_floor")
    parser.add_argument("--echo", metavar="ENDPOINT", help=argparse.SUPPRESS)
    parser.add_argument("--transport", default="{}", help=argparse.SUPPRESS)
    parser.add_argument("--rounds", type=int, default=ROUNDS)
    parser.add_argument(
        "--lowlatency", action="store_true", help="override the config's transport.lowlatency"
    )
    args = parser.parse_args(argv)
    if args.echo:
        _echo(args.echo, args.transport)
        return
    from swarm.tools.bench.settings import bench_transport

    transport = bench_transport()
    if args.lowlatency:
        transport = transport.model_copy(update={"lowlatency": True})
    print(json.dumps({"zenoh_rtt_us": measure(transport, rounds=args.rounds)}, indent=2))


if __name__ == "__main__":
    main(sys.argv[1:])
