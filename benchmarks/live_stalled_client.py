"""Does a stalled Foxglove viewer slow the plant? (docs/live.md, "A slow viewer")

Runs `swarm bridge --lockstep --jsonl` with its agents, three ways, and prints the wall
time from the bridge's `start` event to its `finished` event, and the CPU time of the
whole bridge process (start-up included; less sensitive to the machine's load):

    none     no --live
    idle     --live, nobody connected
    viewer   --live, a client that subscribes to every topic and reads everything
    stalled  --live, a client that subscribes to every topic and then never reads

    python benchmarks/live_stalled_client.py configs/paper-fig1.yaml --duration 20 --repeats 3
"""

from __future__ import annotations

import argparse
import base64
import json
import os
import signal
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

from swarm.runtime import bridge_events

ROOT = Path(__file__).resolve().parents[1]
SWARM = [sys.executable, "-c", "from swarm.tools.cli.main import main; main()"]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _frame(sock) -> tuple[int, bytes]:
    head = _exactly(sock, 2)
    opcode, length = head[0] & 0x0F, head[1] & 0x7F
    if length == 126:
        (length,) = struct.unpack(">H", _exactly(sock, 2))
    elif length == 127:
        (length,) = struct.unpack(">Q", _exactly(sock, 8))
    return opcode, _exactly(sock, length)


def _exactly(sock, n: int) -> bytes:
    data = b""
    while len(data) < n:
        chunk = sock.recv(n - len(data))
        if not chunk:
            raise ConnectionError("closed")
        data += chunk
    return data


def _send_text(sock, text: str) -> None:
    payload, mask = text.encode(), os.urandom(4)
    head = bytes([0x81])
    n = len(payload)
    head += (
        bytes([0x80 | n])
        if n < 126
        else bytes([0x80 | 126]) + struct.pack(">H", n)
        if n < 65536
        else bytes([0x80 | 127]) + struct.pack(">Q", n)
    )
    sock.sendall(head + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(payload)))


def stalled_client(port: int) -> socket.socket:
    """Handshake, subscribe to every advertised channel, then never read again."""
    sock = socket.create_connection(("127.0.0.1", port), timeout=30)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    key = base64.b64encode(os.urandom(16)).decode()
    sock.sendall(
        (
            f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\n"
            "Upgrade: websocket\r\nConnection: Upgrade\r\n"
            f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n"
            "Sec-WebSocket-Protocol: foxglove.sdk.v1\r\n\r\n"
        ).encode()
    )
    response = b""
    while b"\r\n\r\n" not in response:
        response += sock.recv(1)
    channels = []
    while not channels:
        opcode, payload = _frame(sock)
        if opcode == 1:
            message = json.loads(payload)
            if message.get("op") == "advertise":
                channels = [c["id"] for c in message["channels"]]
    subscriptions = [{"id": i + 1, "channelId": c} for i, c in enumerate(channels)]
    _send_text(sock, json.dumps({"op": "subscribe", "subscriptions": subscriptions}))
    return sock


class ReadingClient:
    """A viewer that keeps up: subscribes to every topic and reads everything, on a thread."""

    def __init__(self, port: int):
        import threading

        from websockets.sync.client import connect

        self._connection = connect(
            f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"], max_size=None
        )
        self.ws = self._connection.__enter__()
        channels = []
        while not channels:
            message = json.loads(self.ws.recv())
            if message.get("op") == "advertise":
                channels = [c["id"] for c in message["channels"]]
        self.ws.send(
            json.dumps(
                {
                    "op": "subscribe",
                    "subscriptions": [
                        {"id": i + 1, "channelId": c} for i, c in enumerate(channels)
                    ],
                }
            )
        )
        self.received = 0
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        try:
            for _ in self.ws:
                self.received += 1
        except Exception:
            pass

    def close(self) -> None:
        try:
            self._connection.__exit__(None, None, None)
        except Exception:
            pass


def one_run(config: str, duration: float, mode: str) -> float:
    port = free_port()
    args = [*SWARM, "bridge", config, "--lockstep", "--jsonl", "--duration", str(duration)]
    if mode != "none":
        args += ["--live", str(port)]
    bridge = subprocess.Popen(
        args,
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
        cwd=ROOT,
        start_new_session=True,
    )
    agents, client, started = [], None, None
    try:
        for line in bridge.stdout:
            event = bridge_events.read_line(line)
            if isinstance(event, bridge_events.Ready):
                if mode == "stalled":
                    client = stalled_client(port)
                elif mode == "viewer":
                    client = ReadingClient(port)
                for agent in range(1, agents_of(config) + 1):
                    agents.append(
                        subprocess.Popen(
                            [
                                *SWARM,
                                "agent",
                                config,
                                "--id",
                                str(agent),
                                "--run",
                                event.run,
                                "--connect",
                                event.connect,
                                "--lockstep",
                            ],
                            stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL,
                            cwd=ROOT,
                            start_new_session=True,
                        )
                    )
            elif isinstance(event, bridge_events.Start):
                started = time.monotonic()
            elif isinstance(event, bridge_events.Finished):
                wall = time.monotonic() - started
                break
        else:
            raise RuntimeError("the bridge ended without finishing")
    finally:
        for proc in agents:
            os.killpg(proc.pid, signal.SIGTERM)
        for proc in agents:
            proc.wait(10)
    for _ in bridge.stdout:  # the verdict
        pass
    _, _, usage = os.wait4(bridge.pid, 0)
    bridge.returncode = 0
    if client is not None:
        client.close()
    return wall, usage.ru_utime + usage.ru_stime


def agents_of(config: str) -> int:
    sys.path.insert(0, str(ROOT))
    from swarm.formation.config import load_config
    from swarm.formation.graph import Formation

    return Formation(load_config(config)).n


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("config")
    parser.add_argument("--duration", type=float, default=20.0)
    parser.add_argument("--repeats", type=int, default=3)
    options = parser.parse_args()
    results = {"none": [], "idle": [], "viewer": [], "stalled": []}
    for _ in range(options.repeats):
        for mode in results:  # alternating, so load changes hit every mode alike
            results[mode].append(one_run(options.config, options.duration, mode))
            wall, cpu = results[mode][-1]
            print(f"{mode:8s} run {wall:.2f} s wall, bridge process {cpu:.2f} s CPU", flush=True)
    for mode, runs in results.items():
        walls, cpus = sorted(r[0] for r in runs), sorted(r[1] for r in runs)

        def listed(values):
            return ", ".join(f"{t:.2f}" for t in values)

        print(
            f"{mode:8s} median run {walls[len(walls) // 2]:.2f} s wall (all {listed(walls)}); "
            f"bridge CPU median {cpus[len(cpus) // 2]:.2f} s (all {listed(cpus)})"
        )


if __name__ == "__main__":
    main()
