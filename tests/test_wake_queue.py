"""runtime/wake_queue.py: a timed get that keeps its timeout (the queue agents and the
lockstep bridge wait on). The signal case runs through the agent's loop in
tests/test_agent_logic.py."""

from __future__ import annotations

import queue
import threading
import time

import pytest

from swarm.runtime.wake_queue import WakeQueue


def test_items_come_out_in_order_and_an_empty_get_waits_its_timeout_then_raises():
    wakes = WakeQueue()
    for item in (1, None, 3):
        wakes.put(item)
    assert [wakes.get(timeout=0.01), wakes.get_nowait(), wakes.get()] == [1, None, 3]
    assert wakes.empty()
    began = time.monotonic()
    with pytest.raises(queue.Empty):
        wakes.get(timeout=0.05)
    assert time.monotonic() - began >= 0.05
    with pytest.raises(queue.Empty):
        wakes.get(timeout=0)


def test_a_put_wakes_a_waiting_get_and_a_ring_already_taken_does_not_cut_a_later_wait():
    wakes = WakeQueue()
    wakes.put("taken")
    assert wakes.get_nowait() == "taken"  # its ring is left: the next wait must not end early
    began = time.monotonic()
    with pytest.raises(queue.Empty):
        wakes.get(timeout=0.05)
    assert time.monotonic() - began >= 0.05
    threading.Timer(0.05, wakes.put, ("late",)).start()
    began = time.monotonic()
    assert wakes.get(timeout=5.0) == "late"
    assert time.monotonic() - began < 2.0
