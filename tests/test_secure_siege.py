"""A secured router held by idle connections still lets the run's processes in (issue 26).

zenoh's defaults (`accept_pending` 100, `accept_timeout` 10 s) let an outsider who opens
100 TCP connections and never starts a handshake lock every new session out; the router
config `swarm secure init` writes sets both (runtime/secure.py, docs/security.md)."""

from __future__ import annotations

import socket
import threading
import time

import pytest
from test_secure import TRIANGLE, init, session_as, start_secured_router

from swarm.runtime.keys import Keys
from swarm.runtime.secure import load

pytestmark = [pytest.mark.network, pytest.mark.slow]

IDLE = 200


class Siege:
    """`IDLE` loopback TCP connections to `port` that never say a word, each opened again
    as soon as the router closes it, until `stop()`."""

    def __init__(self, port: int):
        self.port = port
        self.sockets = [self._open() for _ in range(IDLE)]
        self.reopened = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._hold, daemon=True)
        self._thread.start()

    def _open(self) -> socket.socket:
        return socket.create_connection(("127.0.0.1", self.port), timeout=5)

    def _hold(self) -> None:
        import select

        while not self._stop.is_set():
            readable, _, _ = select.select(self.sockets, [], [], 0.05)
            for sock in readable:  # readable with nothing to read: the router closed it
                try:
                    closed = sock.recv(1, socket.MSG_PEEK) == b""
                except OSError:
                    closed = True
                if closed:
                    sock.close()
                    self.sockets[self.sockets.index(sock)] = self._open()
                    self.reopened += 1

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(5)
        for sock in self.sockets:
            sock.close()


@pytest.mark.timeout(90)
def test_an_agent_still_joins_a_secured_router_while_200_idle_connections_are_held(tmp_path):
    """Setup: a `swarm secure init` directory for the triangle and its `swarm router`.
    Fault: 200 idle TCP connections to the router, held open (and opened again whenever the
    router closes one) for longer than its accept timeout.
    Expected: while they are held, the bridge and then agent 1 open their sessions, and the
    bridge sees agent 1's liveliness token."""
    out = tmp_path / "secure"
    init(TRIANGLE, out)
    _, endpoint = start_secured_router(out)
    keys = Keys(load(out).run)
    siege = Siege(int(endpoint.rsplit(":", 1)[1]))
    try:
        time.sleep(2.5)  # past the accept timeout: the router has closed and we reopened
        began = time.monotonic()
        bridge = session_as(out, "bridge", endpoint)
        try:
            seen = []
            watcher = bridge.liveliness().declare_subscriber(
                keys.every_alive, lambda sample: seen.append(str(sample.key_expr))
            )
            agent = session_as(out, "agent-1", endpoint)
            try:
                token = agent.liveliness().declare_token(keys.alive(1))
                deadline = time.monotonic() + 5
                while keys.alive(1) not in seen and time.monotonic() < deadline:
                    time.sleep(0.02)
                token.undeclare()
            finally:
                agent.close()
            watcher.undeclare()
        finally:
            bridge.close()
        joined_in = time.monotonic() - began
    finally:
        siege.stop()
    print(f"joined in {joined_in:.2f} s; {siege.reopened} idle connections reopened")
    assert keys.alive(1) in seen
    assert siege.reopened >= IDLE  # the router did close idle ones, and they came back


@pytest.mark.timeout(60)
def test_the_secured_router_drops_a_message_over_its_size_cap(tmp_path):
    """runtime/secure.py: `transport/link/rx/max_message_size` in router.json5. Agent 1 puts
    a 2 MiB command on its own key, then a small one; the bridge gets the small one only,
    and agent 1's session is still up."""
    import zenoh

    from swarm.runtime.secure import ROUTER_MAX_MESSAGE_BYTES

    out = tmp_path / "secure"
    init(TRIANGLE, out)
    _, endpoint = start_secured_router(out)
    keys = Keys(load(out).run)
    bridge = session_as(out, "bridge", endpoint)
    agent = session_as(out, "agent-1", endpoint)
    try:
        got = []
        sub = bridge.declare_subscriber(keys.every_cmd, lambda s: got.append(len(s.payload)))
        time.sleep(0.5)  # the subscription reaches the router
        block = dict(congestion_control=zenoh.CongestionControl.BLOCK)
        publisher = agent.declare_publisher(keys.cmd(1), **block)
        publisher.put(b" " * (2 * ROUTER_MAX_MESSAGE_BYTES))
        publisher.put(b"small")
        deadline = time.monotonic() + 5
        while not got and time.monotonic() < deadline:
            time.sleep(0.02)
        time.sleep(0.3)
        publisher.put(b"after")
        deadline = time.monotonic() + 5
        while len(got) < 2 and time.monotonic() < deadline:
            time.sleep(0.02)
        sub.undeclare()
    finally:
        agent.close()
        bridge.close()
    assert got == [5, 5], got
