"""The one zenoh config helper: safe defaults, explicit overrides, and a real loopback session."""

from __future__ import annotations

import json

import pytest

from swarm.formation.errors import ConfigError
from swarm.runtime.run_config import TransportConfig
from swarm.runtime.session import bound_endpoints, loopback_first, open_session, zenoh_config


def get(config, key):
    return json.loads(config.get_json(key))


def test_by_default_the_bridge_listens_on_a_free_loopback_port_with_multicast_scouting_off():
    config = zenoh_config(TransportConfig(), "bridge")
    assert get(config, "mode") == "peer"
    assert get(config, "listen/endpoints") == ["tcp/127.0.0.1:0"]
    assert get(config, "scouting/multicast/enabled") is False


def test_agents_are_clients_of_the_endpoint_they_are_given():
    config = zenoh_config(TransportConfig(), "agent", connect=["tcp/127.0.0.1:7500"])
    assert get(config, "mode") == "client"
    assert get(config, "connect/endpoints") == ["tcp/127.0.0.1:7500"]
    assert get(config, "scouting/multicast/enabled") is False


def test_an_agent_without_an_endpoint_gets_a_clear_error():
    with pytest.raises(ConfigError) as error:
        zenoh_config(TransportConfig(), "agent")
    assert "--connect" in error.value.lines[0]


def test_listening_elsewhere_happens_only_when_asked():
    transport = TransportConfig(listen=["tcp/0.0.0.0:7600"])
    assert get(zenoh_config(transport, "bridge"), "listen/endpoints") == ["tcp/0.0.0.0:7600"]
    override = zenoh_config(transport, "bridge", listen=["tcp/127.0.0.1:7601"])
    assert get(override, "listen/endpoints") == ["tcp/127.0.0.1:7601"]


def test_a_zenoh_file_is_the_base_and_its_own_settings_are_kept(tmp_path):
    path = tmp_path / "zenoh.json5"
    path.write_text(
        '{ listen: { endpoints: ["tcp/127.0.0.1:7700"] }, scouting: { multicast: { enabled: true } } }'
    )
    config = zenoh_config(TransportConfig(config_file=str(path)), "bridge")
    assert get(config, "listen/endpoints") == ["tcp/127.0.0.1:7700"]
    assert get(config, "scouting/multicast/enabled") is True


def test_opening_a_link_gives_up_after_a_second_unless_a_zenoh_file_says_otherwise(tmp_path):
    key = "transport/unicast/open_timeout"
    for role, connect in (("bridge", None), ("agent", ["tcp/127.0.0.1:7500"]), ("router", None)):
        assert get(zenoh_config(TransportConfig(), role, connect=connect), key) == 1000
    path = tmp_path / "zenoh.json5"
    path.write_text("{ transport: { unicast: { open_timeout: 5000 } } }")
    config = zenoh_config(
        TransportConfig(config_file=str(path)), "agent", connect=["tcp/127.0.0.1:7500"]
    )
    assert get(config, key) == 5000


def test_a_missing_or_broken_zenoh_file_is_one_config_error(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        zenoh_config(TransportConfig(config_file=str(tmp_path / "nope.json5")), "bridge")
    broken = tmp_path / "broken.json5"
    broken.write_text("{ mode: ")
    with pytest.raises(ConfigError):
        zenoh_config(TransportConfig(config_file=str(broken)), "bridge")


def test_a_bridge_session_reports_the_port_it_got_and_a_client_reaches_it():
    import time

    import zenoh

    bridge = open_session(zenoh_config(TransportConfig(), "bridge"))
    try:
        endpoint = loopback_first(bound_endpoints(bridge))
        assert endpoint.startswith("tcp/127.0.0.1:") and not endpoint.endswith(":0")
        client = open_session(zenoh_config(TransportConfig(), "agent", connect=[endpoint]))
        try:
            inbox = bridge.declare_subscriber(
                "swarm/test/agent/1/cmd", zenoh.handlers.FifoChannel(8)
            )
            time.sleep(0.2)
            client.put("swarm/test/agent/1/cmd", b"hello")
            deadline = time.monotonic() + 5
            sample = None
            while sample is None and time.monotonic() < deadline:
                sample = inbox.try_recv()
                time.sleep(0.01)
            assert sample is not None and sample.payload.to_bytes() == b"hello"
        finally:
            client.close()
    finally:
        bridge.close()


class SilentListener:
    """A loopback TCP listener (on `port`, else a free one) that accepts connections and
    never answers: a zenoh client's handshake with it waits out the open timeout."""

    def __init__(self, port: int = 0):
        import socket
        import threading

        self._server = socket.socket()
        self._server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._server.bind(("127.0.0.1", port))
        self._server.listen(16)
        self.endpoint = f"tcp/127.0.0.1:{self._server.getsockname()[1]}"
        self.accepted = []
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self):
        while True:
            try:
                self.accepted.append(self._server.accept()[0])
            except OSError:
                return

    def close(self):
        self._server.close()
        for connection in self.accepted:
            connection.close()


@pytest.fixture
def silent_listener():
    listener = SilentListener()
    yield listener
    listener.close()


def test_a_stop_request_ends_an_open_that_waits_on_an_endpoint_that_never_answers(silent_listener):
    import time

    from swarm.runtime.session import open_with_retry

    started = time.monotonic()
    config = zenoh_config(TransportConfig(), "agent", connect=[silent_listener.endpoint])
    session = open_with_retry(
        config, timeout=30, should_stop=lambda: time.monotonic() - started > 0.5
    )
    assert session is None
    assert time.monotonic() - started < 2.0  # not zenoh's 10 s open timeout


def test_an_endpoint_nobody_listens_on_is_a_transport_error_once_the_time_is_up():
    import socket

    from swarm.runtime.session import TransportError, open_with_retry

    with socket.socket() as probe:  # a free port, closed again: nothing listens there
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    with pytest.raises(TransportError, match=r"gave up after 0\.5 s"):
        open_with_retry(
            zenoh_config(TransportConfig(), "agent", connect=[f"tcp/127.0.0.1:{port}"]), timeout=0.5
        )


@pytest.mark.network
@pytest.mark.parametrize("command", [["agent", "--id", "3"], ["host", "--ids", "1-3"]])
def test_an_agent_still_connecting_to_a_silent_endpoint_exits_promptly_on_sigterm(
    silent_listener, command
):
    import harness

    agent = harness.swarm(
        command[0],
        harness.CONFIGS / "triangle.yaml",
        *command[1:],
        "--run",
        "silent",
        "--connect",
        silent_listener.endpoint,
        timeout=60,
    )
    harness.wait_for(lambda: len(silent_listener.accepted) > 0, timeout=20)
    assert agent.returncode is None  # it is waiting on the handshake
    agent.terminate()
    assert agent.wait(3) == 0, agent.stderr[-1500:]


@pytest.mark.network
@pytest.mark.slow
@pytest.mark.parametrize("command", [["agent", "--id", "3"], ["host", "--ids", "1-3"]])
def test_an_agent_reconnecting_to_an_endpoint_that_never_answers_exits_promptly_on_sigterm(command):
    """Setup: an agent connected to a stand-in bridge (a zenoh peer in this process).
    Fault: the bridge goes away and its port is taken by a listener that accepts and never
    answers (a bridge shutting down, another process on the port), so the agent's reconnect
    attempt hangs in zenoh's handshake; then SIGTERM.
    Expected: the agent exits 0 within 3 s. zenoh's close waits for the attempt in flight, so
    with zenoh's own 10 s open timeout it took 10 s, every thread waiting on a futex."""
    import time

    import harness
    from swarm.runtime.keys import Keys

    port = harness.free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    bridge = open_session(zenoh_config(TransportConfig(), "bridge", listen=[endpoint]))
    try:
        agent = harness.swarm(
            command[0],
            harness.CONFIGS / "triangle.yaml",
            *command[1:],
            "--run",
            "gone",
            "--connect",
            endpoint,
            timeout=60,
        )
        token = Keys("gone").alive(3)

        def joined() -> bool:
            return any(r.ok is not None for r in bridge.liveliness().get(token, timeout=1.0))

        assert harness.wait_for(joined, timeout=30, interval=0.2), agent.stderr[-1500:]
    finally:
        bridge.close()
    listener = None
    deadline = time.monotonic() + 5
    while listener is None:  # the closed session releases its port a moment later
        try:
            listener = SilentListener(port)
        except OSError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.05)
    try:
        assert harness.wait_for(lambda: listener.accepted, timeout=20), "no reconnect attempt"
        assert agent.returncode is None  # its reconnect attempt waits on the handshake
        assert agent.stop(grace=3) == 0, agent.stderr[-1500:]
    finally:
        listener.close()


def test_one_network_thread_is_the_default_only_where_nobody_chose(monkeypatch):
    import os

    from swarm.runtime.session import ONE_THREAD_RUNTIME, use_one_network_thread

    # set, then deleted, through monkeypatch: it restores the variable as it was (unset)
    # afterwards. Left set, every process later tests spawn would run zenoh on one thread.
    monkeypatch.setenv("ZENOH_RUNTIME", "")
    monkeypatch.delenv("ZENOH_RUNTIME")
    use_one_network_thread()

    assert os.environ["ZENOH_RUNTIME"] == ONE_THREAD_RUNTIME
    monkeypatch.setenv("ZENOH_RUNTIME", "(rx: (worker_threads: 2))")
    use_one_network_thread()
    assert os.environ["ZENOH_RUNTIME"] == "(rx: (worker_threads: 2))"


@pytest.mark.network
def test_zenoh_takes_the_one_thread_runtime_and_runs_its_tasks_on_the_receive_thread():
    """In a process of its own (zenoh reads ZENOH_RUNTIME once): the session opens, a
    message goes out, and the send and application tasks have no threads of their own."""
    import subprocess
    import sys

    script = (
        "import os, time, zenoh\n"
        "from swarm.runtime.run_config import TransportConfig\n"
        "from swarm.runtime.session import open_session, use_one_network_thread, zenoh_config\n"
        "use_one_network_thread()\n"
        "session = open_session(zenoh_config(TransportConfig(), 'bridge'))\n"
        "got = []\n"
        "sub = session.declare_subscriber('t/x', zenoh.handlers.Callback("
        "lambda s: got.append(s.payload.to_bytes()), indirect=False))\n"
        "session.declare_publisher('t/x').put(b'hi')\n"
        "deadline = time.monotonic() + 5\n"
        "while not got and time.monotonic() < deadline: time.sleep(0.01)\n"
        "names = [open(f'/proc/self/task/{t}/comm').read().strip()"
        " for t in os.listdir('/proc/self/task')]\n"
        "print(got, sorted(n.split('-')[0] for n in names if '-' in n))\n"
        "session.close()\n"
    )
    env = {k: v for k, v in __import__("os").environ.items() if k != "ZENOH_RUNTIME"}
    done = subprocess.run(
        [sys.executable, "-c", script],
        capture_output=True,
        text=True,
        timeout=60,
        env=env,
        start_new_session=True,
    )
    assert done.returncode == 0, done.stderr
    got, threads = done.stdout.split("] ", 1)
    assert got == "[b'hi'"
    assert "'tx'" not in threads and "'app'" not in threads


def test_a_zenoh_files_mode_stands_unless_the_config_sets_transport_mode(tmp_path):
    """The netns hosts of direct peer carriage are zenoh peers by their file (netns_hosts.py);
    a config that says `transport.mode` still has the last word."""
    path = tmp_path / "peer.json5"
    path.write_text('{"mode": "peer", "listen": {"endpoints": ["tcp/127.0.0.1:7601"]}}')
    connect = ["tcp/127.0.0.1:7500"]
    from_file = zenoh_config(TransportConfig(config_file=str(path)), "agent", connect=connect)
    assert get(from_file, "mode") == "peer"
    assert get(from_file, "listen/endpoints") == ["tcp/127.0.0.1:7601"]
    said = TransportConfig(config_file=str(path), mode="client")
    assert get(zenoh_config(said, "agent", connect=connect), "mode") == "client"


def test_zenoh_config_on_the_command_line_leaves_the_configs_unset_transport_fields_unset(tmp_path):
    from pathlib import Path

    from swarm.runtime.run_config import load_config
    from swarm.tools.flags.overlay import overlay

    config = load_config(Path(__file__).resolve().parents[1] / "configs" / "triangle.yaml")
    laid = overlay(config, zenoh_config_file=str(tmp_path / "z.json5"))
    assert laid.transport.config_file == str(tmp_path / "z.json5")
    assert "mode" not in laid.transport.model_fields_set


@pytest.mark.network
def test_zenohs_threads_never_take_a_stop_signal_meant_for_the_process():
    """Sessions opened by `open_session` and `open_with_retry` (on its helper thread) start
    zenoh's threads with SIGINT and SIGTERM blocked, so a stop signal reaches the main
    thread, whose handler runs at once (a warm pool's member ended up to 0.2 s late when a
    zenoh thread took it). The main thread's own mask is as it was."""
    import subprocess
    import sys

    script = (
        "import os, signal\n"
        "from swarm.runtime.run_config import TransportConfig\n"
        "from swarm.runtime.session import (bound_endpoints, loopback_first, open_session,\n"
        "    open_with_retry, zenoh_config)\n"
        "bridge = open_session(zenoh_config(TransportConfig(), 'bridge'))\n"
        "endpoint = loopback_first(bound_endpoints(bridge))\n"
        "agent = zenoh_config(TransportConfig(), 'agent', connect=[endpoint])\n"
        "client = open_with_retry(agent, 10)\n"
        "stop = (1 << (signal.SIGINT - 1)) | (1 << (signal.SIGTERM - 1))\n"
        "for task in sorted(os.listdir('/proc/self/task')):\n"
        "    try:\n"
        "        status = open(f'/proc/self/task/{task}/status').read()\n"
        "        name = open(f'/proc/self/task/{task}/comm').read().strip()\n"
        "    except FileNotFoundError:  # a thread that ended meanwhile (zenoh-open's)\n"
        "        continue\n"
        "    blocked = int(status.split('SigBlk:')[1].split()[0], 16) & stop == stop\n"
        "    print(name, 'main' if int(task) == os.getpid() else 'thread', blocked)\n"
        "client.close()\n"
        "bridge.close()\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", script],
        capture_output=True,
        text=True,
        timeout=60,
        start_new_session=True,
    )
    assert done.returncode == 0, done.stderr
    rows = [line.split() for line in done.stdout.splitlines()]
    assert [blocked for _, which, blocked in rows if which == "main"] == ["False"]
    zenohs = [(name, blocked) for name, which, blocked in rows if "-" in name]
    assert zenohs and all(blocked == "True" for _, blocked in zenohs), zenohs
