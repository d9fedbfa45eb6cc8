"""A zenoh receive thread's Python state, kept from one callback to the next (runtime/thread_state.py)."""

from __future__ import annotations

import threading
import time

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


def test_without_it_every_callback_gets_a_fresh_thread_state():
    # what zenoh-python does with a callback on its own thread: a thread state per call,
    # so a thread-local never outlives the call (why runtime/thread_state.py exists)
    seen = _callbacks_on_the_receive_thread(lambda callback: callback)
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
