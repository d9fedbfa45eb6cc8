"""A zenoh receive thread's Python state, kept from one callback to the next (runtime/thread_state.py)."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from swarm.runtime.run_config import TransportConfig
from swarm.runtime.session import bound_endpoints, loopback_first, open_session, zenoh_config
from swarm.runtime.thread_state import keep_thread_state, kept

COUNT = 50


def _callbacks_on_the_receive_thread(wrap) -> list[tuple[int, int]]:
    """(thread, how many callbacks that thread's Python state had seen) for each of COUNT
    samples, counted in a thread-local by a callback on zenoh's receive thread."""
    import zenoh

    local = threading.local()
    seen: list[tuple[int, int]] = []
    done = threading.Event()

    def count(sample) -> None:
        local.calls = getattr(local, "calls", 0) + 1
        seen.append((threading.get_ident(), local.calls))
        if len(seen) == COUNT:
            done.set()

    peer = open_session(zenoh_config(TransportConfig(), "bridge"))
    try:
        endpoint = loopback_first(bound_endpoints(peer))
        client = open_session(zenoh_config(TransportConfig(), "agent", connect=[endpoint]))
        try:
            subscriber = client.declare_subscriber(
                "swarm/test/thread-state", zenoh.handlers.Callback(wrap(count), indirect=False)
            )
            time.sleep(0.2)
            for _ in range(COUNT):
                peer.put("swarm/test/thread-state", b"x")
                time.sleep(0.002)
            assert done.wait(10), f"{len(seen)} of {COUNT} samples arrived"
            subscriber.undeclare()
        finally:
            client.close()
    finally:
        peer.close()
    return seen


# the callbacks of the test below, unwrapped, in an interpreter of their own
UNWRAPPED = """
import json, sys
sys.path.insert(0, sys.argv[1])
from test_runtime_thread_state import _callbacks_on_the_receive_thread
print(json.dumps(_callbacks_on_the_receive_thread(lambda callback: callback)))
"""


@pytest.mark.network
def test_without_it_every_callback_gets_a_fresh_thread_state():
    # What zenoh-python does with a callback on its own thread: a thread state per call, so
    # a thread-local never outlives the call (why runtime/thread_state.py exists). In a
    # process of its own: zenoh's threads serve every session of a process, and once any
    # callback on them kept its state (the next test, the bench's echo floor), they keep it.
    out = subprocess.run(
        [sys.executable, "-c", UNWRAPPED, str(Path(__file__).parent)],
        capture_output=True,
        text=True,
        timeout=60,
        start_new_session=True,
    )
    assert out.returncode == 0, out.stderr
    seen = json.loads(out.stdout.strip().splitlines()[-1])
    assert [calls for _, calls in seen] == [1] * COUNT


def test_a_kept_thread_state_outlives_each_callback_and_every_sample_still_arrives():
    seen = _callbacks_on_the_receive_thread(kept)
    last: dict[int, int] = {}
    for thread, calls in seen:
        assert calls == last.get(thread, 0) + 1  # each call saw the thread's earlier ones
        last[thread] = calls
    assert sum(last.values()) == COUNT


def test_keeping_a_python_threads_state_twice_is_harmless():
    def twice() -> None:
        keep_thread_state()
        keep_thread_state()

    thread = threading.Thread(target=twice)
    thread.start()
    thread.join(5)
    assert not thread.is_alive()
